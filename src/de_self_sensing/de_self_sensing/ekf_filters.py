"""
The EKF self-sensing estimator of the DE stack transducer: the filters (no ROS here).

Stack paper Sections 3, 5.2 (stack Eq. 10-18). Below ``|q_p| < q_p,min`` a sample is predicted, not
corrected (Eq. 15). Three implementations, the same numbers: :class:`FilterpyEkf` (the readable
reference), :class:`UnrolledEkf` (within 1e-12 of it) and :class:`CompiledEkf` (bit for bit the
unrolled one).
"""

from __future__ import annotations

import functools
import math
from typing import Literal

import numpy as np
from numpy.typing import ArrayLike
from numpy.typing import NDArray

from de_node_common import jit
from de_self_sensing import ekf_kernel
from de_models import stack as mat
from de_self_sensing.ekf_config import divergence
from de_self_sensing.ekf_config import EkfConfig
from de_self_sensing.ekf_config import EkfEstimate
from de_self_sensing.ekf_config import GapResume
from de_self_sensing.ekf_config import state_estimate
from de_self_sensing.ekf_model import ChargeIntegrator
from de_self_sensing.ekf_model import check_block
from de_self_sensing.ekf_model import EkfError
from de_self_sensing.ekf_model import output
from de_self_sensing.ekf_model import output_jacobian
from de_self_sensing.ekf_model import predicted_state
from de_self_sensing.ekf_model import rest_charge_and_strain
from de_self_sensing.ekf_model import transition_matrix
from de_models.stack import StackParameters


class _EkfBase:
    """What every implementation shares: configuration, charge, gap resume, outputs."""

    def __init__(self, config: EkfConfig | None = None,
                 params: StackParameters | None = None) -> None:
        self.config = config if config is not None else EkfConfig()
        self.params = params if params is not None else StackParameters()
        self._q_noise = np.asarray(self.config.process_noise, dtype=float)
        self.reset()

    def reset(self) -> None:
        """Return to the initial state, covariance and charge."""
        cfg = self.config
        self._charge = ChargeIntegrator(self.params.tau_p, cfg.sample_rate, cfg.initial_charge)
        self._q_prev = cfg.initial_charge  # charge entering the next prediction, C
        self._set_state(np.array(cfg.initial_state, dtype=float),
                        np.diag(np.array(cfg.initial_covariance, dtype=float)))

    def reset_state(self, strain: float | None = None) -> None:
        """Restart state and covariance (at ``strain`` or the initial state), charge kept."""
        cfg = self.config
        x = np.array(cfg.initial_state, dtype=float)
        if strain is not None:
            x[0] = x[2] = float(strain)
        self._set_state(x, np.diag(np.array(cfg.initial_covariance, dtype=float)))

    def resume_after_gap(self, voltage: ArrayLike, current: ArrayLike, missing: int,
                         tolerance: float) -> GapResume:
        """
        Before the first block after ``missing`` lost samples (0: a check only): re-anchor the
        charge integral (stack Eq. 10) at ``q_p = C_p v_p`` at rest under the estimated load (stack
        Eq. 12, 19) unless within ``tolerance``.
        """
        v, i = check_block(voltage, current)
        cfg, prm = self.config, self.params
        # stack Eq. (10) with the current unknown
        decay = self._charge.decay ** max(int(missing), 0)
        integrated = self._charge.charge * decay
        x = self._get_state()[0]
        measured, strain = rest_charge_and_strain(v, i, prm, cfg.sample_rate,
                                                  strain=float(x[0]),
                                                  load_tension=float(x[3]))
        scale = max(abs(measured), abs(integrated), cfg.min_charge)
        reanchor = abs(measured - integrated) > tolerance * scale
        if reanchor:
            self._charge = ChargeIntegrator(prm.tau_p, cfg.sample_rate, measured)
            self._q_prev = measured
            self._set_state(np.array([strain, 0.0, 0.0, x[3]]),
                            np.diag(np.array(cfg.initial_covariance, dtype=float)))
        elif missing > 0:  # the integral goes on, with the gap's leakage
            self._charge = ChargeIntegrator(prm.tau_p, cfg.sample_rate, integrated)
            self._q_prev *= decay
        return GapResume(int(missing), integrated, measured, reanchor)

    def diverged(self, max_strain: float = 0.5, max_tension: float = 1.0e8) -> str:
        """Why the state is not physical (:func:`divergence`), or ''."""
        x, p = self._get_state()
        return divergence(x, p, max_strain, max_tension)

    def zeta(self, charge: float) -> float:
        """The Q scaling zeta at the charge q_p, C (Section 5.2)."""
        cfg = self.config
        return cfg.zeta_high if abs(charge) > cfg.zeta_switch_charge else cfg.zeta_low

    @property
    def state(self) -> NDArray[np.float64]:
        """Current state estimate (strain, strain rate, Maxwell strain, load tension)."""
        return self._get_state()[0]

    @property
    def covariance(self) -> NDArray[np.float64]:
        """Current 4x4 state covariance."""
        return self._get_state()[1]

    def step_block(self, voltage: ArrayLike, current: ArrayLike) -> EkfEstimate:
        """The recursion over one block of v_DE,m (V) and i_DE,m (A); the estimate at its end."""
        v, i = check_block(voltage, current)
        cfg = self.config
        q = self._charge.integrate(i)
        q_in = np.empty_like(q)  # charge entering each sample's prediction step
        q_in[0] = self._q_prev
        q_in[1:] = q[:-1]
        zeta = np.where(np.abs(q_in) > cfg.zeta_switch_charge, cfg.zeta_high, cfg.zeta_low)
        y = v - self.params.r_s * i  # stack Eq. (12): y_m = v_DE,m - R_s i_DE,m
        observable = np.abs(q) >= cfg.min_charge  # stack Eq. (15)
        self._run(q_in, q, y, observable, zeta)
        self._q_prev = float(q[-1])
        x, p = self._get_state()
        return state_estimate(x, p, float(q[-1]), self.params, bool(observable[-1]),
                              int(observable.size - np.count_nonzero(observable)),
                              float(zeta[-1]))

    # Implemented by the subclasses.
    def _set_state(self, x: NDArray[np.float64], p: NDArray[np.float64]) -> None:
        raise NotImplementedError

    def _get_state(self) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """State and covariance as fresh arrays (the caller may keep them)."""
        raise NotImplementedError

    def _run(self, q_in: NDArray[np.float64], q: NDArray[np.float64], y: NDArray[np.float64],
             observable: NDArray[np.bool_], zeta: NDArray[np.float64]) -> None:
        """Predict (charge in ``q_in``, C; Q scaled by ``zeta``), correct where ``observable``
        (output ``y`` = v_DE,m - R_s i_DE,m, V, at charge ``q``), once per sample."""
        raise NotImplementedError


@functools.cache
def _stack_ekf_class() -> type:
    """filterpy's EKF, ``predict_x`` the Euler step of stack Eq. (13); built on first use."""
    # filterpy imports scipy.stats, which only the reference needs
    from filterpy.kalman import ExtendedKalmanFilter

    class StackEkf(ExtendedKalmanFilter):
        def __init__(self, params: StackParameters, dt: float) -> None:
            super().__init__(dim_x=4, dim_z=1)
            self.params = params
            self.dt = dt

        def predict_x(self, u: float = 0.0) -> None:
            """x_p = x + T f(x, u), u = q_p (the prediction step of Fig. 3)."""
            self.x = predicted_state(self.x[:, 0], u, self.params, self.dt).reshape(4, 1)

    return StackEkf


class FilterpyEkf(_EkfBase):
    """The reference EKF on ``filterpy.kalman.ExtendedKalmanFilter`` (config, params)."""

    def _set_state(self, x: NDArray[np.float64], p: NDArray[np.float64]) -> None:
        self._kf = _stack_ekf_class()(self.params, self.config.sample_time)
        self._kf.x = x.reshape(4, 1).copy()
        self._kf.P = p.copy()
        self._kf.R = np.array([[self.config.measurement_noise]])

    def _get_state(self) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        return self._kf.x[:, 0].copy(), self._kf.P.copy()

    def _run(self, q_in: NDArray[np.float64], q: NDArray[np.float64], y: NDArray[np.float64],
             observable: NDArray[np.bool_], zeta: NDArray[np.float64]) -> None:
        kf = self._kf
        prm = self.params
        dt = self.config.sample_time

        def h_jac(x: NDArray[np.float64], qk: float) -> NDArray[np.float64]:
            return output_jacobian(x[:, 0], qk, prm)

        def h_x(x: NDArray[np.float64], qk: float) -> NDArray[np.float64]:
            return np.array([[output(x[:, 0], qk, prm)]])

        for k in range(q.size):
            kf.F = transition_matrix(kf.x[:, 0], q_in[k], prm, dt)  # stack Eq. (17)
            kf.Q = zeta[k] * self._q_noise
            kf.predict(u=q_in[k])
            if observable[k]:
                kf.update(np.array([[y[k]]]), h_jac, h_x, args=(q[k],), hx_args=(q[k],))


class UnrolledEkf(_EkfBase):
    """:func:`~de_self_sensing.ekf_kernel.run_block` run as Python on floats (its ``py_func``)."""

    def _set_state(self, x: NDArray[np.float64], p: NDArray[np.float64]) -> None:
        self._x = [float(v) for v in x]
        # Upper triangle of P, row-major: 00 01 02 03 11 12 13 22 23 33.
        self._p = [float(p[i, j]) for i in range(4) for j in range(i, 4)]

    def _get_state(self) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        p00, p01, p02, p03, p11, p12, p13, p22, p23, p33 = self._p
        p = np.array([[p00, p01, p02, p03], [p01, p11, p12, p13],
                      [p02, p12, p22, p23], [p03, p13, p23, p33]])
        return np.array(self._x), p

    def _constants(self) -> list[float]:
        """The recursion's constants (``consts`` of :func:`ekf_kernel.run_block`)."""
        prm, cfg = self.params, self.config
        t = cfg.sample_time
        r = prm.e1 / prm.eta1
        return [t, cfg.measurement_noise, prm.kappa, t * prm.gamma1, prm.youngs_modulus / 3.0,
                prm.eta_e, prm.e1, t * r, 1.0 - t * r, 1.0 / (prm.volume * prm.c_p0),
                1.0 / prm.c_p0]

    def _noise_upper(self) -> list[float]:
        """Upper triangle of Q, row-major (``qn`` of :func:`ekf_kernel.run_block`)."""
        qn = self._q_noise
        return [float(qn[i, j]) for i in range(4) for j in range(i, 4)]

    def _run(self, q_in: NDArray[np.float64], q: NDArray[np.float64], y: NDArray[np.float64],
             observable: NDArray[np.bool_], zeta: NDArray[np.float64]) -> None:
        ekf_kernel.run_block.py_func(q_in.tolist(), q.tolist(), y.tolist(), observable.tolist(),
                                     zeta.tolist(), self._x, self._p, self._constants(),
                                     self._noise_upper())


# P (4x4) from the kernel's workspace: each entry's element of the upper triangle there.
_P_IN_WORKSPACE = ekf_kernel.W_P + np.array([[0, 1, 2, 3], [1, 4, 5, 6], [2, 5, 7, 8],
                                             [3, 6, 8, 9]])


class CompiledEkf(UnrolledEkf):
    """:class:`UnrolledEkf` compiled by numba; its state lives in the kernel's workspace."""

    def __init__(self, config: EkfConfig | None = None,
                 params: StackParameters | None = None) -> None:
        if not jit.AVAILABLE:
            msg = f'the compiled EKF needs numba: {jit.IMPORT_ERROR}'
            raise EkfError(msg)
        self._w = np.zeros(ekf_kernel.W_SIZE)
        # the configuration and parameters the constants were built for
        self._consts_of: tuple[EkfConfig, StackParameters] | None = None
        super().__init__(config, params)
        ekf_kernel.warm_up()

    def _kernel_constants(self) -> NDArray[np.float64]:
        """The kernel's constants (``ekf_kernel.C_*``), rebuilt when config or params changed."""
        cfg, prm = self.config, self.params
        built = self._consts_of
        if built is None or built[0] is not cfg or built[1] is not prm:
            charge = self._charge
            self._c = np.array([*self._constants(), *self._noise_upper(), charge.decay,
                                charge.gain, cfg.zeta_switch_charge, cfg.zeta_high,
                                cfg.zeta_low, cfg.min_charge, prm.r_s])
            self._consts_of = (cfg, prm)
        return self._c

    def _set_state(self, x: NDArray[np.float64], p: NDArray[np.float64]) -> None:
        w = self._w
        w[ekf_kernel.W_X:ekf_kernel.W_X + 4] = [float(v) for v in x]
        w[ekf_kernel.W_P:ekf_kernel.W_P + 10] = [float(p[i, j]) for i in range(4)
                                                 for j in range(i, 4)]

    def _get_state(self) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        w = self._w
        return w[ekf_kernel.W_X:ekf_kernel.W_X + 4].copy(), w[_P_IN_WORKSPACE]

    def diverged(self, max_strain: float = 0.5, max_tension: float = 1.0e8) -> str:
        """:meth:`UnrolledEkf.diverged`, its usual answer ('') from the workspace's floats."""
        # a finite sum means every entry is finite; anything else takes divergence()'s words
        w = self._w
        x = w[ekf_kernel.W_X:ekf_kernel.W_X + 4].tolist()
        p = w[ekf_kernel.W_P:ekf_kernel.W_P + 10].tolist()  # upper triangle, row-major
        if (math.isfinite(sum(x) + sum(p))
                and p[0] >= 0.0 and p[4] >= 0.0 and p[7] >= 0.0 and p[9] >= 0.0
                and abs(x[0]) <= max_strain and abs(x[2]) <= max_strain
                and abs(x[3]) <= max_tension):
            return ''
        return super().diverged(max_strain, max_tension)

    def step_block(self, voltage: ArrayLike, current: ArrayLike) -> EkfEstimate:
        """:meth:`_EkfBase.step_block`, the whole block in one compiled call."""
        v = np.ascontiguousarray(voltage, dtype=np.float64)
        i = np.ascontiguousarray(current, dtype=np.float64)
        if v.ndim != 1 or v.shape != i.shape or v.size == 0:
            check_block(v, i)  # raises with the message of the other implementations
        w, charge = self._w, self._charge
        w[ekf_kernel.W_CHARGE] = charge.charge
        w[ekf_kernel.W_Q_PREV] = self._q_prev
        ekf_kernel.step_block(v, i, w, self._kernel_constants())
        out = w.tolist()
        if out[ekf_kernel.W_FINITE] == 0.0:
            msg = 'voltage and current samples must be finite'
            raise EkfError(msg)
        charge.charge = out[ekf_kernel.W_CHARGE]
        q = self._q_prev = out[ekf_kernel.W_Q_PREV]
        return state_estimate(out[ekf_kernel.W_X:ekf_kernel.W_X + 4], w[_P_IN_WORKSPACE], q,
                              self.params, out[ekf_kernel.W_OBSERVABLE] == 1.0,
                              int(out[ekf_kernel.W_HELD]), out[ekf_kernel.W_ZETA])


Implementation = Literal['auto', 'compiled', 'unrolled', 'filterpy']
IMPLEMENTATIONS: tuple[str, ...] = ('auto', 'compiled', 'unrolled', 'filterpy')


def compiled_available() -> bool:
    """Whether :class:`CompiledEkf` can run here (numba importable)."""
    return jit.AVAILABLE


def make_ekf(config: EkfConfig | None = None, params: StackParameters | None = None, *,
             implementation: Implementation = 'unrolled'
             ) -> UnrolledEkf | FilterpyEkf:
    """The EKF: ``'compiled'``, ``'unrolled'``, ``'filterpy'`` or ``'auto'`` (else EkfError)."""
    if implementation == 'auto':
        implementation = 'compiled' if compiled_available() else 'unrolled'
    if implementation == 'compiled':
        return CompiledEkf(config, params)
    if implementation == 'unrolled':
        return UnrolledEkf(config, params)
    if implementation == 'filterpy':
        return FilterpyEkf(config, params)
    msg = ("implementation must be 'auto', 'compiled', 'unrolled' or 'filterpy', got "
           f'{implementation!r}')
    raise EkfError(msg)
