"""
The SMC keeps the estimated charge within the rated envelope of its energy_max.

The released, uncompressed stack (C_p0) holds ``q^2 / (2 C_p0) = U C_p(eps) / C_p0 =
U / (1 - eps)^kappa`` (stack Eq. 7). The controller never commands a charging packet that
would take that released energy past ``energy_max`` (the charge past ``sqrt(2 C_p0
energy_max)``), so under compression (eps > 0, C_p > C_p0) it stops below ``energy_max``.
"""

import pytest

from de_controllers.smc import SlidingModeController
from de_controllers.smc import SmcConfig
from de_models.stack import StackParameters

DT = 50e-6
PARAMS = StackParameters()
KAPPA = PARAMS.kappa


def _ratio(strain):
    """C_p(eps) / C_p0, stack Eq. 7."""
    return 1.0 / (1.0 - strain) ** KAPPA


def test_the_released_energy_is_the_energy_on_c_p0_at_the_same_charge():
    ctrl = SlidingModeController()
    assert ctrl.released_energy(12e-3, 0.0) == 12e-3
    q = 2.0e-5  # C, on the compressed stack
    c = PARAMS.c_p0 * _ratio(0.15)
    assert ctrl.released_energy(0.5 * q * q / c, 0.15) == pytest.approx(
        0.5 * q * q / PARAMS.c_p0, rel=1e-12)
    assert ctrl.released_energy(12e-3, -0.02) < 12e-3  # stretched: C_p < C_p0


def test_under_compression_it_stops_charging_at_the_released_bound():
    ctrl = SlidingModeController(SmcConfig(energy_max=27e-3))
    strain = 0.2  # C_p = 1.51 C_p0
    limit = 27e-3 / _ratio(strain)  # 17.9 mJ on the compressed stack
    packet = ctrl.energy_increment(8.0)  # far from the 26 mJ setpoint: 8 A
    # without the envelope it charged up to 27 mJ whatever the strain (and a release then took
    # the field energy to 27 mJ * 1.51)
    assert ctrl.update(26e-3, limit - 2.0 * packet, DT, strain=strain).power == 1
    ctrl.reset()
    assert ctrl.update(26e-3, limit - 0.5 * packet, DT, strain=strain).power == 0
    ctrl.reset()
    assert ctrl.update(26e-3, limit, DT, strain=strain).power == 0
    # discharging is never refused
    assert ctrl.update(10e-3, limit, DT, strain=strain).power == -1


def test_the_bound_holds_over_a_charge_up_under_compression():
    ctrl = SlidingModeController(SmcConfig(energy_max=27e-3))
    strain = 0.1
    u, peak = 0.0, 0.0
    for _ in range(4000):  # 0.2 s of the 26 mJ setpoint: 20 W-ish ideal packets
        cmd = ctrl.update(26e-3, u, DT, strain=strain)
        if cmd.power > 0:
            u += ctrl.energy_increment(cmd.peak_current)  # one packet per step
        elif cmd.power < 0:
            u -= ctrl.energy_increment(cmd.peak_current)
        peak = max(peak, u)
    assert ctrl.released_energy(peak, strain) <= 27e-3
    assert ctrl.released_energy(peak, strain) > 27e-3 - 2.0 * ctrl.energy_increment(8.0)


def test_at_zero_strain_it_never_charges_a_packet_past_energy_max():
    ctrl = SlidingModeController(SmcConfig(energy_max=15e-3))
    packet = ctrl.energy_increment(8.0)
    assert ctrl.update(20e-3, 15e-3 - 2.0 * packet, DT).power == 1
    ctrl.reset()
    assert ctrl.update(20e-3, 15e-3 - 0.5 * packet, DT).power == 0
