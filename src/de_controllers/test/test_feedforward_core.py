"""Tests of the feed-forward to the energy setpoint (de_controllers.feedforward)."""

import math

import pytest

from de_controllers.feedforward import EnergyFeedForward
from de_controllers.feedforward import FeedForwardError
from de_controllers.feedforward import InputLowPass
from de_controllers.feedforward import SetpointLimits
from de_controllers.feedforward import SetpointQuantity as Q
from de_models import stack as mat
from de_models.stack import StackParameters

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


def test_low_pass_follows_a_step_as_a_first_order_lag_whatever_the_dt():
    # the first input starts the filter; after a step the output approaches it as
    # 1 - exp(-t / tau) at every sampling (exact discretisation)
    for dt, n in ((50e-6, 200), (1e-3, 10)):  # 10 ms either way
        lp = InputLowPass(5e-3)
        assert lp.update(0.0, dt) == 0.0
        for _ in range(n):
            out = lp.update(2.0, dt)
        assert out == pytest.approx(2.0 * (1.0 - math.exp(-10e-3 / 5e-3)), rel=1e-9)
    unfiltered = InputLowPass(0.0)
    unfiltered.update(0.5, 1e-3)
    assert unfiltered.update(1.5, 1e-3) == 1.5


def test_low_pass_time_constant_changes_keep_the_filtered_value():
    lp = InputLowPass(1.0)
    lp.update(0.0, 1e-3)
    lp.update(1.0, 1e-3)
    held = lp.output
    assert 0.0 < held < 2e-3
    lp.time_constant = 1e-3
    assert lp.update(1.0, 1e-3) == pytest.approx(held + (1.0 - held) * (1.0 - math.exp(-1.0)))


@pytest.mark.parametrize(('make', 'match'), [
    (lambda: InputLowPass(-1e-3), 'time constant must be finite and >= 0'),
    (lambda: InputLowPass(math.nan), 'time constant must be finite and >= 0'),
    (lambda: InputLowPass(1e-3).update(1.0, 0.0), 'dt > 0'),
    (lambda: InputLowPass(1e-3).update(math.inf, 1e-3), 'must be finite'),
])
def test_low_pass_refuses_bad_values(make, match):
    with pytest.raises(FeedForwardError, match=match):
        make()


def test_setpoint_limits_give_each_quantity_its_range():
    limits = SetpointLimits(energy_max=20e-3, voltage_max=2500.0, strain_min=0.0,
                            strain_max=0.05, force_max=10.0)
    ranges = limits.ranges(PRM.z0)
    assert ranges == {Q.ENERGY: (0.0, 20e-3), Q.VOLTAGE: (0.0, 2500.0),
                      Q.STRAIN: (0.0, 0.05), Q.DISPLACEMENT: (0.0, 0.05 * 9.6e-3),
                      Q.FORCE: (-10.0, 10.0)}
    with pytest.raises(FeedForwardError, match='strain_max .* must be larger than strain_min'):
        SetpointLimits(energy_max=20e-3, voltage_max=2500.0, strain_min=0.05,
                       strain_max=0.05, force_max=10.0)
