"""
The stack paper's Table 1 and material law: stack Eq. 2-4, 7-13, 19-22 (no ROS, no numba).

Hoffstadt & Maas (2019), Section 2. Strain ``eps`` = Delta z / z_0 is the thickness compression
(positive when actuated); ``sigma_load`` and a load force ``F = A(eps) sigma_load`` are positive
in tension. :class:`StackParameters` is the one dataclass of Table 1. SI units throughout; the
functions take floats or arrays and return inf/nan beyond eps >= 1 (they do not clip).
Readings of the paper's gaps: docs/STACK.md, "The stack model: equations and readings".
"""

from __future__ import annotations

from collections.abc import Callable
import dataclasses
import hashlib
import math
import os
from pathlib import Path
import platform
import sys
import tempfile

import numpy as np
from numpy.typing import ArrayLike
from numpy.typing import NDArray


class MaterialError(ValueError):
    """A stack parameter or a material-law argument is out of its physical range."""


@dataclasses.dataclass(frozen=True)
class StackParameters:
    """Parameters of the DE stack transducer (Table 1 of Hoffstadt & Maas 2019).
    ``youngs_modulus``: Y, Pa, > 0 (Table 1: 1.08 MPa); ``eta_e``: viscosity eta_E, Pa s, >= 0
    (Table 1: 490 Pa s); ``e1``: Maxwell stiffness E_1, Pa, > 0 (Table 1: 155 kPa); ``eta1``:
    Maxwell viscosity eta_1, Pa s, > 0 (Table 1: 1.7 kPa s); ``volume``: transducer volume V, m^3,
    > 0 (Table 1: 1.4 cm^3); ``mass``: accelerated mass m_B, kg, > 0 (Table 1: 0.5 g); ``z0``:
    initial height z_0 = N d_0, m, > 0 (Table 1: 9.6 mm); ``tau_p``: leakage time constant tau_p =
    R_p C_p, s, > 0 (Table 1: 24 s); ``c_p0``: initial capacitance C_p,0, F, > 0 (Table 1: 6 nF);
    ``r_s``: series resistance R_s, ohm, >= 0 (Table 1: 135 kOhm); ``kappa``: capacitance exponent
    of stack Eq. (7), > 0 (text: 1.85); ``n_layers``: number of layers N, >= 1 (Section 5.2: 192);
    ``electrostatic_factor``: c_el in ``beta sigma_el = c_el U / V`` of the bench's plant, > 0; 2
    is stack Eq. (4), ``kappa`` an energy-conserving plant (docs/STACK.md)."""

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
    n_layers: int = 192
    electrostatic_factor: float = 2.0

    def __post_init__(self) -> None:
        positive = ('youngs_modulus', 'e1', 'eta1', 'volume', 'mass', 'z0', 'tau_p', 'c_p0',
                    'kappa', 'electrostatic_factor')
        for name in positive:
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0.0):
                msg = f'StackParameters.{name} must be finite and > 0, got {value!r}'
                raise MaterialError(msg)
        for name in ('eta_e', 'r_s'):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value >= 0.0):
                msg = f'StackParameters.{name} must be finite and >= 0, got {value!r}'
                raise MaterialError(msg)
        if not (isinstance(self.n_layers, int) and self.n_layers >= 1):
            msg = f'StackParameters.n_layers must be an integer >= 1, got {self.n_layers!r}'
            raise MaterialError(msg)

    @property
    def gamma1(self) -> float:
        """gamma_1 = V / (m_B z_0^2), m/kg (stack Eq. 13); 30.4 for Table 1."""
        return self.volume / (self.mass * self.z0 * self.z0)

    @property
    def area0(self) -> float:
        """Initial transducer area A_0 = V / z_0, m^2 (1.46 cm^2 for Table 1)."""
        return self.volume / self.z0

    @property
    def r_p0(self) -> float:
        """Initial parallel resistance R_p,0 = tau_p / C_p,0, ohm (stack Eq. 9)."""
        return self.tau_p / self.c_p0

    @property
    def layer_thickness(self) -> float:
        """Initial layer thickness d_0 = z_0 / N, m."""
        return self.z0 / self.n_layers


def _arr(value: ArrayLike) -> NDArray[np.float64] | float:
    """An array of ``value``; a Python float stays one (the same IEEE arithmetic, without numpy's
    per-call cost where a per-sample loop calls the material law)."""
    return value if type(value) is float else np.asarray(value, dtype=float)


def neo_hookean_tension(s, y3):
    """sigma_elast = Y / 3 (1 / s - s^2), Pa (stack Eq. 3), of s = 1 - eps and y3 = Y / 3.
    Floats or arrays; the kernels call it compiled (:mod:`de_models.stack_sample`)."""
    return y3 * (1.0 / s - s * s)


def elastic_tension(eps: ArrayLike, params: StackParameters) -> NDArray[np.float64]:
    """Neo-Hookean elastic tension sigma_elast(eps), Pa (stack Eq. 3).
    ``eps``: strain (compression positive), < 1."""
    return neo_hookean_tension(1.0 - _arr(eps), params.youngs_modulus / 3.0)


def neo_hookean_slope(s, y3):
    """d(sigma_elast)/d(eps) = Y / 3 (1 / s^2 + 2 s), Pa (stack Eq. 3), s = 1 - eps."""
    return y3 * (1.0 / (s * s) + 2.0 * s)


def elastic_tension_slope(eps: ArrayLike, params: StackParameters) -> NDArray[np.float64]:
    """d(sigma_elast)/d(eps), Pa; equals Y at eps = 0.
    ``eps``: strain, < 1."""
    return neo_hookean_slope(1.0 - _arr(eps), params.youngs_modulus / 3.0)


def strain_capacitance(s, c_p0, kappa):
    """C_p = C_p,0 / s^kappa, F (stack Eq. 7), of s = 1 - eps; floats or arrays, compiled too."""
    return c_p0 / s ** kappa


def capacitance(eps: ArrayLike, params: StackParameters) -> NDArray[np.float64]:
    """Capacitance C_p(eps) = C_p,0 / (1 - eps)^kappa, F (stack Eq. 7).
    ``eps``: strain, < 1."""
    return strain_capacitance(1.0 - _arr(eps), params.c_p0, params.kappa)


def parallel_resistance(eps: ArrayLike, params: StackParameters) -> NDArray[np.float64]:
    """Leakage resistance R_p(eps) = R_p,0 (1 - eps)^kappa, ohm (stack Eq. 8).
    ``eps``: strain, < 1."""
    return params.r_p0 * (1.0 - _arr(eps)) ** params.kappa  # stack Eq. (8)


def area(eps: ArrayLike, params: StackParameters) -> NDArray[np.float64]:
    """Transducer area A(eps) = A_0 / (1 - eps), m^2 (stack Eq. 21).
    ``eps``: strain, < 1."""
    return params.area0 / (1.0 - _arr(eps))  # stack Eq. (21)


def energy_from_charge(q: ArrayLike, eps: ArrayLike,
                       params: StackParameters) -> NDArray[np.float64]:
    """Field energy U_c,diel = q^2 / (2 C_p(eps)), J (stack Eq. 11).
    ``q``: charge on C_p, C; ``eps``: strain, < 1."""
    q = _arr(q)
    return 0.5 * q * q / capacitance(eps, params)  # stack Eq. (11)


def voltage_from_charge(q: ArrayLike, eps: ArrayLike,
                        params: StackParameters) -> NDArray[np.float64]:
    """Voltage across C_p, v_p = q / C_p(eps), V (stack Eq. 12).
    ``q``: charge on C_p, C; ``eps``: strain, < 1."""
    return _arr(q) / capacitance(eps, params)  # stack Eq. (12)


def electrostatic_tension_from_energy(energy: ArrayLike,
                                      params: StackParameters) -> NDArray[np.float64]:
    """beta sigma_el = 2 U / V, Pa (stack Eq. 4).
    ``energy``: field energy U_c,diel, J."""
    return 2.0 * _arr(energy) / params.volume  # stack Eq. (4)


def electrostatic_tension_from_charge(q: ArrayLike, eps: ArrayLike,
                                      params: StackParameters) -> NDArray[np.float64]:
    """beta sigma_el = q^2 (1 - eps)^kappa / (V C_p,0), Pa (stack Eq. 11).
    ``q``: charge on C_p, C; ``eps``: strain, < 1."""
    q = _arr(q)
    return q * q * (1.0 - _arr(eps)) ** params.kappa / (params.volume * params.c_p0)


def actuator_tension(q: ArrayLike, eps: ArrayLike, eps_rate: ArrayLike, eps_e1: ArrayLike,
                     params: StackParameters) -> NDArray[np.float64]:
    """Actuator tension sigma_act, Pa (stack Eq. 2 with stack Eq. 11).
    ``q``: charge on C_p, C; ``eps``: strain, < 1; ``eps_rate``: strain rate, 1/s; ``eps_e1``:
    Maxwell spring strain, 1."""
    return (electrostatic_tension_from_charge(q, eps, params) - elastic_tension(eps, params)
            - params.eta_e * _arr(eps_rate) - params.e1 * _arr(eps_e1))  # stack Eq. (2)


def strain_acceleration(q: ArrayLike, eps: ArrayLike, eps_rate: ArrayLike, eps_e1: ArrayLike,
                        sigma_load: ArrayLike, params: StackParameters) -> NDArray[np.float64]:
    """d^2(eps)/dt^2 = gamma_1 (sigma_act - sigma_load) / (1 - eps), 1/s^2 (stack Eq. 13, row 2).
    ``q``: charge on C_p, C; ``eps``: strain, < 1; ``eps_rate``: strain rate, 1/s; ``eps_e1``:
    Maxwell spring strain, 1; ``sigma_load``: tensile load tension, Pa."""
    sigma_act = actuator_tension(q, eps, eps_rate, eps_e1, params)
    return params.gamma1 * (sigma_act - _arr(sigma_load)) / (1.0 - _arr(eps))


def maxwell_strain_rate(eps_rate: ArrayLike, eps_e1: ArrayLike,
                        params: StackParameters) -> NDArray[np.float64]:
    """d(eps_E1)/dt = d(eps)/dt - E_1 / eta_1 eps_E1, 1/s (stack Eq. 6 and 13, row 3).
    ``eps_rate``: strain rate, 1/s; ``eps_e1``: Maxwell spring strain, 1."""
    return _arr(eps_rate) - params.e1 / params.eta1 * _arr(eps_e1)


def load_tension_from_force(force: ArrayLike, eps: ArrayLike,
                            params: StackParameters) -> NDArray[np.float64]:
    """sigma_load = F / A(eps), Pa (stack Eq. 21).
    ``force``: tensile load force, N; ``eps``: strain, < 1."""
    return _arr(force) / area(eps, params)


def static_load_tension(energy: ArrayLike, eps: ArrayLike,
                        params: StackParameters) -> NDArray[np.float64]:
    """Load tension that holds ``eps`` statically at field energy ``energy``, Pa (stack Eq. 19).
    ``energy``: field energy U_c,diel, J; ``eps``: strain, < 1."""
    return electrostatic_tension_from_energy(energy, params) - elastic_tension(eps, params)


def static_strain(energy: float, params: StackParameters, sigma_load: float = 0.0) -> float:
    """Static strain at a field energy and load tension: stack Eq. (19) solved for eps, 1.

    The energy is held fixed, so C_p(eps) does not enter (stack Eq. 4). ``energy``: U_c,diel, J,
    >= 0; ``sigma_load``: tensile load tension, Pa. Raises MaterialError if the energy is
    negative or not finite, or no strain below 1 holds the tension.
    """
    if not (math.isfinite(energy) and energy >= 0.0):
        msg = f'energy must be finite and >= 0 J, got {energy}'
        raise MaterialError(msg)
    from scipy.optimize import brentq  # here: the controller's imports need no scipy

    # stack Eq. (19): sigma_elast(eps) = 2 U / V - sigma_load
    target = float(electrostatic_tension_from_energy(energy, params)) - sigma_load

    def residual(eps: float) -> float:
        return float(elastic_tension(eps, params)) - target

    # sigma_elast rises monotonically from -inf (eps -> -inf) to +inf (eps -> 1).
    low, high = -0.5, 0.5
    while residual(low) > 0.0:
        low = 2.0 * low - 1.0
    while residual(high) < 0.0:
        closer = 0.5 * (high + 1.0)
        if closer >= 1.0:  # the last float below 1 holds less: ~3e21 Pa for Table 1
            msg = (f'no strain below 1 holds a compressive tension of {target:.3g} Pa (energy '
                   f'{energy:.3g} J, load tension {sigma_load:.3g} Pa)')
            raise MaterialError(msg)
        high = closer
    return float(brentq(residual, low, high, xtol=1e-15, rtol=1e-14))


def static_strain_at_voltage(voltage: float, load_force: float = 0.0,
                             params: StackParameters | None = None, *,
                             constant_capacitance: bool = False) -> float:
    """Static strain of the bench's plant at a held v_p and load force (stack Eq. 19 with 3, 4, 7,
    21): solves ``c_el U / V = sigma_elast(eps) + F (1 - eps) / A_0``, ``U = C_p(eps) v_p^2 / 2``.
    ``voltage``: v_p, V; ``load_force``: external load force, N, tension positive; ``params``:
    stack parameters (Table 1 if None); ``constant_capacitance``: use C_p,0 instead of C_p(eps);
    returns eps_z in (-0.5, 0.5), 1."""
    from scipy.optimize import brentq

    params = StackParameters() if params is None else params
    kappa = 0.0 if constant_capacitance else params.kappa

    def residual(eps: float) -> float:
        u = 0.5 * params.c_p0 * voltage ** 2 / (1.0 - eps) ** kappa
        return (params.electrostatic_factor * u / params.volume
                - float(elastic_tension(eps, params))
                - load_force * (1.0 - eps) / params.area0)

    return float(brentq(residual, -0.5, 0.5, xtol=1e-14))


def rest_strain(energy_at: Callable[[float], float], params: StackParameters, *,
                strain: float = 0.0, sigma_load: float = 0.0) -> float:
    """Static strain when the field energy depends on the strain (stack Eq. 19), 1.

    The fixed point of ``eps = static_strain(energy_at(eps))`` by iteration from ``strain`` (at
    most 50 steps). ``energy_at``: U_c,diel at a strain, J; ``sigma_load``: tensile load, Pa.
    """
    eps = float(strain)
    for _ in range(50):
        new = static_strain(energy_at(eps), params, sigma_load)
        if abs(new - eps) < 1e-12:
            return new
        eps = new
    return eps


def rest_state(voltage: float, params: StackParameters) -> tuple[float, float]:
    """Strain (1) and charge (C) of the unloaded stack at rest at ``voltage`` (V, >= 0) across C_p.

    Stack Eq. (19) with sigma_load = 0 and U = C_p(eps) v_p^2 / 2 (stack Eq. 22); q_p = C_p(eps)
    v_p (stack Eq. 7, 12). The result is kept on disk (:func:`rest_state_memo`): a later process
    with the same inputs reads the same bits back.
    """
    memo = rest_state_memo(voltage, params)
    try:
        eps_hex, charge_hex = memo.read_text().split()
        return float.fromhex(eps_hex), float.fromhex(charge_hex)
    except (OSError, ValueError):  # not solved with these inputs yet, or unreadable: solve
        pass
    eps = rest_strain(
        lambda e: 0.5 * float(capacitance(e, params)) * voltage * voltage, params)
    state = eps, float(capacitance(eps, params)) * voltage
    try:  # written whole or not at all: a reader sees no file or the complete one
        memo.parent.mkdir(parents=True, exist_ok=True)
        with tempfile.NamedTemporaryFile('w', dir=memo.parent, suffix='.tmp',
                                         delete=False) as out:
            out.write(f'{state[0].hex()} {state[1].hex()}\n')
        os.replace(out.name, memo)
    except OSError:  # a read-only install: each process solves
        pass
    return state


def rest_state_memo(voltage: float, params: StackParameters) -> Path:
    """The file that keeps :func:`rest_state` of ``voltage`` and ``params``: in ``NUMBA_CACHE_DIR``
    (else ``__pycache__``), named by a hash of the inputs, this module's source, the Python,
    numpy and scipy versions and the machine and its C library.
    """
    import scipy  # its version only (numba imports scipy anyway), not scipy.optimize

    try:
        libc = os.confstr('CS_GNU_LIBC_VERSION')
    except (AttributeError, ValueError, OSError):  # not a glibc system
        libc = ''
    here = Path(__file__)
    key = hashlib.sha256(here.read_bytes())
    key.update(repr((voltage, params, sys.version, np.__version__, scipy.__version__,
                     platform.machine(), libc)).encode())
    directory = os.environ.get('NUMBA_CACHE_DIR') or here.parent / '__pycache__'
    return Path(directory) / f'rest_state_{key.hexdigest()[:32]}.txt'
