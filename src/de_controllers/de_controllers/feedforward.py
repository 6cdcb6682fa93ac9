"""
Feed-forward from a setpoint quantity to the energy setpoint of the SMC (no ROS here).

Hoffstadt & Maas (2019), Section 4 Eq. (19)-(22) (``papers/001_ecc4d4a109eb0710.txt``),
with the material law of :mod:`de_self_sensing.stack_material`:

* ENERGY: ``U* = value`` (direct).
* VOLTAGE, Eq. (22): ``U* = C_p(eps_hat) v_p*^2 / 2``, with the estimated strain.
* STRAIN, Eq. (20): ``U* = V / 2 (sigma_elast(eps*) + sigma_load_hat)``, with the
  estimated load tension ``sigma_load_hat = F_hat / A(eps_hat)`` (Eq. 21's area).
* DISPLACEMENT: as STRAIN with ``eps* = value / z_0`` (Setpoint.msg carries it; the paper
  does not use it).
* FORCE, Eq. (21): ``U* = V / 2 (F* / A(eps_hat) + sigma_elast(eps_hat))`` with
  ``A(eps) = A_0 / (1 - eps)``.

The quantity codes are those of ``de_interfaces/msg/Setpoint.msg``. Where the paper is
silent: a negative result (e.g. a strain setpoint below what the load alone produces) is
clipped to 0 J, since the field energy cannot be negative; the upper limit is the SMC's
output limitation, not applied here. The inputs carry SI units; non-finite ones raise.
"""

from __future__ import annotations

import enum
import math

from de_self_sensing import stack_material as mat
from de_self_sensing.stack_material import StackParameters


class SetpointQuantity(enum.IntEnum):
    """Setpoint.quantity codes (de_interfaces/msg/Setpoint.msg)."""

    DISPLACEMENT = 0
    STRAIN = 1
    VOLTAGE = 2
    FORCE = 3
    ENERGY = 4


class FeedForwardError(ValueError):
    """A feed-forward input is out of range."""


class EnergyFeedForward:
    """
    Energy setpoint U* from a voltage, strain, displacement, force or energy setpoint.

    :param params: the controller's stack parameters (Table 1 by default).
    """

    def __init__(self, params: StackParameters | None = None) -> None:
        self.params = params if params is not None else StackParameters()

    def from_voltage(self, voltage: float, strain: float = 0.0) -> float:
        """
        U* = C_p(eps) v_p*^2 / 2, J (Eq. 22).

        :param voltage: setpoint voltage across C_p, V.
        :param strain: estimated strain, < 1.
        """
        return 0.5 * float(mat.capacitance(strain, self.params)) * voltage * voltage

    def from_strain(self, strain_setpoint: float, load_tension: float = 0.0) -> float:
        """
        U* = V / 2 (sigma_elast(eps*) + sigma_load), J (Eq. 20), clipped at 0.

        :param strain_setpoint: eps*, 1, < 1.
        :param load_tension: estimated tensile load tension, Pa.
        """
        sigma = float(mat.elastic_tension(strain_setpoint, self.params)) + load_tension
        return max(0.5 * self.params.volume * sigma, 0.0)  # Eq. (20)

    def from_force(self, force: float, strain: float = 0.0) -> float:
        """
        U* = V / 2 (F* / A(eps) + sigma_elast(eps)), J (Eq. 21), clipped at 0.

        :param force: setpoint actuator force F_act*, N (in equilibrium it equals the
            tensile load it holds).
        :param strain: estimated strain, < 1.
        """
        prm = self.params
        sigma = force / float(mat.area(strain, prm)) + float(mat.elastic_tension(strain, prm))
        return max(0.5 * prm.volume * sigma, 0.0)  # Eq. (21)

    def energy_setpoint(self, quantity: int, value: float, *, strain: float = 0.0,
                        load_force: float = 0.0) -> float:
        """
        U* for a Setpoint message's quantity and value.

        :param quantity: a :class:`SetpointQuantity` code.
        :param value: the setpoint, m, 1, V, N or J.
        :param strain: the estimator's strain eps_hat, < 1.
        :param load_force: the estimator's tensile load force F_hat, N (0 if unknown).
        :returns: the energy setpoint, J, >= 0.
        :raises FeedForwardError: on an unknown quantity or a non-finite / out-of-range
            input.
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
