"""Tests of the feed-forward to the energy setpoint (de_controllers.feedforward)."""

import math

import pytest

from de_controllers.feedforward import EnergyFeedForward
from de_controllers.feedforward import FeedForwardError
from de_controllers.feedforward import SetpointQuantity as Q
from de_self_sensing import stack_material as mat
from de_self_sensing.stack_material import StackParameters

PRM = StackParameters()
FF = EnergyFeedForward(PRM)


def test_energy_is_passed_through_and_clipped_at_zero():
    assert FF.energy_setpoint(Q.ENERGY, 5e-3) == 5e-3
    assert FF.energy_setpoint(Q.ENERGY, -1e-3) == 0.0


@pytest.mark.parametrize(('voltage', 'energy'), [(1.5e3, 6.75e-3), (2.0e3, 12e-3),
                                                 (2.5e3, 18.75e-3)])
def test_voltage_feed_forward_eq22(voltage, energy):
    assert FF.energy_setpoint(Q.VOLTAGE, voltage) == pytest.approx(energy, rel=1e-12)
    # At 1 % strain C_p is 6 nF / 0.99^1.85 = 6.1126 nF.
    assert FF.energy_setpoint(Q.VOLTAGE, voltage, strain=0.01) == pytest.approx(
        energy / 0.99 ** 1.85, rel=1e-12)


def test_strain_feed_forward_eq20_inverts_the_static_strain():
    # 2 kV on 6 nF = 12 mJ gives 1.59 % statically (MODEL_NOTES.md), and back.
    eps = mat.static_strain(12e-3, PRM)
    assert eps == pytest.approx(0.0159, abs=5e-5)
    assert FF.energy_setpoint(Q.STRAIN, eps) == pytest.approx(12e-3, rel=1e-9)
    # Hand value: 1 % strain, no load: V/2 * Y/3 (1/0.99 - 0.99^2) = 7.56 mJ.
    hand = 0.5 * 1.4e-6 * 1.08e6 / 3 * (1 / 0.99 - 0.99 ** 2)
    assert FF.energy_setpoint(Q.STRAIN, 0.01) == pytest.approx(hand, rel=1e-12)
    assert hand == pytest.approx(7.56e-3, abs=0.01e-3)


def test_strain_feed_forward_adds_the_estimated_load():
    # 0.5 N at 1 % strain: sigma = 0.5 N / (A_0 / 0.99); U* rises by V/2 sigma.
    base = FF.energy_setpoint(Q.STRAIN, 0.01)
    loaded = FF.energy_setpoint(Q.STRAIN, 0.01, strain=0.01, load_force=0.5)
    sigma = 0.5 * 0.99 / PRM.area0
    assert loaded - base == pytest.approx(0.5 * PRM.volume * sigma, rel=1e-12)
    assert loaded - base == pytest.approx(0.5 * 0.99 * PRM.z0 / 2, rel=1e-12)  # F z0 / 2


def test_displacement_is_strain_times_z0():
    assert FF.energy_setpoint(Q.DISPLACEMENT, 0.01 * PRM.z0) == pytest.approx(
        FF.energy_setpoint(Q.STRAIN, 0.01), rel=1e-12)


def test_force_feed_forward_eq21():
    # Blocked (eps = 0): U* = V / 2 F / A_0 = F z_0 / 2 = 4.8 mJ per newton.
    assert FF.energy_setpoint(Q.FORCE, 1.0) == pytest.approx(4.8e-3, rel=1e-12)
    # At 1 % strain the elastic tension is compensated as well.
    u = FF.energy_setpoint(Q.FORCE, 1.0, strain=0.01)
    assert u == pytest.approx(0.99 * 4.8e-3 + FF.energy_setpoint(Q.STRAIN, 0.01), rel=1e-12)
    assert FF.energy_setpoint(Q.FORCE, -5.0) == 0.0  # cannot pull with an energy


def test_bad_inputs_raise():
    with pytest.raises(FeedForwardError, match='unknown setpoint quantity 7'):
        FF.energy_setpoint(7, 1.0)
    with pytest.raises(FeedForwardError, match='load_force must be finite'):
        FF.energy_setpoint(Q.STRAIN, 0.01, load_force=math.nan)
    with pytest.raises(FeedForwardError, match='strain must be < 1'):
        FF.energy_setpoint(Q.VOLTAGE, 100.0, strain=1.0)
    with pytest.raises(FeedForwardError, match='strain setpoint must be < 1'):
        FF.energy_setpoint(Q.DISPLACEMENT, 1.0)
