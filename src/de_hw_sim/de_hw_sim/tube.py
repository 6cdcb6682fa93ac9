"""
Tubular dielectric-elastomer actuator (truth model): capacitance, mechanics, electrical port.

Paper: 000_5ecb031110125d4a.txt. A pre-stretched VHB tube with a 20 g load; state ``[l1, l2, xi]``
(axial, hoop stretch, creep branch; 1), nominal stresses in Pa, balanced by
:func:`de_models.tube.net_stresses`; the capacitance of tube Eq. (6)-(7); the port 2 R_e in series
with C and R_l across it (Fig. 1 (a), tube Eq. (1)-(5)). Exponential Euler with the Jacobian frozen
at rest, one step per sample (:mod:`de_hw_sim.tube_kernel`, the same bits). Details: docs/TUBE.md,
"The tube model".
"""

from __future__ import annotations

import dataclasses
import math

from de_models.tube import net_stresses
import numpy as np
from numpy.typing import ArrayLike
from numpy.typing import NDArray

from de_hw_sim.bench_model import BenchModelError
from de_hw_sim.checks import require_positive
from de_hw_sim.checks import require_positive_fields

EPSILON_0 = 8.8541878128e-12  # F/m, vacuum permittivity (CODATA 2018)
STANDARD_GRAVITY = 9.80665  # m/s^2

# Indices into the mechanical state vector.
AXIAL = 0  # l1, axial stretch (1)
HOOP = 1  # l2, hoop stretch (1)
CREEP = 2  # xi, internal stretch of the axial creep branch (1)


@dataclasses.dataclass(frozen=True)
class TubeConfig:
    """Parameters of the tubular actuator (defaults: the paper's values or docs/TUBE.md's choices).
    ``mean_radius``: m (Table I: 7.5 mm); ``thickness``: m (Table I: 0.254 mm); ``active_height``:
    electroded height, m (Table I: 80 mm); ``tube_length``: free length, m (Sec. III.A: 110 mm),
    strain = z / it; ``prestretch``: axial stretch at rest (Sec. III.A: 1.375);
    ``relative_permittivity``: eps_r (4.7 for VHB); ``load_mass``: kg (20 g);
    ``electrode_resistance``: R_e of each electrode, ohm, and ``leakage_resistance``: R_l, ohm
    (tube Eq. (1)); ``set_modulus``: mu_set, Pa; ``creep_modulus``: k_c, Pa; ``creep_time``: tau_c,
    s; ``axial_viscosity``: eta_1, Pa s; ``hoop_viscosity``: eta_2, Pa s; ``gravity``: m/s^2. All
    at rest."""

    mean_radius: float = 7.5e-3
    thickness: float = 0.254e-3
    active_height: float = 80.0e-3
    tube_length: float = 110.0e-3
    prestretch: float = 1.375
    relative_permittivity: float = 4.7
    load_mass: float = 0.020
    electrode_resistance: float = 100.0e3
    leakage_resistance: float = 1.0e12
    set_modulus: float = 38.0e3
    creep_modulus: float = 7.5e3
    creep_time: float = 10.0
    axial_viscosity: float = 25.0e3
    hoop_viscosity: float = 60.0e3
    gravity: float = STANDARD_GRAVITY

    def __post_init__(self) -> None:
        require_positive_fields(self)
        if not self.thickness < self.mean_radius:
            msg = (
                f'TubeConfig.thickness must be < mean_radius, got {self.thickness} m '
                f'and {self.mean_radius} m'
            )
            raise BenchModelError(msg)
        if not self.prestretch >= 1.0:
            msg = (
                'TubeConfig.prestretch must be >= 1 (a hanging load stretches), '
                f'got {self.prestretch}'
            )
            raise BenchModelError(msg)
        if not self.active_height <= self.tube_length:
            msg = (
                f'TubeConfig.active_height must be <= tube_length, got {self.active_height} m '
                f'and {self.tube_length} m'
            )
            raise BenchModelError(msg)

    @property
    def series_resistance(self) -> float:
        """2 R_e, ohm (tube Eq. (1))."""
        return 2.0 * self.electrode_resistance

    @property
    def permittivity(self) -> float:
        """eps_0 eps_r, F/m."""
        return EPSILON_0 * self.relative_permittivity

    @property
    def weight(self) -> float:
        """m g of the load, N."""
        return self.load_mass * self.gravity


@dataclasses.dataclass(frozen=True)
class MechanicsTrace:
    """The tube over one block at the sample instants (state before each step): ``capacitance``
    (F), ``capacitance_rate`` (F/s), ``displacement`` (z from rest, m)."""

    capacitance: NDArray[np.float64]
    capacitance_rate: NDArray[np.float64]
    displacement: NDArray[np.float64]


class TubeModel:
    """The tube's mechanics and capacitance (state-space form) and its per-sample integrator.
    ``sample_rate``: Hz (one step per sample); ``compiled``: :mod:`de_hw_sim.tube_kernel` (True),
    Python (False), numba where installed (None); the same bits."""

    def __init__(self, config: TubeConfig, sample_rate: float,
                 compiled: bool | None = None) -> None:
        require_positive('TubeModel', 'sample_rate', sample_rate, 'Hz')
        self.config = config
        self.sample_rate = float(sample_rate)
        c = config
        # Rest state: uniaxial pre-stretch with free hoop stress.
        self.rest_axial = c.prestretch
        self.rest_hoop = c.prestretch ** -0.5
        # Reference (stress-free) dimensions of the active region.
        self.ref_height = c.active_height / self.rest_axial  # L0, m
        self.ref_radius = c.mean_radius / self.rest_hoop  # R0, m
        self.ref_thickness = c.thickness * self.rest_axial * self.rest_hoop  # H0, m
        self.ref_area = 2.0 * math.pi * self.ref_radius * self.ref_thickness  # A0, m^2
        # mu_eq: the long-term modulus that holds the weight at the rest state.
        l1, l2 = self.rest_axial, self.rest_hoop
        self.equilibrium_modulus = (c.weight / self.ref_area) * l1 / (
            l1 * l1 - 1.0 / (l1 * l2) ** 2
        )
        self._maxwell = c.permittivity / self.ref_thickness ** 2  # eps / H0^2, F/m^3
        # pi eps L0 of tube Eq. (7), F: C = pi eps L0 l1 / artanh(rho)
        self._capacitance_scale = math.pi * c.permittivity * self.ref_height
        self.state = self.rest_state()
        self._phi = self._discretise(1.0 / self.sample_rate)
        self._compiled, self._kernel = self._load_kernel(compiled)
        #: Which per-sample loop runs: 'compiled (numba)' or 'pure Python'.
        self.kernel = 'compiled (numba)' if self._compiled else 'pure Python'
        #: The compiled loop's constants (de_hw_sim.tube_kernel.constants), None without it.
        self.kernel_constants = self._kernel[1] if self._compiled else None

    def _load_kernel(self, compiled: bool | None):
        """(compiled?, (the loop of :mod:`de_hw_sim.tube_kernel`, its constants))."""
        from de_node_common import jit  # here: a model for tools only starts without numba

        from de_hw_sim import tube_kernel

        if compiled is None:
            compiled = jit.AVAILABLE
        elif compiled and not jit.AVAILABLE:
            msg = f'the compiled tube kernel needs numba: {jit.IMPORT_ERROR}'
            raise BenchModelError(msg)
        c = self.config
        k = tube_kernel.constants(
            self._phi, self.equilibrium_modulus, c.set_modulus, c.creep_modulus,
            self.rest_axial, self.rest_hoop, c.axial_viscosity, c.hoop_viscosity, c.creep_time)
        if compiled:
            return True, (tube_kernel.advance_block, k)
        return False, (tube_kernel.advance_block.py_func, k.tolist())

    # --- state-space form ---------------------------------------------------------------

    def rest_state(self) -> NDArray[np.float64]:
        """The rest state (0 V, load weight only, fully relaxed): [l1, l2, xi]."""
        return np.array([self.rest_axial, self.rest_hoop, self.rest_axial])

    def derivatives(
        self, state: NDArray[np.float64], voltage: float, load_force: float
    ) -> NDArray[np.float64]:
        """dx/dt = [dl1/dt, dl2/dt, dxi/dt] (1/s) at ``state`` under v_p ``voltage`` (V) and
        ``load_force`` (N on top of the weight, tension +)."""
        c = self.config
        l1, l2, xi = (float(s) for s in state)
        n1, n2, creep = net_stresses(
            l1, l2, xi, self._maxwell * voltage * voltage, (c.weight + load_force) / self.ref_area,
            self.equilibrium_modulus, c.set_modulus, c.creep_modulus, self.rest_axial,
            self.rest_hoop, 2.0)
        return np.array([n1 / c.axial_viscosity, n2 / c.hoop_viscosity, creep / c.creep_time])

    def static_state(self, voltage: float, load_force: float = 0.0) -> NDArray[np.float64]:
        """Equilibrium [l1, l2, xi] (xi = l1) under a held ``voltage`` (V) and ``load_force`` (N),
        creep relaxed."""
        def residual(y: NDArray[np.float64]) -> list[float]:
            d = self.derivatives(np.array([y[0], y[1], y[0]]), voltage, load_force)
            return [d[0] * self.config.axial_viscosity, d[1] * self.config.hoop_viscosity]

        from scipy.optimize import fsolve  # here: a bench process starts without scipy

        sol, _, ok, message = fsolve(
            residual, [self.rest_axial, self.rest_hoop], full_output=True, xtol=1e-13
        )
        if ok != 1 and np.max(np.abs(residual(sol))) > 1e-6:
            msg = f'no static equilibrium at {voltage} V, {load_force} N: {message}'
            raise BenchModelError(msg)
        return np.array([sol[0], sol[1], sol[0]])

    def capacitance(self, axial: ArrayLike, hoop: ArrayLike) -> NDArray[np.float64]:
        """Cylindrical capacitance of the active region, tube Eq. (6)-(7), F.
        ``axial``: l1, 1 (scalar or array); ``hoop``: l2, 1 (scalar or array)."""
        return self._capacitance(np.asarray(axial, dtype=np.float64),
                                 np.asarray(hoop, dtype=np.float64))

    def _capacitance(self, axial: float | NDArray[np.float64],
                     hoop: float | NDArray[np.float64]) -> float | NDArray[np.float64]:
        """:meth:`capacitance` of float stretches or float arrays (no conversion), F."""
        # ln(R_o / R_i) = ln((1 + rho) / (1 - rho)) = 2 artanh(rho), rho = H / (2 R).
        return self._capacitance_scale * axial / np.arctanh(
            self._half_thickness_ratio(axial, hoop))

    def _half_thickness_ratio(self, axial: float | NDArray[np.float64],
                              hoop: float | NDArray[np.float64]) -> float | NDArray[np.float64]:
        """rho = H / (2 R) of float stretches or float arrays, 1."""
        return self.ref_thickness / (2.0 * self.ref_radius * axial * hoop * hoop)

    def capacitance_rate(
        self, axial: ArrayLike, hoop: ArrayLike, axial_rate: ArrayLike, hoop_rate: ArrayLike
    ) -> NDArray[np.float64]:
        """dC/dt from the stretches and their rates (chain rule on tube Eq. (7)), F/s.
        ``axial``: l1; ``hoop``: l2; ``axial_rate``: dl1/dt, 1/s; ``hoop_rate``: dl2/dt, 1/s."""
        return self._capacitance_and_rate(
            np.asarray(axial, dtype=np.float64), np.asarray(hoop, dtype=np.float64),
            np.asarray(axial_rate), np.asarray(hoop_rate))[1]

    def _capacitance_and_rate(
        self, axial: NDArray[np.float64], hoop: NDArray[np.float64],
        axial_rate: NDArray[np.float64], hoop_rate: NDArray[np.float64],
    ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """C (tube Eq. (6)-(7)), F, and dC/dt, F/s, of float arrays, sharing rho and artanh."""
        rho = self._half_thickness_ratio(axial, hoop)
        artanh = np.arctanh(rho)
        cap = self._capacitance_scale * axial / artanh
        g = rho / ((1.0 - rho * rho) * artanh)  # ~1 for a thin wall
        return cap, cap * ((1.0 + g) * axial_rate / axial + 2.0 * g * hoop_rate / hoop)

    def displacement(self, axial: ArrayLike) -> NDArray[np.float64]:
        """Elongation z of the active region from rest, m (positive: load goes down)."""
        return self.ref_height * (np.asarray(axial, dtype=np.float64) - self.rest_axial)

    @property
    def rest_capacitance(self) -> float:
        """C at rest, F (tube Eq. (6) with Table I)."""
        return float(self.capacitance(self.rest_axial, self.rest_hoop))

    # --- integration ----------------------------------------------------------------------

    def _discretise(self, h: float) -> NDArray[np.float64]:
        """Phi = A^-1 (exp(A h) - I) with A the Jacobian at rest (via an augmented expm)."""
        x0 = self.rest_state()
        n = x0.shape[0]
        jac = np.empty((n, n))
        for j in range(n):
            dx = np.zeros(n)
            dx[j] = 1e-7
            jac[:, j] = (
                self.derivatives(x0 + dx, 0.0, 0.0) - self.derivatives(x0 - dx, 0.0, 0.0)
            ) / 2e-7
        aug = np.zeros((2 * n, 2 * n))
        aug[:n, :n] = jac * h
        aug[:n, n:] = np.eye(n) * h
        from scipy.linalg import expm  # here: a bench process starts without scipy

        return expm(aug)[:n, n:]

    def step(
        self, state: NDArray[np.float64], voltage: float, load_force: float
    ) -> NDArray[np.float64]:
        """One exponential-Euler step of a sample period, the reference for :meth:`advance`: the
        state at t_{k+1} with ``voltage`` (V) and ``load_force`` (N) held."""
        return state + self._phi @ self.derivatives(state, voltage, load_force)

    def axial_stress(self, load_force: float) -> float:
        """The axial nominal stress of the weight and ``load_force``, (m g + F) / A0, Pa.
        raises BenchModelError the tube would be slack (or the force is not finite)."""
        c = self.config
        total = c.weight + load_force
        if not (math.isfinite(total) and total >= 0.0):
            msg = (
                f'load_force {load_force} N leaves the tube slack (weight {c.weight:.4g} N): '
                'the membrane model needs axial tension'
            )
            raise BenchModelError(msg)
        return total / self.ref_area

    def advance(
        self, voltage: NDArray[np.float64], load_force: float
    ) -> MechanicsTrace:
        """Integrate one block from the held state (updated); ``voltage``: v_p per sample, V, shape
        (n,); ``load_force``: N, tension +. Returns C, dC/dt and z before each step."""
        s_ext = self.axial_stress(load_force)
        w = self._maxwell * voltage * voltage  # eps v^2 / H0^2 of each sample, Pa
        run, k = self._kernel
        if self._compiled:
            n = voltage.shape[0]
            axial, hoop, axial_rate, hoop_rate = np.empty((4, n))
            state = np.array(self.state, dtype=np.float64)
            run(w, k, s_ext, state, axial, hoop, axial_rate, hoop_rate)
            self.state = state
        else:  # the same loop interpreted: on lists, no numpy scalars
            n = len(w)
            axial, hoop, axial_rate, hoop_rate = [0.0] * n, [0.0] * n, [0.0] * n, [0.0] * n
            state = self.state.tolist()
            run(w.tolist(), k, s_ext, state, axial, hoop, axial_rate, hoop_rate)
            axial, hoop = np.array(axial), np.array(hoop)
            axial_rate, hoop_rate = np.array(axial_rate), np.array(hoop_rate)
            self.state = np.array(state, dtype=np.float64)
        cap, rate = self._capacitance_and_rate(axial, hoop, axial_rate, hoop_rate)
        return MechanicsTrace(capacitance=cap, capacitance_rate=rate,
                              displacement=self.displacement(axial))

    @property
    def current_capacitance(self) -> float:
        """C of the held state, F."""
        return float(self._capacitance(float(self.state[AXIAL]), float(self.state[HOOP])))

    @property
    def current_displacement(self) -> float:
        """z of the held state, m."""
        return float(self.displacement(self.state[AXIAL]))


class TubePort:
    """The tube's electrical port: 2 R_e in series with C, R_l across C (Fig. 1 (a)).
    ``config``: the tube's parameters (R_e, R_l)."""

    def __init__(self, config: TubeConfig) -> None:
        self.config = config
        self._series = config.series_resistance  # 2 R_e, ohm
        self._leakage_conductance = 1.0 / config.leakage_resistance  # 1 / R_l, S
        self._dc_resistance = self._series + config.leakage_resistance  # 2 R_e + R_l, ohm
        self._divider = config.leakage_resistance / self._dc_resistance  # tube Eq. (1)

    def admittance(self, frequency: float, capacitance: ArrayLike) -> NDArray[np.complex128]:
        """Port admittance at ``frequency``, tube Eq. (3) with leakage, S.
        ``frequency``: f, Hz; ``capacitance``: C, F (scalar or array)."""
        jw_c = 2j * math.pi * frequency * np.asarray(capacitance, dtype=np.float64)
        return 1.0 / (self._series + 1.0 / (self._leakage_conductance + jw_c))

    def divider(self) -> float:
        """DC ratio v_p / v = R_l / (2 R_e + R_l), tube Eq. (1)."""
        return self._divider

    def current(
        self,
        actuation: NDArray[np.float64],
        slope: NDArray[np.float64],
        probe: NDArray[np.float64],
        probe_quadrature: NDArray[np.float64],
        probe_frequency: float,
        capacitance: NDArray[np.float64],
        capacitance_rate: NDArray[np.float64],
    ) -> NDArray[np.float64]:
        """Terminal current at the sample instants, A.
        ``actuation`` (V) and its ``slope`` (V/s); ``probe`` = P sin(theta) and
        ``probe_quadrature`` = P cos(theta), V; ``probe_frequency``: Hz; ``capacitance`` (F) and
        ``capacitance_rate`` (F/s) per sample."""
        y = self.admittance(probe_frequency, capacitance)
        # Probe in steady state: i = Im{Y P e^{j theta}} = Re(Y) P sin + Im(Y) P cos.
        i_probe = y.real * probe + y.imag * probe_quadrature
        # DC conductance through R_l (tube Eq. (1)), the ramp's C dv/dt, the charge modulation.
        i_slow = actuation / self._dc_resistance + capacitance * slope
        return i_probe + i_slow + capacitance_rate * (actuation + probe) * self._divider

    def capacitor_voltage(
        self, voltage: NDArray[np.float64], current: NDArray[np.float64]
    ) -> NDArray[np.float64]:
        """v_p = v - 2 R_e i, V (Fig. 1 (a); tube Eq. (1) at DC)."""
        return voltage - self._series * current

