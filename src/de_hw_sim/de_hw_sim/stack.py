"""
DE stack transducer: the electromechanical truth model of Hoffstadt & Maas (2019).

Source: 001_ecc4d4a109eb0710.txt, Section 2, stack Eq. (2)-(9) and (10)-(12), Table 1. Strain
``eps`` is the compression strain ``eps_z = dz / z_0`` (positive when the stack gets
thinner); the load tension ``sigma_load`` is positive in tension (it pulls the stack apart
and lowers ``eps``). SI units throughout.

State ``x = [eps, eps_dot, eps_1, q_p]``:

- ``eps`` [1] compression strain, ``eps_dot`` [1/s] its rate,
- ``eps_1`` [1] strain of the Maxwell element's spring ``E_1``,
- ``q_p`` [C] charge on the capacitance ``C_p``.

Input ``u = [i_p, F_load]``: the current ``i_p`` [A] through ``R_s`` into the ``C_p || R_p``
node (the terminal current ``i_DE``) and the external load force [N], tension positive.

Equations::

    sigma_elast = Y / 3 (1 / (1 - eps) - (1 - eps)^2)               # stack Eq. (3), Pa
    C_p         = C_p0 / (1 - eps)^kappa                            # stack Eq. (7), F
    R_p         = R_p0 (1 - eps)^kappa,  R_p C_p = tau_p            # stack Eq. (8), (9)
    U           = q_p^2 / (2 C_p),  v_p = q_p / C_p                 # stack Eq. (11), (12)
    beta sigma_el = c_el U / V,  c_el = 2                           # stack Eq. (4), Pa
    sigma_act   = beta sigma_el - sigma_elast - eta_E eps_dot - E_1 eps_1   # stack Eq. (2)
    sigma_load  = F_load / A(eps),  A(eps) = A_0 / (1 - eps),  A_0 = V / z_0  # stack Eq. (21)
    d eps / dt      = eps_dot                                       # stack Eq. (6), row 1
    d eps_dot / dt  = gamma_1 (sigma_act - sigma_load) / (1 - eps)  # stack Eq. (6), (13), (23)
    d eps_1 / dt    = eps_dot - E_1 / eta_1 eps_1                   # stack Eq. (6), row 3
    d q_p / dt      = i_p - q_p / tau_p                             # stack Eq. (10)

with ``gamma_1 = V / (m_B z_0^2)`` (stack Eq. 13).

Reading of the paper, and what was chosen where it is silent or ambiguous:

- stack Eq. (6) as extracted lost its first row (``d eps/dt = eps_dot``) and prints the second as
  ``gamma_1 (eps_dot sigma_act - sigma_load) / (1 - eps)``. The row is derived here from the
  force balance instead: the mass ``m_B`` moved over ``z_0`` obeys
  ``m_B z_0 eps_ddot = (sigma_act - sigma_load) A(eps)`` with ``A(eps) = A_0 / (1 - eps)``
  (stack Eq. 21), which is ``gamma_1 (sigma_act - sigma_load) / (1 - eps)``, the same as
  stack Eq. (13) and (23) print. The stray ``eps_dot`` factor is an extraction artefact.
- The electrical state is the charge ``q_p`` (stack Eq. 10), not the energy of stack Eq. (6).
  Eq. (6)'s energy row ``dU/dt = -2 U (eps_dot / (1 - eps) + 1 / tau_p) + p'`` holds for
  ``kappa = 2``;
  with Table 1's ``kappa = 1.85`` the charge form gives
  ``dU/dt = v_p i_p - 2 U / tau_p - kappa U eps_dot / (1 - eps)`` exactly, and keeps the truth
  consistent with the charge integration the self-sensing estimator does (stack Eq. 10-12).
- The electrostatic tension is stack Eq. (4), ``2 U / V``, as the paper uses it in stack Eq. (11),
(16),
  (19)-(21). With ``kappa != 2`` this is not the derivative of the field energy at constant
  charge (that would be ``kappa U / V``), so a stroke cycle at constant charge does not
  conserve energy exactly (a 7.5 % difference in the electromechanical coupling term).
  ``StackConfig.electrostatic_factor`` (``c_el``) keeps this choice in one place: 2.0 is the
  paper's model; set it to ``kappa`` for an energy-conserving plant (model mismatch studies).
- ``sigma_load = F_load / A(eps)`` uses the deformed area of stack Eq. (21), as the brief and the
  paper's stack Eq. (21) do.
- ``R_s`` (Table 1, 135 kOhm) is carried in the config for the power stage and the terminal
  voltage ``v_DE = v_p + R_s i_p`` (stack Eq. 12); it does not enter the state equations.
- Valid range: ``-0.5 < eps < 0.9``; outside it the integrator raises (the neo-Hookean law
  diverges at ``eps -> 1``).

Parameter values (Table 1 unless stated): ``Y = 1.08 MPa``, ``eta_E = 490 Pa s``,
``E_1 = 155 kPa``, ``eta_1 = 1.7 kPa s``, ``V = 1.4 cm^3``, ``m_B = 0.5 g``,
``z_0 = N d_0 = 9.6 mm``, ``tau_p = 24 s``, ``C_p0 = 6 nF``, ``R_s = 135 kOhm``,
``kappa = 1.85`` (Section 2, text after stack Eq. 7). Derived: ``gamma_1 = 30.4``,
``A_0 = 1.458 cm^2``, ``R_p0 = tau_p / C_p0 = 4 GOhm``.

Integration: :func:`rk4_step` is a classical fourth-order Runge-Kutta step over one sample with
the inputs held (zero-order hold of the sample-average current, which moves the exact charge of
the sample), in plain floats for speed (about 2.5 us per step in CPython). The mechanical poles
at the paper's parameters are about -11.7e3, -3.2e3 and -79 1/s, so one step of 50 us
(20 kHz) has ``|lambda h| <= 0.6``. Against ``solve_ivp`` (DOP853, rtol 1e-11) over a 5 ms
charge injection with a load step the strain error is 6e-4 of its peak with one step per
sample and 3e-5 with two, so :class:`StackIntegrator` takes ``substeps = 2`` steps per sample
by default (about 5 us per sample).

Held strain (:class:`HeldStackIntegrator`): the test rig of Section 5.1 (Fig. 5) can clamp the
stack between the load cell and the voice-coil drive. Fig. 8 and Fig. 13 are measured
*blocked* (the drive held still, "so that it cannot deform (eps_z = 0)"), Fig. 14 with the
drive *position-controlled* (a strain step to 1 %). Then the strain is not a state of the
transducer any more but the drive's position, and the load cell reads the force that holds
it there. The drive is modelled as an ideal position servo with a critically damped
response of time constant ``tau_d`` to a stepwise strain reference ``r`` (the paper gives no
drive dynamics; :class:`DriveConfig`)::

    eps_ddot = (r - eps) / tau_d^2 - 2 eps_dot / tau_d          # drive, solved exactly
    d eps_1 / dt = eps_dot - E_1 / eta_1 eps_1                  # stack Eq. (6), row 3
    d q_p / dt   = i_p - q_p / tau_p                            # stack Eq. (10)
    F_load = A(eps) sigma_act - m_B z_0 eps_ddot                # stack Eq. (2), (6) solved for it

(tension positive). The transducer's force does not move the drive (it is stiff against the
stack's few newtons), so the ``load_force`` input is ignored; the last row is the force
balance of stack Eq. (6) solved for the load: in a blocked steady state (``eps = eps_dot = 0``,
``eps_1 -> 0``) it is the blocking force ``F = A_0 2 U / V = 2 U / z_0`` (2.5 N at 12 mJ),
the ``F_act = A sigma_act`` of stack Eq. (21). The drive's position and rate are advanced with the
closed-form solution of its critically damped response over each sub-step (the reference
held), ``eps_1`` and ``q_p`` with RK4 using the drive's rate at the stage times.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
from numpy.typing import NDArray

from de_hw_sim.bench_model import BenchModelError
from de_hw_sim.checks import require_count
from de_hw_sim.checks import require_positive
from de_hw_sim.checks import require_positive_fields

# Strain range inside which the model is integrated; beyond it the neo-Hookean law is
# meaningless for this stack (eps -> 1 diverges).
STRAIN_MIN = -0.5
STRAIN_MAX = 0.9


class StackModelError(BenchModelError):
    """The stack model was configured with, or driven into, a value it cannot take."""


@dataclasses.dataclass(frozen=True)
class StackConfig:
    """
    Parameters of the DE stack transducer (Table 1 of Hoffstadt & Maas 2019).

    :param youngs_modulus: Y, Pa (stack Eq. 3).
    :param eta_e: eta_E, Pa s (stack Eq. 2).
    :param e1: E_1, Pa (stack Eq. 2).
    :param eta1: eta_1, Pa s (stack Eq. 6).
    :param volume: V, m^3 (stack Eq. 4, 13).
    :param mass: m_B, kg (stack Eq. 13).
    :param z0: z_0 = N d_0, m.
    :param tau_p: leakage time constant tau_p = R_p C_p, s (stack Eq. 9).
    :param c_p0: C_p,0, F (stack Eq. 7).
    :param r_s: R_s, ohm (stack Eq. 12).
    :param kappa: strain exponent of C_p and R_p, 1 (stack Eq. 7, 8).
    :param electrostatic_factor: c_el in ``beta sigma_el = c_el U / V``, 1; 2 is stack Eq. (4),
        ``kappa`` makes the coupling energy-conserving.
    """

    youngs_modulus: float = 1.08e6
    eta_e: float = 490.0
    e1: float = 155.0e3
    eta1: float = 1.7e3
    volume: float = 1.4e-6
    mass: float = 0.5e-3
    z0: float = 9.6e-3
    tau_p: float = 24.0
    c_p0: float = 6.0e-9
    r_s: float = 135.0e3
    kappa: float = 1.85
    electrostatic_factor: float = 2.0

    def __post_init__(self) -> None:
        require_positive_fields(self, error=StackModelError)

    @property
    def gamma1(self) -> float:
        """gamma_1 = V / (m_B z_0^2), m/kg (stack Eq. 13)."""
        return self.volume / (self.mass * self.z0 ** 2)

    @property
    def area0(self) -> float:
        """Undeformed transducer area A_0 = V / z_0, m^2 (stack Eq. 21)."""
        return self.volume / self.z0

    @property
    def r_p0(self) -> float:
        """R_p,0 = tau_p / C_p,0, ohm (stack Eq. 8, 9)."""
        return self.tau_p / self.c_p0


def neo_hookean_tension(s, y3):
    """
    Neo-Hookean elastic tension sigma_elast = Y / 3 (1 / s - s^2), Pa (stack Eq. 3).

    The one home of stack Eq. 3 here: plain floats (the integrators' hot path) or arrays.

    :param s: 1 - eps_z, 1.
    :param y3: Y / 3, Pa.
    """
    return y3 * (1.0 / s - s * s)


def elastic_tension(strain: float | NDArray[np.float64], config: StackConfig):
    """
    Neo-Hookean elastic tension sigma_elast(eps), Pa (stack Eq. 3).

    :param strain: compression strain eps_z, 1.
    """
    return neo_hookean_tension(1.0 - np.asarray(strain, dtype=float), config.youngs_modulus / 3.0)


def capacitance(strain: float | NDArray[np.float64], config: StackConfig):
    """
    C_p(eps) = C_p,0 / (1 - eps)^kappa, F (stack Eq. 7).

    :param strain: compression strain eps_z, 1.
    """
    return config.c_p0 / (1.0 - np.asarray(strain, dtype=float)) ** config.kappa


def parallel_resistance(strain: float | NDArray[np.float64], config: StackConfig):
    """
    R_p(eps) = R_p,0 (1 - eps)^kappa, ohm (stack Eq. 8).

    :param strain: compression strain eps_z, 1.
    """
    return config.r_p0 * (1.0 - np.asarray(strain, dtype=float)) ** config.kappa


def field_energy(charge, strain, config: StackConfig):
    """
    U_c,diel = q_p^2 / (2 C_p(eps)), J (stack Eq. 11).

    :param charge: q_p, C.
    :param strain: eps_z, 1.
    """
    q = np.asarray(charge, dtype=float)
    return 0.5 * q * q / capacitance(strain, config)


def load_tension(load_force, strain, config: StackConfig):
    """
    sigma_load = F_load / A(eps) with A(eps) = A_0 / (1 - eps), Pa (stack Eq. 21).

    :param load_force: external load force, N, tension positive.
    :param strain: eps_z, 1.
    """
    return np.asarray(load_force, dtype=float) * (1.0 - np.asarray(strain, dtype=float)) / (
        config.area0)


def electrostatic_tension(charge, strain, config: StackConfig):
    """
    beta sigma_el = c_el U / V, Pa (stack Eq. 4 with c_el = 2, stack Eq. 11).

    :param charge: q_p, C.
    :param strain: eps_z, 1.
    """
    return config.electrostatic_factor * field_energy(charge, strain, config) / config.volume


class StackCoefficients:
    """
    The config flattened into floats for the hot path (no attribute chains per sample).

    :param config: the stack parameters.
    """

    __slots__ = ('y3', 'eta_e', 'e1', 'e1_over_eta1', 'gamma1', 'inv_tau', 'kappa',
                 'inv_c0', 'el_over_v', 'inv_area')

    def __init__(self, config: StackConfig) -> None:
        self.y3 = config.youngs_modulus / 3.0
        self.eta_e = config.eta_e
        self.e1 = config.e1
        self.e1_over_eta1 = config.e1 / config.eta1
        self.gamma1 = config.gamma1
        self.inv_tau = 1.0 / config.tau_p
        self.kappa = config.kappa
        self.inv_c0 = 1.0 / config.c_p0
        # c_el U / V = c_el q^2 (1 - eps)^kappa / (2 C_p0 V)
        self.el_over_v = 0.5 * config.electrostatic_factor / (config.c_p0 * config.volume)
        self.inv_area = 1.0 / config.area0


def actuation_tension(
    s: float, eps_dot: float, eps_1: float, q: float, k: StackCoefficients,
) -> float:
    """
    sigma_act = beta sigma_el - sigma_elast - eta_E eps_dot - E_1 eps_1, Pa (stack Eq. 2).

    With ``beta sigma_el = c_el q^2 (1 - eps)^kappa / (2 C_p0 V)`` (stack Eq. 4, 7, 11) and
    sigma_elast of stack Eq. 3; plain floats.

    :param s: 1 - eps_z, 1.
    :param eps_dot: strain rate, 1/s.
    :param eps_1: Maxwell spring strain, 1.
    :param q: charge q_p, C.
    :param k: flattened parameters.
    """
    return (k.el_over_v * q * q * s ** k.kappa - neo_hookean_tension(s, k.y3)
            - k.eta_e * eps_dot - k.e1 * eps_1)


def derivatives_scalar(
    eps: float, eps_dot: float, eps_1: float, q: float, current: float, load_force: float,
    k: StackCoefficients,
) -> tuple[float, float, float, float]:
    """
    The state equations in plain floats: returns (d eps, d eps_dot, d eps_1, d q) / dt.

    :param eps: compression strain, 1.
    :param eps_dot: strain rate, 1/s.
    :param eps_1: Maxwell spring strain, 1.
    :param q: charge q_p, C.
    :param current: i_p into the C_p || R_p node, A.
    :param load_force: external load force, N, tension positive.
    :param k: flattened parameters.
    """
    s = 1.0 - eps
    sigma_act = actuation_tension(s, eps_dot, eps_1, q, k)  # stack Eq. (2), Pa
    sigma_load = load_force * s * k.inv_area  # stack Eq. (21), Pa
    eps_ddot = k.gamma1 * (sigma_act - sigma_load) / s  # stack Eq. (6)/(13), 1/s^2
    eps_1_dot = eps_dot - k.e1_over_eta1 * eps_1  # stack Eq. (6), 1/s
    q_dot = current - q * k.inv_tau  # stack Eq. (10), A
    return eps_dot, eps_ddot, eps_1_dot, q_dot


def derivatives(
    t: float, x: NDArray[np.float64], u: NDArray[np.float64], config: StackConfig
) -> NDArray[np.float64]:
    """
    State derivative f(t, x, u, params) -> x_dot (stack Eq. 6, 10), for solve_ivp and analysis.

    :param t: time, s (unused: the model is time-invariant).
    :param x: state [eps, eps_dot, eps_1, q_p] in 1, 1/s, 1, C.
    :param u: input [i_p (A), F_load (N, tension positive)].
    :param config: stack parameters.
    :returns: x_dot in 1/s, 1/s^2, 1/s, A.
    """
    k = StackCoefficients(config)
    return np.array(derivatives_scalar(float(x[0]), float(x[1]), float(x[2]), float(x[3]),
                                       float(u[0]), float(u[1]), k))


def rk4_step(
    eps: float, eps_dot: float, eps_1: float, q: float, current: float, load_force: float,
    h: float, k: StackCoefficients,
) -> tuple[float, float, float, float]:
    """
    One classical Runge-Kutta step of length ``h`` (s) with the inputs held.

    :returns: the state after ``h`` as (eps, eps_dot, eps_1, q).
    """
    f = derivatives_scalar
    a0, a1, a2, a3 = f(eps, eps_dot, eps_1, q, current, load_force, k)
    hh = 0.5 * h
    b0, b1, b2, b3 = f(eps + hh * a0, eps_dot + hh * a1, eps_1 + hh * a2, q + hh * a3,
                       current, load_force, k)
    c0, c1, c2, c3 = f(eps + hh * b0, eps_dot + hh * b1, eps_1 + hh * b2, q + hh * b3,
                       current, load_force, k)
    d0, d1, d2, d3 = f(eps + h * c0, eps_dot + h * c1, eps_1 + h * c2, q + h * c3,
                       current, load_force, k)
    h6 = h / 6.0
    return (eps + h6 * (a0 + 2.0 * (b0 + c0) + d0),
            eps_dot + h6 * (a1 + 2.0 * (b1 + c1) + d1),
            eps_1 + h6 * (a2 + 2.0 * (b2 + c2) + d2),
            q + h6 * (a3 + 2.0 * (b3 + c3) + d3))


class _SampledStack:
    """
    What both integrators share: the sample period and its steps, the state, C_p.

    :param config: stack parameters.
    :param sample_time: sample period T, s (> 0).
    :param substeps: steps per sample, >= 1.
    """

    def __init__(self, config: StackConfig, sample_time: float, substeps: int) -> None:
        owner = type(self).__name__
        require_positive(owner, 'sample_time', sample_time, 's', error=StackModelError)
        require_count(owner, 'substeps', substeps, 1, error=StackModelError)
        self.config = config
        self.coefficients = StackCoefficients(config)
        self.sample_time = sample_time
        self.substeps = substeps
        self._h = sample_time / substeps
        self.eps = self.eps_dot = self.eps_1 = self.q = 0.0

    @property
    def state(self) -> NDArray[np.float64]:
        """[eps (1), eps_dot (1/s), eps_1 (1), q_p (C)]."""
        return np.array([self.eps, self.eps_dot, self.eps_1, self.q])

    def capacitance(self) -> float:
        """C_p at the present strain, F (stack Eq. 7)."""
        return self.config.c_p0 / (1.0 - self.eps) ** self.config.kappa


class StackIntegrator(_SampledStack):
    """
    The stack's state advanced sample by sample with RK4 (``substeps`` steps per sample).

    :param config: stack parameters.
    :param sample_time: sample period T, s (> 0).
    :param substeps: RK4 steps per sample, >= 1.
    :param state: initial state [eps, eps_dot, eps_1, q_p]; zeros (uncharged, at rest) if None.
    """

    def __init__(
        self, config: StackConfig, sample_time: float, *, substeps: int = 2,
        state: NDArray[np.float64] | None = None,
    ) -> None:
        super().__init__(config, sample_time, substeps)
        x = np.zeros(4) if state is None else np.asarray(state, dtype=float)
        if x.shape != (4,) or not np.all(np.isfinite(x)):
            msg = f'state must be 4 finite values [eps, eps_dot, eps_1, q_p], got {x!r}'
            raise StackModelError(msg)
        self.eps, self.eps_dot, self.eps_1, self.q = (float(v) for v in x)

    def step(self, current: float, load_force: float) -> None:
        """
        Advance one sample with ``current`` (A into C_p || R_p) and ``load_force`` (N) held.

        :raises StackModelError: if the strain leaves (-0.5, 0.9) or the state is not finite.
        """
        k = self.coefficients
        h = self._h
        x = (self.eps, self.eps_dot, self.eps_1, self.q)
        try:
            for _ in range(self.substeps):
                x = rk4_step(x[0], x[1], x[2], x[3], current, load_force, h, k)
            ok = STRAIN_MIN < x[0] < STRAIN_MAX  # also False for NaN
        except (ArithmeticError, TypeError):  # (1 - eps) < 0 in a stage: complex power
            ok = False
        if not ok:
            msg = (f'stack strain left the model range ({STRAIN_MIN}, {STRAIN_MAX}): '
                   f'eps = {x[0]} (load force {load_force} N, charge {x[3]} C)')
            raise StackModelError(msg)
        self.eps, self.eps_dot, self.eps_1, self.q = x

    def run(self, current, load_force) -> NDArray[np.float64]:
        """
        Advance one sample per entry of ``current`` and ``load_force`` (arrays, same length).

        :returns: the states after each sample, shape (n, 4).
        """
        current = np.asarray(current, dtype=float)
        load = np.broadcast_to(np.asarray(load_force, dtype=float), current.shape)
        out = np.empty((current.size, 4))
        for i in range(current.size):
            self.step(float(current[i]), float(load[i]))
            out[i] = (self.eps, self.eps_dot, self.eps_1, self.q)
        return out


def static_strain(
    voltage: float, load_force: float = 0.0, config: StackConfig | None = None, *,
    constant_capacitance: bool = False,
) -> float:
    """
    Static compression strain at a held voltage v_p and load (stack Eq. 19 with stack Eq. 3, 4, 7,
    21).

    Solves ``c_el U / V = sigma_elast(eps) + F / A(eps)`` with ``U = C_p(eps) v_p^2 / 2``.

    :param voltage: v_p, V.
    :param load_force: external load force, N, tension positive.
    :param config: stack parameters (paper's defaults if None).
    :param constant_capacitance: use C_p,0 instead of C_p(eps) (the notes' reading).
    :returns: eps_z, 1.
    """
    from scipy.optimize import brentq

    config = StackConfig() if config is None else config
    kappa = 0.0 if constant_capacitance else config.kappa

    def residual(eps: float) -> float:
        u = 0.5 * config.c_p0 * voltage ** 2 / (1.0 - eps) ** kappa
        return (config.electrostatic_factor * u / config.volume
                - float(elastic_tension(eps, config))
                - float(load_tension(load_force, eps, config)))

    return float(brentq(residual, STRAIN_MIN, 0.5, xtol=1e-14))


@dataclasses.dataclass(frozen=True)
class DriveConfig:
    """
    The test rig's voice-coil drive in position control (Fig. 5), holding the stack's strain.

    The strain reference is ``step_strains[k]`` from ``step_times[k]`` on; the first step is
    at 0 s and gives the initial strain (the stack starts at rest there). A reference change
    takes effect at the first sample at or after its time.

    :param step_times: s, the first 0, strictly increasing.
    :param step_strains: compression strain references, 1, each in (-0.5, 0.9).
    :param time_constant: tau_d of the drive's critically damped step response, s (> 0); the
        10-90 % rise of a step is 3.36 tau_d.
    """

    step_times: tuple[float, ...] = (0.0,)
    step_strains: tuple[float, ...] = (0.0,)
    time_constant: float = 1.0e-3

    def __post_init__(self) -> None:
        times, strains = tuple(self.step_times), tuple(self.step_strains)
        if not times or len(times) != len(strains):
            msg = (f'DriveConfig: step_times and step_strains must be non-empty and as long '
                   f'as each other, got {times!r} and {strains!r}')
            raise StackModelError(msg)
        if not all(math.isfinite(v) for v in (*times, *strains)):
            msg = f'DriveConfig: steps must be finite, got {times!r} and {strains!r}'
            raise StackModelError(msg)
        if times[0] != 0.0 or any(b <= a for a, b in zip(times, times[1:])):
            msg = f'DriveConfig.step_times must start at 0 s and increase, got {times!r}'
            raise StackModelError(msg)
        if not all(STRAIN_MIN < e < STRAIN_MAX for e in strains):
            msg = (f'DriveConfig.step_strains must lie in ({STRAIN_MIN}, {STRAIN_MAX}), '
                   f'got {strains!r}')
            raise StackModelError(msg)
        require_positive('DriveConfig', 'time_constant', self.time_constant, 's',
                         error=StackModelError)

    def reference(self, t: float) -> float:
        """
        The strain reference in force at time ``t``, 1.

        :param t: s.
        """
        value = self.step_strains[0]
        for ts, e in zip(self.step_times, self.step_strains):
            if t + 1e-12 >= ts:
                value = e
        return value


def drive_response(e0: float, v0: float, omega: float, t: float) -> tuple[float, float]:
    """
    Critically damped servo, closed form: (position error, rate) after ``t``.

    Solves ``e_ddot = -omega^2 e - 2 omega e_dot`` from ``e(0) = e0``, ``e_dot(0) = v0``:
    ``e(t) = (e0 + (v0 + omega e0) t) exp(-omega t)``,
    ``e_dot(t) = (v0 - omega (v0 + omega e0) t) exp(-omega t)``.

    :param e0: position error eps - r, 1.
    :param v0: rate, 1/s.
    :param omega: 1 / tau_d, 1/s.
    :param t: s, >= 0.
    """
    b = v0 + omega * e0
    decay = math.exp(-omega * t)
    return (e0 + b * t) * decay, (v0 - omega * b * t) * decay


class HeldStackIntegrator(_SampledStack):
    """
    The stack with its strain held by the position-controlled drive (blocked or stepped).

    Same sample interface as :class:`StackIntegrator` (``eps``, ``eps_dot``, ``eps_1``,
    ``q``, :meth:`step`, :attr:`state`, :meth:`capacitance`) plus :meth:`load_force`, the
    load cell's force. The ``load_force`` argument of :meth:`step` is ignored: the drive, not
    an applied force, sets the strain.

    :param config: stack parameters.
    :param drive: the drive's strain reference and dynamics.
    :param sample_time: sample period T, s (> 0).
    :param substeps: steps per sample, >= 1.
    :param charge: q_p at t = 0, C (the stack at rest at the first reference strain).
    """

    def __init__(
        self, config: StackConfig, drive: DriveConfig, sample_time: float, *,
        substeps: int = 2, charge: float = 0.0,
    ) -> None:
        super().__init__(config, sample_time, substeps)
        if not math.isfinite(charge):
            msg = f'charge must be finite, got {charge}'
            raise StackModelError(msg)
        self.drive = drive
        self._omega = 1.0 / drive.time_constant
        self._samples = 0  # samples advanced so far: t = samples * T
        self.reference = drive.reference(0.0)  # the reference over the next sample
        self.eps = self.reference
        self.eps_dot = 0.0
        self.eps_1 = 0.0
        self.q = float(charge)

    def strain_acceleration(self) -> float:
        """eps_ddot of the drive at the present state, 1/s^2."""
        w = self._omega
        return w * w * (self.reference - self.eps) - 2.0 * w * self.eps_dot

    def load_force(self) -> float:
        """
        Force the drive exerts on the stack (the load cell), N, tension positive.

        ``F = A(eps) sigma_act - m_B z_0 eps_ddot`` (stack Eq. 2, 6, 21) at the present state.
        """
        s = 1.0 - self.eps
        sigma_act = actuation_tension(s, self.eps_dot, self.eps_1, self.q, self.coefficients)
        cfg = self.config
        return (sigma_act * cfg.area0 / s
                - cfg.mass * cfg.z0 * self.strain_acceleration())

    def step(self, current: float, load_force: float = 0.0) -> None:
        """
        Advance one sample with ``current`` (A into C_p || R_p) held; ``load_force`` unused.

        :raises StackModelError: if the state is not finite.
        """
        del load_force  # the drive sets the strain
        k = self.coefficients
        h, w, r = self._h, self._omega, self.reference
        a = k.e1_over_eta1
        inv_tau = k.inv_tau
        e, v, e1, q = self.eps - r, self.eps_dot, self.eps_1, self.q
        for _ in range(self.substeps):
            _, v_mid = drive_response(e, v, w, 0.5 * h)
            e_end, v_end = drive_response(e, v, w, h)
            # RK4 of the linear rows with the drive's rate at the stage times
            k1 = v - a * e1
            k2 = v_mid - a * (e1 + 0.5 * h * k1)
            k3 = v_mid - a * (e1 + 0.5 * h * k2)
            k4 = v_end - a * (e1 + h * k3)
            e1 += h / 6.0 * (k1 + 2.0 * (k2 + k3) + k4)
            g1 = current - q * inv_tau
            g2 = current - (q + 0.5 * h * g1) * inv_tau
            g3 = current - (q + 0.5 * h * g2) * inv_tau
            g4 = current - (q + h * g3) * inv_tau
            q += h / 6.0 * (g1 + 2.0 * (g2 + g3) + g4)
            e, v = e_end, v_end
        if not all(math.isfinite(x) for x in (e, v, e1, q)):
            msg = f'held stack state is not finite: {(e + r, v, e1, q)!r}'
            raise StackModelError(msg)
        self._samples += 1
        self.eps, self.eps_dot, self.eps_1, self.q = e + r, v, e1, q
        # the reference that holds over the next sample
        self.reference = self.drive.reference(self._samples * self.sample_time)
