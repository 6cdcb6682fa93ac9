"""
Sliding-mode energy controller for a DE stack transducer on a flyback converter (no ROS).

Stack paper Section 4, Table 1. State x_U = [d(eps)/dt, eps_E1, U_c,diel], setpoint [0, 0, U*] (Eq.
23-24); switching function (Eq. 26-27, c = [omega_g^2, 2 D omega_g, 1] of Eq. 30, omega_g and D of
Eq. 34)::

    S = (U - U*) + k (t31 - c2) d(eps)/dt + k (t32 - c1 + c2 E_1 / eta_1) eps_E1,
    k = -(V / 2) (1 - eps) / gamma_1

Laws (+1 charge, 0 off, -1 discharge): two-point Eq. 35, ``-sgn(S)``; three-point Eq. 39, threshold
delta_S = 4 Delta U_max(I) (Eq. 5). Invariants: never charges at or above ``energy_max``, nor past
sqrt(2 C_p0 energy_max). Choices: docs/STACK.md.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Literal
from typing import NamedTuple

import numpy as np
from numpy.typing import NDArray

from de_models.stack import StackParameters

TABLE1_OMEGA_G = 2430.0  # rad/s, Table 1 as printed ("2.430 rad/s")
TABLE1_DAMPING = 3.0  # 1, Table 1


class SmcError(ValueError):
    """The sliding-mode controller was configured or driven with a bad value."""


def sliding_parameters(params: StackParameters) -> tuple[float, float]:
    """(omega_g,0 in rad/s, D_0) of stack Eq. 34: they cancel the mechanics in dS/dt (Eq. 33)."""
    g, e1, eta1, eta_e = params.gamma1, params.e1, params.eta1, params.eta_e
    omega = math.sqrt(g * e1 * (eta1 + eta_e) / eta1)  # stack Eq. 34a
    damping = 0.5 * (e1 + g * eta1 * eta_e) / math.sqrt(
        g * e1 * eta1 * (eta1 + eta_e))  # stack Eq. 34b
    return omega, damping


def transformation_matrix(strain: float, params: StackParameters) -> NDArray[np.float64]:
    """T of stack Eq. 26 (the canonical form of Eq. 23), linearised at a strain < 1."""
    s = 1.0 - strain
    g, r, v = params.gamma1, params.e1 / params.eta1, params.volume
    t31 = r + g * params.eta_e / s
    t32 = r * (g * params.eta1 / s - r)
    return -v / 2.0 * s / g * np.array([
        [0.0, -1.0, 0.0],
        [-1.0, r, 0.0],
        [t31, t32, -2.0 / v * g / s],
    ])  # stack Eq. 26


class SmcCommand(NamedTuple):
    """Power stage input: ``power`` in {-1, 0, +1}, ``peak_current`` I_m,max in A."""

    power: int
    peak_current: float


@dataclasses.dataclass(frozen=True)
class SmcConfig:
    """Configuration of the sliding-mode energy controller (defaults: Table 1 / Section 4)."""

    # ``'three_point'`` (stack Eq. 39) or ``'two_point'`` (stack Eq. 35).
    law: Literal['three_point', 'two_point'] = 'three_point'
    # sliding-mode cut-off frequency, rad/s, > 0; None: stack Eq. 34a.
    omega_g: float | None = None
    damping: float | None = None  # sliding-mode damping D, > 0; None: stack Eq. 34b.
    peak_current_min: float = 4.0  # I_min, A, > 0 (Table 1: 4 A).
    # I_max, A, >= I_min (Table 1: 8 A); the fixed current when ``adaptive_current`` is False.
    peak_current_max: float = 8.0
    adaptive_current: bool = True  # vary I_m,max with |S| between I_min and I_max.
    # L_m of the flyback, H, > 0: Delta U_max = L_m I^2 / 2.
    magnetizing_inductance: float = 6.0e-6
    hysteresis_increments: float = 4.0  # delta_S in units of Delta U_max, > 0 (Table 1: 4).
    adapt_low: float = 0.4e-3  # |S| at and below which I_min is used, J, >= 0.
    adapt_high: float = 2.0e-3  # |S| at and above which I_max is used, J, > adapt_low.
    # U_c,diel,max, J, > 0: no charging at or above it, nor a charging packet that would take the
    # released energy (the charge on C_p0) past it.
    energy_max: float = 20.0e-3
    # sign of dS/dt in stack Eq. 39: ``'applied_power'`` or ``'difference'`` (docs/STACK.md).
    switching_rate: Literal['applied_power', 'difference'] = 'applied_power'

    def __post_init__(self) -> None:
        if self.law not in ('three_point', 'two_point'):
            msg = f"SmcConfig.law must be 'three_point' or 'two_point', got {self.law!r}"
            raise SmcError(msg)
        if self.switching_rate not in ('applied_power', 'difference'):
            msg = ("SmcConfig.switching_rate must be 'applied_power' or 'difference', got "
                   f'{self.switching_rate!r}')
            raise SmcError(msg)
        for name in ('omega_g', 'damping'):
            value = getattr(self, name)
            if value is not None and not (math.isfinite(value) and value > 0.0):
                msg = f'SmcConfig.{name} must be None or finite and > 0, got {value!r}'
                raise SmcError(msg)
        for name in ('peak_current_min', 'peak_current_max', 'magnetizing_inductance',
                     'hysteresis_increments', 'energy_max'):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0.0):
                msg = f'SmcConfig.{name} must be finite and > 0, got {value!r}'
                raise SmcError(msg)
        if self.peak_current_max < self.peak_current_min:
            msg = (f'SmcConfig.peak_current_max ({self.peak_current_max!r} A) must be >= '
                   f'peak_current_min ({self.peak_current_min!r} A)')
            raise SmcError(msg)
        if not (math.isfinite(self.adapt_low) and self.adapt_low >= 0.0):
            msg = f'SmcConfig.adapt_low must be finite and >= 0 J, got {self.adapt_low!r}'
            raise SmcError(msg)
        if not (math.isfinite(self.adapt_high) and self.adapt_high > self.adapt_low):
            msg = (f'SmcConfig.adapt_high must be finite and > adapt_low '
                   f'({self.adapt_low!r} J), got {self.adapt_high!r}')
            raise SmcError(msg)


class SlidingModeController:
    """Sliding-mode energy controller, stack Eq. 23-39, on the stack parameters ``params``."""

    def __init__(self, config: SmcConfig | None = None,
                 params: StackParameters | None = None) -> None:
        self.params = params if params is not None else StackParameters()
        self._configure(config if config is not None else SmcConfig())
        self.reset()

    def _configure(self, config: SmcConfig) -> None:
        self.config = config
        omega0, damping0 = sliding_parameters(self.params)
        self.omega_g = config.omega_g if config.omega_g is not None else omega0
        self.damping = config.damping if config.damping is not None else damping0
        # stack Eq. 30 with c_3 = 1.
        self.c = (self.omega_g ** 2, 2.0 * self.damping * self.omega_g, 1.0)

    def reset(self) -> None:
        """Forget the previous command and switching function value."""
        self.last_power = 0
        self.last_s = math.nan
        self.last_s_rate = math.nan
        self.last_threshold = math.nan

    def reconfigure(self, config: SmcConfig) -> None:
        """A new configuration while running: a charge or discharge goes on."""
        power = self.last_power
        self._configure(config)
        self.reset()
        self.last_power = power

    def energy_increment(self, peak_current: float) -> float:
        """Delta U_max = L_m I_m,max^2 / 2, J (stack Eq. 5, physical form), for I_m,max in A."""
        return 0.5 * self.config.magnetizing_inductance * peak_current * peak_current

    def released_energy(self, energy: float, strain: float) -> float:
        """q^2 / (2 C_p0) = U / (1 - eps)^kappa, J (Eq. 7): the same charge's energy released."""
        return energy / (1.0 - strain) ** self.params.kappa

    def switching_function(self, energy_error: float, strain: float = 0.0,
                           strain_rate: float = 0.0, maxwell_strain: float = 0.0) -> float:
        """S = c^T T (x_U - x_U*), J (stack Eq. 27), for U - U* in J at a strain < 1 (1/s, 1)."""
        prm = self.params
        s = 1.0 - strain
        g, r = prm.gamma1, prm.e1 / prm.eta1
        c1, c2, _ = self.c
        k = -0.5 * prm.volume * s / g
        t31 = r + g * prm.eta_e / s
        t32 = r * (g * prm.eta1 / s - r)
        return (energy_error + k * (t31 - c2) * strain_rate
                + k * (t32 - c1 + c2 * r) * maxwell_strain)

    def peak_current(self, s: float) -> float:
        """I_m,max for a switching function value S (J): the linear ramp in |S|, A."""
        cfg = self.config
        if not cfg.adaptive_current:
            return cfg.peak_current_max
        w = (abs(s) - cfg.adapt_low) / (cfg.adapt_high - cfg.adapt_low)
        w = min(max(w, 0.0), 1.0)
        return cfg.peak_current_min + w * (cfg.peak_current_max - cfg.peak_current_min)

    def update(self, energy_setpoint: float, energy: float, dt: float, *,
               strain: float = 0.0, strain_rate: float = 0.0,
               maxwell_strain: float = 0.0) -> SmcCommand:
        """
        One law step: (power -1/0/+1, I_m,max A) for U* (J, clipped to [0, energy_max]), U (J), dt
        > 0 s, strain < 1, its rate 1/s; SmcError.
        """
        values = (energy_setpoint, energy, dt, strain, strain_rate, maxwell_strain)
        if not all(math.isfinite(v) for v in values):
            msg = f'SMC inputs must be finite, got {values!r}'
            raise SmcError(msg)
        if dt <= 0.0 or strain >= 1.0:
            msg = f'SMC needs dt > 0 s and strain < 1, got dt={dt!r}, strain={strain!r}'
            raise SmcError(msg)
        cfg = self.config
        target = min(max(energy_setpoint, 0.0), cfg.energy_max)
        s = self.switching_function(energy - target, strain, strain_rate, maxwell_strain)
        current = self.peak_current(s)
        if cfg.switching_rate == 'difference' and math.isfinite(self.last_s):
            s_rate = (s - self.last_s) / dt
        else:
            s_rate = float(self.last_power)  # only its sign is used
        if cfg.law == 'two_point':
            power = -1 if s > 0.0 else (1 if s < 0.0 else 0)  # stack Eq. 35, rho = -p_max
            threshold = 0.0
        else:
            threshold = cfg.hysteresis_increments * self.energy_increment(current)
            power = self._three_point(s, s_rate, threshold)
        if power > 0 and (energy >= cfg.energy_max or self.released_energy(
                energy + self.energy_increment(current), strain) > cfg.energy_max):
            power = 0  # output limitation (stack Fig. 4) and the rated envelope
        self.last_power = power
        self.last_s = s
        self.last_s_rate = s_rate
        self.last_threshold = threshold
        return SmcCommand(power, current)

    @staticmethod
    def _three_point(s: float, s_rate: float, delta: float) -> int:
        """Three-point law with hysteresis, stack Eq. 39."""
        if s <= -delta or (s < 0.0 and s_rate > 0.0):
            return 1
        if s >= delta or (s > 0.0 and s_rate < 0.0):
            return -1
        return 0
