"""
Feed-forward from a setpoint quantity to the energy setpoint U* of the SMC (no ROS here).

Stack paper Section 4: ENERGY direct; VOLTAGE Eq. 22, U* = C_p(eps_hat) v_p*^2 / 2; STRAIN
(DISPLACEMENT / z_0) Eq. 20, U* = V / 2 (sigma_elast(eps*) + F_hat / A(eps_hat)); FORCE Eq. 21,
U* = V / 2 (F* / A(eps_hat) + sigma_elast(eps_hat)), A = A_0 / (1 - eps). U* >= 0 J. Also the
setpoint ranges and the input low-pass. Notes: docs/STACK.md.
"""

from __future__ import annotations

import dataclasses
import enum
import math

from de_node_common import codes
from de_models import stack as mat
from de_models.stack import StackParameters


class SetpointQuantity(enum.IntEnum):
    """Setpoint.quantity codes (de_interfaces/msg/Setpoint.msg)."""

    DISPLACEMENT = codes.QUANTITY_DISPLACEMENT
    STRAIN = codes.QUANTITY_STRAIN
    VOLTAGE = codes.QUANTITY_VOLTAGE
    FORCE = codes.QUANTITY_FORCE
    ENERGY = codes.QUANTITY_ENERGY


class FeedForwardError(ValueError):
    """A feed-forward input is out of range."""


class EnergyFeedForward:
    """Energy setpoint U* from a voltage, strain, displacement, force or energy setpoint."""

    def __init__(self, params: StackParameters | None = None) -> None:
        self.params = params if params is not None else StackParameters()

    def from_voltage(self, voltage: float, strain: float = 0.0) -> float:
        """U* = C_p(eps) v_p*^2 / 2, J (stack Eq. 22); v_p* in V, eps < 1."""
        return 0.5 * float(mat.capacitance(strain, self.params)) * voltage * voltage

    def from_strain(self, strain_setpoint: float, load_tension: float = 0.0) -> float:
        """U* = V / 2 (sigma_elast(eps*) + sigma_load), J (stack Eq. 20), >= 0; sigma in Pa."""
        sigma = float(mat.elastic_tension(strain_setpoint, self.params)) + load_tension
        return max(0.5 * self.params.volume * sigma, 0.0)  # stack Eq. 20

    def from_force(self, force: float, strain: float = 0.0) -> float:
        """U* = V / 2 (F* / A(eps) + sigma_elast(eps)) >= 0, J (Eq. 21); F* in N."""
        prm = self.params
        sigma = force / float(mat.area(strain, prm)) + float(mat.elastic_tension(strain, prm))
        return max(0.5 * prm.volume * sigma, 0.0)  # stack Eq. 21

    def energy_setpoint(self, quantity: int, value: float, *, strain: float = 0.0,
                        load_force: float = 0.0) -> float:
        """
        U* (J, >= 0) for a setpoint (m, 1, V, N or J) at eps_hat < 1 and load F_hat (N);
        FeedForwardError for a bad quantity or input.
        """
        try:
            q = SetpointQuantity(quantity)
        except ValueError:
            msg = f'unknown setpoint quantity {quantity!r}'
            raise FeedForwardError(msg) from None
        for name, v in (('value', value), ('strain', strain), ('load_force', load_force)):
            if not math.isfinite(v):
                msg = f'feed-forward {name} must be finite, got {v!r}'
                raise FeedForwardError(msg)
        if strain >= 1.0:
            msg = f'feed-forward strain must be < 1, got {strain!r}'
            raise FeedForwardError(msg)
        if q is SetpointQuantity.ENERGY:
            return max(value, 0.0)
        if q is SetpointQuantity.VOLTAGE:
            return self.from_voltage(value, strain)
        if q is SetpointQuantity.FORCE:
            return self.from_force(value, strain)
        target = value / self.params.z0 if q is SetpointQuantity.DISPLACEMENT else value
        if target >= 1.0:
            msg = f'feed-forward strain setpoint must be < 1, got {target!r}'
            raise FeedForwardError(msg)
        sigma_load = float(mat.load_tension_from_force(load_force, strain, self.params))
        return self.from_strain(target, sigma_load)


@dataclasses.dataclass(frozen=True)
class SetpointLimits:
    """Accepted setpoint ranges of the SMC (a setpoint outside is refused, not clipped)."""

    energy_max: float  # largest energy setpoint, J (the SMC's U_c,diel,max).
    voltage_max: float  # largest voltage setpoint, V.
    strain_min: float  # smallest strain setpoint, 1.
    strain_max: float  # largest strain setpoint, 1, > strain_min.
    force_max: float  # largest |force| setpoint, N.

    def __post_init__(self) -> None:
        if not self.strain_max > self.strain_min:
            msg = (f'strain_max ({self.strain_max:g}) must be larger than strain_min '
                   f'({self.strain_min:g})')
            raise FeedForwardError(msg)

    def ranges(self, z0: float) -> dict[int, tuple[float, float]]:
        """Accepted range of each Setpoint.quantity (m, 1, V, N or J) for a stack height z0 (m)."""
        return {
            SetpointQuantity.ENERGY: (0.0, self.energy_max),
            SetpointQuantity.VOLTAGE: (0.0, self.voltage_max),
            SetpointQuantity.STRAIN: (self.strain_min, self.strain_max),
            SetpointQuantity.DISPLACEMENT: (self.strain_min * z0, self.strain_max * z0),
            SetpointQuantity.FORCE: (-self.force_max, self.force_max),
        }


class InputLowPass:
    """
    First-order low-pass, exact in dt, tau >= 0 s (0: none); the first input starts it.

    ``y_k = y_(k-1) + (1 - exp(-dt / tau)) (x_k - y_(k-1))``
    """

    def __init__(self, time_constant: float) -> None:
        self.time_constant = time_constant
        self.output: float | None = None  # the filtered value; None before the first input

    @property
    def time_constant(self) -> float:
        """tau, s (0: unfiltered); a change keeps the filtered value."""
        return self._time_constant

    @time_constant.setter
    def time_constant(self, value: float) -> None:
        if not (math.isfinite(value) and value >= 0.0):
            msg = f'low-pass time constant must be finite and >= 0 s, got {value!r}'
            raise FeedForwardError(msg)
        self._time_constant = value

    def update(self, value: float, dt: float) -> float:
        """Filter one input (1 or N) after dt > 0 s; FeedForwardError if it is not finite."""
        if not (math.isfinite(value) and math.isfinite(dt) and dt > 0.0):
            msg = f'low-pass input must be finite and dt > 0 s, got {value!r}, dt={dt!r}'
            raise FeedForwardError(msg)
        if self.output is None:
            self.output = value
        else:
            tau = self._time_constant
            a = 1.0 - math.exp(-dt / tau) if tau > 0 else 1.0
            self.output = self.output + a * (value - self.output)
        return self.output
