"""
The EKF self-sensing estimator of the DE stack transducer: the filters (no ROS here).

Hoffstadt & Maas (2019), Section 3 and Section 5.2 (``papers/001_ecc4d4a109eb0710.txt``);
the model they run on (stack Eq. 10-18, items 1-4 of the structure of Fig. 3) is
:mod:`de_self_sensing.ekf_model`; here the rest of it:

5. Noise: ``R = 4 V^2`` (Table 1, R_w). ``Q = zeta Q_40`` with ``Q_40`` of stack Eq. (40);
   ``zeta = 1e-3`` while the charge is at most 5 uAs and ``zeta = 1`` above (Section 5.2).
   The charge that selects zeta is the charge entering the prediction step.
6. Observability, stack Eq. (15): ``det Q_B`` is proportional to ``q_p^4``, so the uncharged
   transducer is not observable. Below ``|q_p| < q_p,min`` the filter skips the correction
   (predict only: the model still says how the transducer relaxes under the estimated load)
   and reports it: :attr:`EkfEstimate.observable` is False and
   :attr:`EkfEstimate.held_samples` counts the samples of the block without correction.

Where the paper is silent or ambiguous, and what is chosen here:

* ``Q_40`` as printed is not positive semidefinite (eigenvalues -1.3e-4 ... 7.6e4: the
  entries (2,3) = 1.5e-4 and (1,3) = -2.2e-8 exceed what the diagonal (3,3) = 1.6e-9
  allows; an extraction slip or the optimiser's result, the text cannot tell). It is used
  as printed by default: ``Phi P Phi^T`` dominates it, and on the simulated load-step runs
  of the tests P stays positive definite and the errors are lower than with the nearest
  positive semidefinite matrix (:func:`nearest_psd`, which has to raise (3,3) from 1.6e-9
  to about 1e-4, a Maxwell-strain random walk of 1 % per sample). Pass
  ``process_noise=nearest_psd(PAPER_PROCESS_NOISE)`` to use the projection instead.
* ``q_p,min`` is not given ("a certain amount of charge is always applied"): default
  0.3 uAs, i.e. 50 V on 6 nF, where a 1 % strain moves ``y`` by 0.9 V against 2 V noise.
* Initial state and covariance are not given: the state starts at rest, unloaded
  (all zero); ``P_0 = diag(1e-4, 1, 1e-4, 1e8)``, i.e. 1 % strain, 1 1/s, 1 % and 10 kPa
  (about 1.5 N) standard deviations. The initial state is taken as the posterior one sample
  before the first sample, so every sample is predict-then-correct.

Three implementations give the same numbers: :class:`FilterpyEkf`, built on
``filterpy.kalman.ExtendedKalmanFilter`` (its ``predict_x`` is overridden with the
nonlinear Euler step and ``F`` set to ``Phi`` before ``predict()``; ``predict_update`` is
not used because it ignores the override), the readable reference; :class:`UnrolledEkf`,
the scalar recursion of :func:`de_self_sensing.ekf_kernel.run_block` that exploits the
sparsity of ``Phi`` and ``c^T`` (Joseph-form covariance update, as filterpy), run as
Python, within 1e-12 of filterpy; and :class:`CompiledEkf`, the same function compiled by
numba, bit for bit the unrolled one. Use the compiled or the unrolled one in nodes.
"""

from __future__ import annotations

from collections.abc import Sequence
import dataclasses
import functools
import math
from typing import Literal
from typing import NamedTuple

import numpy as np
from numpy.typing import ArrayLike
from numpy.typing import NDArray

from de_node_common import jit
from de_self_sensing import ekf_kernel
from de_models import stack as mat
from de_self_sensing.ekf_model import ChargeIntegrator
from de_self_sensing.ekf_model import check_block
from de_self_sensing.ekf_model import EkfError
from de_self_sensing.ekf_model import output
from de_self_sensing.ekf_model import output_jacobian
from de_self_sensing.ekf_model import predicted_state
from de_self_sensing.ekf_model import rest_charge_and_strain
from de_self_sensing.ekf_model import transition_matrix
from de_models.stack import StackParameters

# stack Eq. (40) as printed (decimal commas read as points), zeta = 1.
PAPER_PROCESS_NOISE: tuple[tuple[float, ...], ...] = (
    (4.8e-8, -1.7e-9, -2.2e-8, -9.3e-4),
    (-1.7e-9, 4.9e-5, 1.5e-4, 4.4e-1),
    (-2.2e-8, 1.5e-4, 1.6e-9, -1.7e-5),
    (-9.3e-4, 4.4e-1, -1.7e-5, 7.6e4),
)


def nearest_psd(matrix: ArrayLike) -> NDArray[np.float64]:
    """
    Nearest symmetric positive semidefinite matrix (Frobenius norm): clip eigenvalues at 0.

    :param matrix: a square matrix; its symmetric part is used.
    :returns: the projected matrix.
    """
    m = np.asarray(matrix, dtype=float)
    m = 0.5 * (m + m.T)
    w, v = np.linalg.eigh(m)
    out = (v * np.clip(w, 0.0, None)) @ v.T
    return 0.5 * (out + out.T)


@dataclasses.dataclass(frozen=True)
class EkfConfig:
    """
    Configuration of the EKF (defaults: Section 5.2 and Table 1 of the paper).

    :param sample_rate: sample rate f_DSP of voltage and current, Hz, > 0 (20 kHz).
    :param measurement_noise: R, V^2, > 0 (Table 1: R_w = 4 V^2).
    :param process_noise: Q of stack Eq. (40) at zeta = 1, symmetric 4x4, state order
        (strain, strain rate, Maxwell strain, load tension); default: as printed (it is
        not positive semidefinite, see the module docstring).
    :param zeta_low: zeta at charges up to ``zeta_switch_charge`` (1e-3).
    :param zeta_high: zeta above ``zeta_switch_charge`` (1).
    :param zeta_switch_charge: charge above which ``zeta_high`` applies, C (5 uAs).
    :param min_charge: q_p,min, C, >= 0: below it no correction (stack Eq. 15), default 0.3 uAs.
    :param initial_charge: charge on C_p at the first sample, C.
    :param initial_state: state at the start, (1, 1/s, 1, Pa).
    :param initial_covariance: diagonal of P at the start, all > 0.
    """

    sample_rate: float = 20.0e3
    measurement_noise: float = 4.0
    process_noise: tuple[tuple[float, ...], ...] = PAPER_PROCESS_NOISE
    zeta_low: float = 1.0e-3
    zeta_high: float = 1.0
    zeta_switch_charge: float = 5.0e-6
    min_charge: float = 0.3e-6
    initial_charge: float = 0.0
    initial_state: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 0.0)
    initial_covariance: tuple[float, float, float, float] = (1.0e-4, 1.0, 1.0e-4, 1.0e8)

    def __post_init__(self) -> None:
        for name in ('sample_rate', 'measurement_noise', 'zeta_low', 'zeta_high'):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0.0):
                msg = f'EkfConfig.{name} must be finite and > 0, got {value!r}'
                raise EkfError(msg)
        for name in ('zeta_switch_charge', 'min_charge'):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0.0):
                msg = f'EkfConfig.{name} must be finite and >= 0 C, got {value!r}'
                raise EkfError(msg)
        if self.zeta_low > self.zeta_high:
            msg = (f'EkfConfig.zeta_low ({self.zeta_low!r}) must not exceed zeta_high '
                   f'({self.zeta_high!r}): Q grows with the charge (Section 5.2)')
            raise EkfError(msg)
        if not math.isfinite(self.initial_charge):
            msg = f'EkfConfig.initial_charge must be finite, got {self.initial_charge!r}'
            raise EkfError(msg)
        q = np.asarray(self.process_noise, dtype=float)
        if q.shape != (4, 4) or not np.all(np.isfinite(q)) or not np.allclose(q, q.T):
            msg = f'EkfConfig.process_noise must be a finite symmetric 4x4 matrix, got {q!r}'
            raise EkfError(msg)
        x0 = np.asarray(self.initial_state, dtype=float)
        if x0.shape != (4,) or not np.all(np.isfinite(x0)) or not x0[0] < 1.0:
            msg = f'EkfConfig.initial_state must be 4 finite values, strain < 1, got {x0!r}'
            raise EkfError(msg)
        p0 = np.asarray(self.initial_covariance, dtype=float)
        if p0.shape != (4,) or not np.all(np.isfinite(p0)) or np.any(p0 <= 0.0):
            msg = f'EkfConfig.initial_covariance must be 4 finite values > 0, got {p0!r}'
            raise EkfError(msg)

    @property
    def sample_time(self) -> float:
        """T = 1 / sample_rate, s."""
        return 1.0 / self.sample_rate


class EkfEstimate(NamedTuple):
    """
    The estimator's view at the last sample of a block (fields of ``StrainEstimate``).

    A named tuple, not a frozen dataclass: one is built per block, and at 1-sample blocks
    the dataclass's construction took about a quarter of the compiled filter's time.

    :param strain: eps_z, 1 (compression positive).
    :param strain_rate: d(eps_z)/dt, 1/s (NaN if not estimated).
    :param maxwell_strain: eps_E1, 1 (NaN if not estimated).
    :param load_tension: sigma_load, Pa, tension positive (NaN if not estimated).
    :param load_force: sigma_load A(eps), N, tension positive (NaN if not estimated).
    :param displacement: eps z_0, m (compression).
    :param charge: q_p, C.
    :param energy: U_c,diel = q^2 / (2 C_p(eps)), J.
    :param capacitance: C_p(eps), F.
    :param voltage_p: q / C_p(eps), V.
    :param covariance: 4x4 state covariance (empty for a sensor-based estimate).
    :param observable: False if the last sample was not corrected (|q| < q_p,min).
    :param held_samples: samples of the block without correction.
    :param zeta: the Q scaling used at the last sample (NaN for sensor-based).
    """

    strain: float
    strain_rate: float
    maxwell_strain: float
    load_tension: float
    load_force: float
    displacement: float
    charge: float
    energy: float
    capacitance: float
    voltage_p: float
    covariance: NDArray[np.float64]
    observable: bool
    held_samples: int
    zeta: float


@dataclasses.dataclass(frozen=True)
class GapResume:
    """
    How the filter resumed after samples that never arrived (:meth:`_EkfBase.resume_after_gap`).

    :param missing: samples that never arrived.
    :param integrated: the charge carried across the gap (its leakage applied, its current
        unknown), C.
    :param measured: the charge the first block's voltage gives at rest, C
        (:func:`rest_charge_and_strain`).
    :param reanchored: True: the two disagreed by more than the tolerance, and the charge (and
        the mechanical state) were re-anchored at ``measured``; False: the integral was kept.
    """

    missing: int
    integrated: float
    measured: float
    reanchored: bool



def state_estimate(x: Sequence[float], p: NDArray[np.float64], q: float,
                   params: StackParameters, observable: bool, held: int,
                   zeta: float) -> EkfEstimate:
    """
    The estimate at an EKF state: strain, strain rate, Maxwell strain, load tension (stack
    Eq. 13) and what follows from them and the charge ``q`` (C): load force (stack Eq. 21),
    displacement, C_p (stack Eq. 7), field energy (stack Eq. 11) and v_p = q / C_p.

    :param x: state; the first four entries are stack Eq. (13)'s.
    :param p: the covariance to report (kept by the estimate).
    :param q: charge on C_p, C.
    :param params: stack parameters.
    :param observable: whether the last sample was corrected (stack Eq. 15).
    :param held: samples of the block not corrected.
    :param zeta: Q's scaling of the last prediction.
    """
    e = float(x[0])
    c_p = float(mat.capacitance(e, params))
    return EkfEstimate(
        strain=e, strain_rate=float(x[1]), maxwell_strain=float(x[2]),
        load_tension=float(x[3]), load_force=float(x[3] * mat.area(e, params)),
        displacement=e * params.z0, charge=q, energy=0.5 * q * q / c_p, capacitance=c_p,
        voltage_p=q / c_p, covariance=p, observable=observable,
        held_samples=held, zeta=zeta)


def divergence(x: NDArray[np.float64], p: NDArray[np.float64], max_strain: float,
               max_tension: float) -> str:
    """
    Why an EKF state (strain, strain rate, Maxwell strain, load tension, ...) and its
    covariance are not physical, or '' if they are.

    :param x: state; the first four entries are stack Eq. (13)'s.
    :param p: its covariance.
    :param max_strain: largest |strain| and |Maxwell strain| accepted, 1.
    :param max_tension: largest |load tension| accepted, Pa.
    """
    if not (np.isfinite(x).all() and np.isfinite(p).all()):
        return 'non-finite state or covariance'
    if np.any(np.diag(p) < 0.0):
        return 'negative variance in the covariance'
    if abs(x[0]) > max_strain or abs(x[2]) > max_strain:
        return f'strain {x[0]:.3g} / Maxwell strain {x[2]:.3g} beyond +-{max_strain:g}'
    if abs(x[3]) > max_tension:
        return f'load tension {x[3]:.3g} Pa beyond +-{max_tension:g} Pa'
    return ''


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
        """
        Restart the filter's state and covariance, keeping the integrated charge (stack Eq. 10).

        The recovery from a diverged filter: the charge is a measurement, not an estimate,
        so it stays; the mechanical state restarts from the initial one (or at ``strain``)
        with the initial covariance.

        :param strain: strain to restart at, 1 (None: the configured initial state).
        """
        cfg = self.config
        x = np.array(cfg.initial_state, dtype=float)
        if strain is not None:
            x[0] = x[2] = float(strain)
        self._set_state(x, np.diag(np.array(cfg.initial_covariance, dtype=float)))

    def resume_after_gap(self, voltage: ArrayLike, current: ArrayLike, missing: int,
                         tolerance: float) -> GapResume:
        """
        Resume the charge after ``missing`` samples never arrived; call before :meth:`step_block`.

        The charge is the integral of the current (stack Eq. 10), and the current of the lost
        samples is lost with them: integrated across the gap, the charge misses whatever the
        power stage moved meanwhile (a stack charged to 27 mJ during lost blocks reads as
        uncharged), and no later sample repairs it. The measured voltage gives the charge
        again, ``q_p = C_p v_p`` (stack Eq. 10, 12), but only together with a strain, which one
        voltage cannot separate from the charge: the strain is taken at rest under the load
        estimated before the gap (:func:`rest_charge_and_strain`). That is exact for a
        stack at rest and wrong by the strain a load change during the gap caused, so the
        integral is kept while the two charges agree within ``tolerance`` (the charge a few %
        of strain explain, stack Eq. 7: d ln C_p = kappa d eps / (1 - eps)) and replaced when they
        do not: the charge and the strain are re-anchored at rest, the strain rate and
        Maxwell strain restart at 0 and the covariance at its initial value (the state after
        a gap is uncertain).

        :param voltage: the first block after the gap, measured terminal voltage, V.
        :param current: its measured current, A.
        :param missing: samples that never arrived, >= 0 (their leakage is applied; 0: a
            check of the charge only, e.g. after a divergence, which changes nothing when
            the charges agree).
        :param tolerance: largest relative difference of the two charges that keeps the
            integral, >= 0 (0: always re-anchor).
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
        """
        Why the state is not physical, or '' if it is.

        :param max_strain: largest |strain| and |Maxwell strain| accepted, 1 (the stack's
            compression is a few % at most; 50 % is far outside any rating).
        :param max_tension: largest |load tension| accepted, Pa (100 MPa: ~15 kN on 1.46 cm^2).
        """
        x, p = self._get_state()
        return divergence(x, p, max_strain, max_tension)

    def zeta(self, charge: float) -> float:
        """
        The Q scaling at a charge (Section 5.2).

        :param charge: q_p, C.
        """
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
        """
        Run the per-sample recursion over one block of measured samples.

        :param voltage: measured terminal voltage v_DE,m, V, shape (n,).
        :param current: measured terminal current i_DE,m, A, shape (n,), same samples.
        :returns: the estimate at the block's last sample.
        """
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
        """
        Predict and correct once per sample.

        :param q_in: charge entering each prediction (the previous sample's), C.
        :param q: charge at each sample, C.
        :param y: measured output v_DE,m - R_s i_DE,m at each sample, V.
        :param observable: whether each sample is corrected.
        :param zeta: Q scaling of each prediction.
        """
        raise NotImplementedError


@functools.cache
def _stack_ekf_class() -> type:
    """
    filterpy's EKF with the nonlinear Euler prediction of stack Eq. (13) as ``predict_x``.

    Built on first use: filterpy imports scipy.stats (about 0.4 s), which only the reference
    implementation needs, so a node running the compiled or unrolled filter never pays it.
    """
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
    """
    Reference EKF on ``filterpy.kalman.ExtendedKalmanFilter`` (about 5x slower than unrolled).

    :param config: filter configuration.
    :param params: the estimator's stack parameters.
    """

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
    """
    The same EKF as :class:`FilterpyEkf`, unrolled in scalar Python (a few us per sample).

    The recursion is :func:`de_self_sensing.ekf_kernel.run_block` run as plain Python on lists
    of floats (its ``py_func``), the text :class:`CompiledEkf` runs compiled.

    :param config: filter configuration.
    :param params: the estimator's stack parameters.
    """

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
    """
    :class:`UnrolledEkf`'s recursion compiled by numba (:mod:`de_self_sensing.ekf_kernel`).

    State, covariance and charge live in the kernel's workspace between blocks (one array it
    updates in place), the constants in another, rebuilt only when the configuration or the
    parameters are replaced: a block is one compiled call of four arguments, and the Python
    left per block is the estimate. Gap resume, divergence guard and estimates are
    :class:`UnrolledEkf`'s.
    """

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
        """
        :meth:`UnrolledEkf.diverged`, its usual answer ('') from the workspace's floats: a
        finite sum means every entry is finite (an overflowing sum of finite ones, and any
        state that is not physical, take :func:`divergence` for the verdict and its words).
        Asked once per block, it cost 30 us in numpy, about what the filter itself costs.
        """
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
    """
    Build the EKF.

    :param config: filter configuration (defaults: the paper's).
    :param params: the estimator's stack parameters (defaults: Table 1).
    :param implementation: ``'compiled'`` (numba, fastest), ``'unrolled'`` (the same
        recursion in pure Python), ``'filterpy'`` (the readable reference) or ``'auto'``
        (compiled where numba is available, else unrolled).
    :raises EkfError: on an unknown implementation, or 'compiled' without numba.
    """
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
