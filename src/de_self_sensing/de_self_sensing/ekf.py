"""
EKF self-sensing state and load estimator of the DE stack transducer (no ROS here).

Hoffstadt & Maas (2019), Section 3 and Section 5.2 (``papers/001_ecc4d4a109eb0710.txt``).
From the measured terminal voltage ``v_DE`` and current ``i_DE`` alone, the filter estimates
the strain, the strain rate, the Maxwell spring strain and the external load tension.

Structure (Fig. 3 of the paper):

1. Charge from the current, outside the filter, Eq. (10): ``dq_p/dt = i_DE - q_p / tau_p``.
   Discretised exactly for a current held over each sample period (zero-order hold):
   ``q[k+1] = a q[k] + tau_p (1 - a) i[k]``, ``a = exp(-T / tau_p)``. So ``q[k]``, the
   charge at sample k, contains the current up to sample k-1: the current sample ``i[k]`` is
   read as the mean current over ``[t_k, t_k + T)`` (the convention of ``bench_model.py``).
2. Fourth-order model, Eq. (13): state ``x = [eps, d(eps)/dt, eps_E1, sigma_load]``
   (1, 1/s, 1, Pa) with the charge as input ``u = q_p`` and
   ``f = [d(eps)/dt, gamma_1 (sigma_act(q) - sigma_load) / (1 - eps),
   d(eps)/dt - E_1 / eta_1 eps_E1, 0]``; output
   ``y = g(x, q) = (1 - eps)^kappa q / C_p,0 = v_p``, measured as
   ``y_m = v_DE,m - R_s i_DE,m`` (Eq. 12).
3. Jacobians: ``A = df/dx``, Eq. (16); ``c^T = dg/dx``, Eq. (18).
4. Discretisation, Eq. (17): ``Phi = I + A T``. The state is predicted with the matching
   explicit Euler step ``x_p = x + T f(x, q)``, so ``Phi`` is the exact Jacobian of the
   discrete map. The paper writes A "in the predicted state"; we evaluate ``Phi`` at the
   state it propagates from (the Welch & Bishop form the paper cites) and ``c^T`` at the
   predicted state; the difference is O(T). At 20 kHz the fastest pole of the linearised
   mechanics (about -1.2e4 1/s) gives ``|1 + s T|`` = 0.4, well inside Euler's stability.
5. Noise: ``R = 4 V^2`` (Table 1, R_w). ``Q = zeta Q_40`` with ``Q_40`` of Eq. (40);
   ``zeta = 1e-3`` while the charge is at most 5 uAs and ``zeta = 1`` above (Section 5.2).
   The charge that selects zeta is the charge entering the prediction step.
6. Observability, Eq. (15): ``det Q_B`` is proportional to ``q_p^4``, so the uncharged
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
* The load force is ``F = sigma_load A(eps)`` with ``A(eps) = A_0 / (1 - eps)`` (Eq. 21).

Two implementations give the same numbers (to rounding): :class:`FilterpyEkf`, built on
``filterpy.kalman.ExtendedKalmanFilter`` (its ``predict_x`` is overridden with the
nonlinear Euler step and ``F`` set to ``Phi`` before ``predict()``; ``predict_update`` is
not used because it ignores the override) and :class:`LeanEkf`, an unrolled scalar
recursion that exploits the sparsity of ``Phi`` and ``c^T`` (Joseph-form covariance update,
as filterpy). Use the lean one in nodes: it is several times faster.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Literal

from filterpy.kalman import ExtendedKalmanFilter
import numpy as np
from numpy.typing import ArrayLike
from numpy.typing import NDArray
from scipy.signal import lfilter

from de_self_sensing import stack_material as mat
from de_self_sensing.stack_material import StackParameters

# Eq. (40) as printed (decimal commas read as points), zeta = 1.
PAPER_PROCESS_NOISE: tuple[tuple[float, ...], ...] = (
    (4.8e-8, -1.7e-9, -2.2e-8, -9.3e-4),
    (-1.7e-9, 4.9e-5, 1.5e-4, 4.4e-1),
    (-2.2e-8, 1.5e-4, 1.6e-9, -1.7e-5),
    (-9.3e-4, 4.4e-1, -1.7e-5, 7.6e4),
)

STATE_NAMES = ('strain', 'strain_rate', 'maxwell_strain', 'load_tension')


class EkfError(ValueError):
    """The EKF was configured or fed with a value it cannot take."""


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
    :param process_noise: Q of Eq. (40) at zeta = 1, symmetric 4x4, state order
        (strain, strain rate, Maxwell strain, load tension); default: as printed (it is
        not positive semidefinite, see the module docstring).
    :param zeta_low: zeta at charges up to ``zeta_switch_charge`` (1e-3).
    :param zeta_high: zeta above ``zeta_switch_charge`` (1).
    :param zeta_switch_charge: charge above which ``zeta_high`` applies, C (5 uAs).
    :param min_charge: q_p,min, C, >= 0: below it no correction (Eq. 15), default 0.3 uAs.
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


@dataclasses.dataclass(frozen=True)
class EkfEstimate:
    """
    The estimator's view at the last sample of a block (fields of ``StrainEstimate``).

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


# ---------------------------------------------------------------------------------------
# The model of Eq. (13) and its Jacobians, vector form (reference; tests; filterpy).

def state_derivative(x: ArrayLike, q: float, params: StackParameters) -> NDArray[np.float64]:
    """
    f_qv(x, q) of Eq. (13).

    :param x: state (strain, strain rate, Maxwell strain, load tension).
    :param q: charge on C_p, C.
    :param params: stack parameters.
    :returns: dx/dt (1/s, 1/s^2, 1/s, Pa/s).
    """
    e, ed, ee, sl = np.asarray(x, dtype=float)
    return np.array([
        ed,
        float(mat.strain_acceleration(q, e, ed, ee, sl, params)),  # Eq. (13), row 2
        float(mat.maxwell_strain_rate(ed, ee, params)),
        0.0,  # d(sigma_load)/dt = 0 (disturbance model)
    ])


def state_jacobian(x: ArrayLike, q: float, params: StackParameters) -> NDArray[np.float64]:
    """
    A_qv = df_qv / dx of Eq. (16).

    :param x: state (strain, strain rate, Maxwell strain, load tension).
    :param q: charge on C_p, C.
    :param params: stack parameters.
    """
    e, ed, ee, sl = np.asarray(x, dtype=float)
    s = 1.0 - e
    g = params.gamma1
    sigma_act = float(mat.actuator_tension(q, e, ed, ee, params))
    d_el = params.kappa * q * q * s ** (params.kappa - 1.0) / (params.volume * params.c_p0)
    a21 = g / s * ((sigma_act - sl) / s - float(mat.elastic_tension_slope(e, params))
                   - d_el)  # Eq. (16)
    r = params.e1 / params.eta1
    return np.array([
        [0.0, 1.0, 0.0, 0.0],
        [a21, -g * params.eta_e / s, -g * params.e1 / s, -g / s],
        [0.0, 1.0, -r, 0.0],
        [0.0, 0.0, 0.0, 0.0],
    ])


def output(x: ArrayLike, q: float, params: StackParameters) -> float:
    """
    g_qv(x, q) = (1 - eps)^kappa q / C_p,0 = v_p, V (Eq. 13).

    :param x: state; only the strain enters.
    :param q: charge on C_p, C.
    :param params: stack parameters.
    """
    e = float(np.asarray(x, dtype=float)[0])
    return (1.0 - e) ** params.kappa * q / params.c_p0


def output_jacobian(x: ArrayLike, q: float, params: StackParameters) -> NDArray[np.float64]:
    """
    c_qv^T = dg_qv / dx, shape (1, 4) (Eq. 18).

    :param x: state; only the strain enters.
    :param q: charge on C_p, C.
    :param params: stack parameters.
    """
    e = float(np.asarray(x, dtype=float)[0])
    h = -params.kappa * (1.0 - e) ** (params.kappa - 1.0) / params.c_p0 * q  # Eq. (18)
    return np.array([[h, 0.0, 0.0, 0.0]])


def euler_transition(x: ArrayLike, q: float, params: StackParameters,
                     dt: float) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """
    One prediction step: x_p = x + T f(x, q) and Phi = I + A T (Eq. 17).

    :param x: state at the previous sample.
    :param q: charge at the previous sample, C.
    :param params: stack parameters.
    :param dt: sample time T, s.
    :returns: (predicted state, Phi).
    """
    x = np.asarray(x, dtype=float)
    return (x + dt * state_derivative(x, q, params),
            np.eye(4) + dt * state_jacobian(x, q, params))  # Eq. (17)


# ---------------------------------------------------------------------------------------
# Charge from the current, Eq. (10).

class ChargeIntegrator:
    """
    Charge on C_p from the measured current and the leakage, Eq. (10), exact under ZOH.

    :param tau_p: leakage time constant, s.
    :param sample_rate: sample rate, Hz.
    :param initial_charge: charge at the first sample, C.
    """

    def __init__(self, tau_p: float, sample_rate: float, initial_charge: float = 0.0) -> None:
        self.decay = self._a = math.exp(-1.0 / (sample_rate * tau_p))  # per sample, Eq. (10)
        self._b = tau_p * (1.0 - self._a)
        self._q = float(initial_charge)

    @property
    def charge(self) -> float:
        """Charge at the next sample to come, C."""
        return self._q

    def integrate(self, current: NDArray[np.float64]) -> NDArray[np.float64]:
        """
        Charges at the samples of a block and advance to the next block.

        :param current: current samples i[k], A, shape (n,).
        :returns: q[k] for the block's samples (q[0] is the charge before i[0] acts), C.
        """
        # y[k] = a y[k-1] + b i[k], y[-1] = q[0]: so y[k] = q[k + 1].  Eq. (10)
        after, _ = lfilter([self._b], [1.0, -self._a], current, zi=[self._a * self._q])
        q = np.empty_like(after)
        q[0] = self._q
        q[1:] = after[:-1]
        self._q = float(after[-1])
        return q


def charge_from_voltage(voltage: ArrayLike, current: ArrayLike, strain: float,
                        params: StackParameters, sample_rate: float) -> float:
    """
    Charge on C_p at a block's first sample from its measured voltage, Eq. (10) and (12).

    Each sample k gives ``q_k = C_p(eps) v_p,k`` (Eq. 10) with ``v_p = v_DE - R_s i_DE``
    (Eq. 12); the current of the block, integrated as in :class:`ChargeIntegrator`, says how
    ``q_k = a^k q_0 + dq_k`` moved from the first sample, so every sample is one measurement of
    ``q_0`` and their least-squares combination is returned (2 V noise on 20 samples of a
    2 kV stack: 0.02 % of q_0).

    :param voltage: measured terminal voltage v_DE,m, V, shape (n,).
    :param current: measured terminal current i_DE,m, A, shape (n,), same samples.
    :param strain: the strain C_p is taken at, 1, < 1 (held over the block).
    :param params: stack parameters.
    :param sample_rate: Hz.
    :returns: q_p at the block's first sample, C.
    """
    v, i = _check_block(voltage, current)
    integ = ChargeIntegrator(params.tau_p, sample_rate, 0.0)
    moved = integ.integrate(i)  # dq_k: the charge the block's own current added by sample k
    w = integ.decay ** np.arange(v.size, dtype=float)
    c_p = float(mat.capacitance(strain, params))
    return float(np.dot(w, c_p * (v - params.r_s * i) - moved) / np.dot(w, w))


def rest_charge_and_strain(voltage: ArrayLike, current: ArrayLike, params: StackParameters,
                           sample_rate: float, *, strain: float,
                           load_tension: float) -> tuple[float, float]:
    """
    Charge and strain of the stack at rest under ``load_tension`` that give the measured voltage.

    One voltage measurement cannot tell the charge from the strain (``v_p = q_p / C_p(eps)``,
    Eq. 10): the static force balance of Eq. (19) at the field energy of that charge closes
    the pair: ``q = C_p(eps) v_p`` (:func:`charge_from_voltage`) and ``eps`` = the static strain
    at ``U = q^2 / (2 C_p)`` (Eq. 11, 19), iterated from ``strain``
    (:func:`de_self_sensing.stack_material.rest_strain`).

    :param voltage: measured terminal voltage, V, shape (n,).
    :param current: measured terminal current, A, same samples.
    :param params: stack parameters.
    :param sample_rate: Hz.
    :param strain: the starting strain, 1.
    :param load_tension: the load tension held, Pa (tension positive).
    :returns: (q_p at the block's first sample, C; strain, 1).
    """
    eps = mat.rest_strain(
        lambda e: float(mat.energy_from_charge(
            charge_from_voltage(voltage, current, e, params, sample_rate), e, params)),
        params, strain=strain, sigma_load=load_tension)
    return charge_from_voltage(voltage, current, eps, params, sample_rate), eps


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


def _check_block(voltage: ArrayLike, current: ArrayLike
                 ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    v = np.asarray(voltage, dtype=float)
    i = np.asarray(current, dtype=float)
    if v.ndim != 1 or v.shape != i.shape or v.size == 0:
        msg = (f'voltage and current must be non-empty 1-D arrays of one length, got shapes '
               f'{v.shape} and {i.shape}')
        raise EkfError(msg)
    if not (np.all(np.isfinite(v)) and np.all(np.isfinite(i))):
        msg = 'voltage and current samples must be finite'
        raise EkfError(msg)
    return v, i


class _EkfBase:
    """What both implementations share: configuration, charge, outputs."""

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
        Restart the filter's state and covariance, keeping the integrated charge (Eq. 10).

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

        The charge is the integral of the current (Eq. 10), and the current of the lost
        samples is lost with them: integrated across the gap, the charge misses whatever the
        power stage moved meanwhile (a stack charged to 27 mJ during lost blocks reads as
        uncharged), and no later sample repairs it. The measured voltage gives the charge
        again, ``q_p = C_p v_p`` (Eq. 10, 12), but only together with a strain, which one
        voltage cannot separate from the charge: the strain is taken at rest under the load
        estimated before the gap (:func:`rest_charge_and_strain`). That is exact for a
        stack at rest and wrong by the strain a load change during the gap caused, so the
        integral is kept while the two charges agree within ``tolerance`` (the charge a few %
        of strain explain, Eq. 7: d ln C_p = kappa d eps / (1 - eps)) and replaced when they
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
        v, i = _check_block(voltage, current)
        cfg, prm = self.config, self.params
        decay = self._charge.decay ** max(int(missing), 0)  # Eq. (10) with the current unknown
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
        if not (np.isfinite(x).all() and np.isfinite(p).all()):
            return 'non-finite state or covariance'
        if np.any(np.diag(p) < 0.0):
            return 'negative variance in the covariance'
        if abs(x[0]) > max_strain or abs(x[2]) > max_strain:
            return f'strain {x[0]:.3g} / Maxwell strain {x[2]:.3g} beyond +-{max_strain:g}'
        if abs(x[3]) > max_tension:
            return f'load tension {x[3]:.3g} Pa beyond +-{max_tension:g} Pa'
        return ''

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
        v, i = _check_block(voltage, current)
        cfg = self.config
        q = self._charge.integrate(i)
        q_in = np.empty_like(q)  # charge entering each sample's prediction step
        q_in[0] = self._q_prev
        q_in[1:] = q[:-1]
        zeta = np.where(np.abs(q_in) > cfg.zeta_switch_charge, cfg.zeta_high, cfg.zeta_low)
        y = v - self.params.r_s * i  # Eq. (12): y_m = v_DE,m - R_s i_DE,m
        observable = np.abs(q) >= cfg.min_charge  # Eq. (15)
        self._run(q_in, q, y, observable, zeta)
        self._q_prev = float(q[-1])
        x, p = self._get_state()
        return self._estimate(x, p, float(q[-1]), bool(observable[-1]),
                              int(observable.size - np.count_nonzero(observable)),
                              float(zeta[-1]))

    def _estimate(self, x: NDArray[np.float64], p: NDArray[np.float64], q: float,
                  observable: bool, held: int, zeta: float) -> EkfEstimate:
        prm = self.params
        e = float(x[0])
        c_p = float(mat.capacitance(e, prm))
        return EkfEstimate(
            strain=e, strain_rate=float(x[1]), maxwell_strain=float(x[2]),
            load_tension=float(x[3]), load_force=float(x[3] * mat.area(e, prm)),
            displacement=e * prm.z0, charge=q, energy=0.5 * q * q / c_p, capacitance=c_p,
            voltage_p=q / c_p, covariance=p.copy(), observable=observable,
            held_samples=held, zeta=zeta)

    # Implemented by the subclasses.
    def _set_state(self, x: NDArray[np.float64], p: NDArray[np.float64]) -> None:
        raise NotImplementedError

    def _get_state(self) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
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


class _StackEkf(ExtendedKalmanFilter):
    """filterpy's EKF with the nonlinear Euler prediction of Eq. (13) as ``predict_x``."""

    def __init__(self, params: StackParameters, dt: float) -> None:
        super().__init__(dim_x=4, dim_z=1)
        self.params = params
        self.dt = dt

    def predict_x(self, u: float = 0.0) -> None:
        """x_p = x + T f(x, u), u = q_p (the prediction step of Fig. 3)."""
        x = self.x[:, 0]
        self.x = (x + self.dt * state_derivative(x, u, self.params)).reshape(4, 1)


class FilterpyEkf(_EkfBase):
    """
    Reference EKF on ``filterpy.kalman.ExtendedKalmanFilter`` (about 5x slower than lean).

    :param config: filter configuration.
    :param params: the estimator's stack parameters.
    """

    def _set_state(self, x: NDArray[np.float64], p: NDArray[np.float64]) -> None:
        self._kf = _StackEkf(self.params, self.config.sample_time)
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
            kf.F = np.eye(4) + dt * state_jacobian(kf.x[:, 0], q_in[k], prm)  # Eq. (17)
            kf.Q = zeta[k] * self._q_noise
            kf.predict(u=q_in[k])
            if observable[k]:
                kf.update(np.array([[y[k]]]), h_jac, h_x, args=(q[k],), hx_args=(q[k],))


class LeanEkf(_EkfBase):
    """
    The same EKF as :class:`FilterpyEkf`, unrolled in scalar Python (a few us per sample).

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

    def _run(self, q_in: NDArray[np.float64], q: NDArray[np.float64], y: NDArray[np.float64],
             observable: NDArray[np.bool_], zeta: NDArray[np.float64]) -> None:
        prm = self.params
        t = self.config.sample_time
        r_meas = self.config.measurement_noise
        kap = prm.kappa
        g = prm.gamma1
        y3 = prm.youngs_modulus / 3.0
        eta_e = prm.eta_e
        e1 = prm.e1
        r = prm.e1 / prm.eta1
        inv_vc = 1.0 / (prm.volume * prm.c_p0)
        inv_c0 = 1.0 / prm.c_p0
        m = 1.0 - t * r
        tr = t * r
        tgam = t * g
        qn = self._q_noise
        q00, q01, q02, q03 = qn[0]
        q11, q12, q13 = qn[1, 1:]
        q22, q23 = qn[2, 2:]
        q33 = qn[3, 3]
        e, ed, ee, sl = self._x
        p00, p01, p02, p03, p11, p12, p13, p22, p23, p33 = self._p
        for uk, qk, yk, obs, z in zip(q_in.tolist(), q.tolist(), y.tolist(),
                                      observable.tolist(), zeta.tolist()):
            # Prediction, Eq. (13) and (16)-(17), from the previous posterior.
            s = 1.0 - e
            inv_s = 1.0 / s
            el = uk * uk * s ** kap * inv_vc  # beta sigma_el, Eq. (11)
            sact = el - y3 * (inv_s - s * s) - eta_e * ed - e1 * ee  # Eq. (2), (3)
            tg = tgam * inv_s
            dsig = sact - sl
            a = tg * (dsig * inv_s - y3 * (inv_s * inv_s + 2.0 * s) - kap * el * inv_s)
            b1 = 1.0 - tg * eta_e
            c = -tg * e1
            d = -tg
            e, ed, ee = e + t * ed, ed + tg * dsig, ee + t * ed - tr * ee
            # M = Phi P; Phi rows: (1 T 0 0), (a b1 c d), (0 T m 0), (0 0 0 1).
            m00 = p00 + t * p01
            m01 = p01 + t * p11
            m02 = p02 + t * p12
            m03 = p03 + t * p13
            m10 = a * p00 + b1 * p01 + c * p02 + d * p03
            m11 = a * p01 + b1 * p11 + c * p12 + d * p13
            m12 = a * p02 + b1 * p12 + c * p22 + d * p23
            m13 = a * p03 + b1 * p13 + c * p23 + d * p33
            m21 = t * p11 + m * p12
            m22 = t * p12 + m * p22
            m23 = t * p13 + m * p23
            # P_p = M Phi^T + zeta Q (upper triangle).
            p00 = m00 + t * m01 + z * q00
            p01 = a * m00 + b1 * m01 + c * m02 + d * m03 + z * q01
            p02 = t * m01 + m * m02 + z * q02
            p03 = m03 + z * q03
            p11 = a * m10 + b1 * m11 + c * m12 + d * m13 + z * q11
            p12 = t * m11 + m * m12 + z * q12
            p13 = m13 + z * q13
            p22 = t * m21 + m * m22 + z * q22
            p23 = m23 + z * q23
            p33 = p33 + z * q33
            if not obs:
                continue
            # Correction, Eq. (13) and (18), at the predicted state.
            s = 1.0 - e
            sk = s ** kap * inv_c0 * qk
            h = -kap * sk / s
            innov = yk - sk
            ss = h * h * p00 + r_meas
            k0 = h * p00 / ss
            k1 = h * p01 / ss
            k2 = h * p02 / ss
            k3 = h * p03 / ss
            e += k0 * innov
            ed += k1 * innov
            ee += k2 * innov
            sl += k3 * innov
            # Joseph form with c^T = (h 0 0 0): P_ij - h K_i P_0j - h K_j P_0i + K_i K_j S.
            hk0, hk1, hk2, hk3 = h * k0, h * k1, h * k2, h * k3
            n00 = p00 - 2.0 * hk0 * p00 + k0 * k0 * ss
            n01 = p01 - hk0 * p01 - hk1 * p00 + k0 * k1 * ss
            n02 = p02 - hk0 * p02 - hk2 * p00 + k0 * k2 * ss
            n03 = p03 - hk0 * p03 - hk3 * p00 + k0 * k3 * ss
            p11 = p11 - 2.0 * hk1 * p01 + k1 * k1 * ss
            p12 = p12 - hk1 * p02 - hk2 * p01 + k1 * k2 * ss
            p13 = p13 - hk1 * p03 - hk3 * p01 + k1 * k3 * ss
            p22 = p22 - 2.0 * hk2 * p02 + k2 * k2 * ss
            p23 = p23 - hk2 * p03 - hk3 * p02 + k2 * k3 * ss
            p33 = p33 - 2.0 * hk3 * p03 + k3 * k3 * ss
            p00, p01, p02, p03 = n00, n01, n02, n03
        self._x = [e, ed, ee, sl]
        self._p = [p00, p01, p02, p03, p11, p12, p13, p22, p23, p33]


class CompiledEkf(LeanEkf):
    """
    :class:`LeanEkf`'s recursion compiled by numba (:mod:`de_self_sensing.ekf_kernel`).

    The state is kept in numpy arrays the kernel updates in place; everything else (gap
    resume, divergence guard, estimates) is :class:`LeanEkf`'s.
    """

    def __init__(self, config: EkfConfig | None = None,
                 params: StackParameters | None = None) -> None:
        from de_self_sensing import ekf_kernel
        if not ekf_kernel.AVAILABLE:
            msg = f'the compiled EKF needs numba: {ekf_kernel.IMPORT_ERROR}'
            raise EkfError(msg)
        self._kernel = ekf_kernel.run_block
        self._block_kernel = ekf_kernel.step_block
        self._out = np.zeros(6)
        super().__init__(config, params)
        prm, cfg = self.params, self.config
        t = cfg.sample_time
        r = prm.e1 / prm.eta1
        self._consts = np.array([t, cfg.measurement_noise, prm.kappa, t * prm.gamma1,
                                 prm.youngs_modulus / 3.0, prm.eta_e, prm.e1, t * r,
                                 1.0 - t * r, 1.0 / (prm.volume * prm.c_p0), 1.0 / prm.c_p0])
        ekf_kernel.warm_up()

    def _set_state(self, x: NDArray[np.float64], p: NDArray[np.float64]) -> None:
        self._xa = np.array([float(v) for v in x])
        self._pa = np.array([float(p[i, j]) for i in range(4) for j in range(i, 4)])

    def _get_state(self) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        self._x = self._xa.tolist()
        self._p = self._pa.tolist()
        return super()._get_state()

    def step_block(self, voltage: ArrayLike, current: ArrayLike) -> EkfEstimate:
        """:meth:`_EkfBase.step_block`, the whole block in one compiled call."""
        v = np.ascontiguousarray(voltage, dtype=np.float64)
        i = np.ascontiguousarray(current, dtype=np.float64)
        if v.ndim != 1 or v.shape != i.shape or v.size == 0:
            _check_block(v, i)  # raises with the message of the other implementations
        cfg, charge = self.config, self._charge
        settings = np.array([charge._a, charge._b, cfg.zeta_switch_charge, cfg.zeta_high,
                             cfg.zeta_low, cfg.min_charge, self.params.r_s])
        out = self._out
        self._block_kernel(v, i, charge._q, self._q_prev, settings, self._xa, self._pa,
                           self._consts, self._q_noise, out)
        if out[5] == 0.0:
            msg = 'voltage and current samples must be finite'
            raise EkfError(msg)
        charge._q = float(out[0])
        self._q_prev = float(out[1])
        x, p = self._get_state()
        return self._estimate(x, p, float(out[1]), bool(out[2]), int(out[3]), float(out[4]))

    def _run(self, q_in: NDArray[np.float64], q: NDArray[np.float64], y: NDArray[np.float64],
             observable: NDArray[np.bool_], zeta: NDArray[np.float64]) -> None:
        self._kernel(np.ascontiguousarray(q_in, dtype=np.float64),
                     np.ascontiguousarray(q, dtype=np.float64),
                     np.ascontiguousarray(y, dtype=np.float64),
                     np.ascontiguousarray(observable, dtype=np.bool_),
                     np.ascontiguousarray(zeta, dtype=np.float64),
                     self._xa, self._pa, self._consts, self._q_noise)


Implementation = Literal['auto', 'compiled', 'lean', 'filterpy']


def compiled_available() -> bool:
    """Whether :class:`CompiledEkf` can run here (numba importable)."""
    from de_self_sensing import ekf_kernel
    return ekf_kernel.AVAILABLE


def make_ekf(config: EkfConfig | None = None, params: StackParameters | None = None, *,
             implementation: Implementation = 'lean') -> LeanEkf | FilterpyEkf:
    """
    Build the EKF.

    :param config: filter configuration (defaults: the paper's).
    :param params: the estimator's stack parameters (defaults: Table 1).
    :param implementation: ``'compiled'`` (numba, fastest), ``'lean'`` (pure Python,
        unrolled), ``'filterpy'`` (the readable reference) or ``'auto'`` (compiled where
        numba is available, else lean).
    :raises EkfError: on an unknown implementation, or 'compiled' without numba.
    """
    if implementation == 'auto':
        implementation = 'compiled' if compiled_available() else 'lean'
    if implementation == 'compiled':
        return CompiledEkf(config, params)
    if implementation == 'lean':
        return LeanEkf(config, params)
    if implementation == 'filterpy':
        return FilterpyEkf(config, params)
    msg = ("implementation must be 'auto', 'compiled', 'lean' or 'filterpy', got "
           f'{implementation!r}')
    raise EkfError(msg)


class SensorBasedEstimator:
    """
    The paper's sensor-based comparison: the strain comes from the laser sensor.

    The charge is integrated from the current exactly as in the EKF (Eq. 10); energy and
    capacitance use the measured strain, ``U = q^2 / (2 C_p(eps_laser))`` (Eq. 7, 11). The
    load comes from the static force balance Eq. (19), ``sigma_load = 2 U / V -
    sigma_elast(eps)``, which ignores inertia, viscosity and the Maxwell element (correct
    in steady state only), or is NaN with ``static_load=False``. Strain rate and Maxwell
    strain are NaN; the covariance is empty.

    :param params: stack parameters.
    :param sample_rate: sample rate of the current, Hz, > 0.
    :param initial_charge: charge at the first sample, C.
    :param static_load: estimate the load from Eq. (19) (True) or report NaN.
    """

    def __init__(self, params: StackParameters | None = None, sample_rate: float = 20.0e3,
                 initial_charge: float = 0.0, *, static_load: bool = True) -> None:
        if not (math.isfinite(sample_rate) and sample_rate > 0.0):
            msg = f'sample_rate must be finite and > 0 Hz, got {sample_rate!r}'
            raise EkfError(msg)
        self.params = params if params is not None else StackParameters()
        self.static_load = static_load
        self._charge = ChargeIntegrator(self.params.tau_p, sample_rate, initial_charge)

    def step_block(self, current: ArrayLike, strain: float) -> EkfEstimate:
        """
        Integrate one block of current and combine it with the measured strain.

        :param current: measured terminal current, A, shape (n,).
        :param strain: laser-measured strain at the block's last sample, 1, < 1.
        :returns: the estimate at the block's last sample.
        """
        i = np.asarray(current, dtype=float)
        if i.ndim != 1 or i.size == 0 or not np.all(np.isfinite(i)):
            msg = f'current must be a non-empty finite 1-D array, got shape {i.shape}'
            raise EkfError(msg)
        if not (math.isfinite(strain) and strain < 1.0):
            msg = f'strain must be finite and < 1, got {strain!r}'
            raise EkfError(msg)
        prm = self.params
        q = float(self._charge.integrate(i)[-1])
        c_p = float(mat.capacitance(strain, prm))
        energy = 0.5 * q * q / c_p
        if self.static_load:
            sigma = float(mat.static_load_tension(energy, strain, prm))  # Eq. (19)
            force = sigma * float(mat.area(strain, prm))
        else:
            sigma = force = math.nan
        return EkfEstimate(
            strain=strain, strain_rate=math.nan, maxwell_strain=math.nan, load_tension=sigma,
            load_force=force, displacement=strain * prm.z0, charge=q, energy=energy,
            capacitance=c_p, voltage_p=q / c_p, covariance=np.empty((0, 0)), observable=True,
            held_samples=0, zeta=math.nan)
