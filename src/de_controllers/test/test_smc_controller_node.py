"""The smc_controller node: one command per estimate, setpoint timing, refusals, parameters."""

import math

from builtin_interfaces.msg import Time
from de_interfaces.msg import ActuatorCommand
from de_interfaces.msg import Setpoint
from de_interfaces.msg import StrainEstimate
import pytest
from rclpy.exceptions import InvalidParameterValueException
from rclpy.node import Node
from rclpy.parameter import Parameter

from de_controllers.smc_controller_node import SmcControllerNode
from de_node_common.qos import DATA_QOS
from de_node_common.qos import SETPOINT_QOS
from support.rigs import ProbeRig
from support.rigs import rig_factory

pytestmark = pytest.mark.ros

FS = 20000.0


def stamp(t):
    ns = round(t * 1e9)
    return Time(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)


class Rig(ProbeRig):
    """An smc_controller and a probe that feeds it estimates and collects its commands."""

    def __init__(self, graph, namespace, **params):
        super().__init__(graph, namespace, SmcControllerNode, **params)
        self.got = self.collect(ActuatorCommand, 'command', DATA_QOS)
        self.pub_est = self.probe.create_publisher(StrainEstimate, 'strain', DATA_QOS)
        self.pub_set = self.probe.create_publisher(Setpoint, 'setpoint', SETPOINT_QOS)
        self.index = -1

    def connect(self, spin_until):
        assert spin_until(self.executor, lambda: self.pub_est.get_subscription_count() > 0
                          and self.pub_set.get_subscription_count() > 0
                          and self.probe.count_publishers('command') > 0)

    def setpoint(self, spin_until, t, quantity, value):
        msg = Setpoint(quantity=quantity, value=value)
        msg.header.stamp = stamp(t)
        n = self.node.setpoints_received
        self.pub_set.publish(msg)
        assert spin_until(self.executor, lambda: self.node.setpoints_received == n + 1)

    def estimate(self, spin_until, energy, strain=0.0, strain_rate=0.0, load_force=0.0):
        """One estimate, one sample later than the previous one; returns the command."""
        self.index += 1
        msg = StrainEstimate(last_index=self.index, strain=strain, strain_rate=strain_rate,
                             load_force=load_force, energy=energy, displacement=strain * 9.6e-3)
        msg.header.stamp = stamp(self.index / FS)
        n = len(self.got)
        self.pub_est.publish(msg)
        assert spin_until(self.executor, lambda: len(self.got) == n + 1)
        return self.got[-1]


rig = rig_factory(Rig)


def test_off_before_any_setpoint_then_two_point_energy_control(rig, spin_until):
    r = rig(law='two_point', adaptive=False, peak_current=8.0)
    r.connect(spin_until)
    cmd = r.estimate(spin_until, energy=1e-3)
    assert (cmd.mode, cmd.power, cmd.last_index) == (ActuatorCommand.POWER, 0, 0)
    r.setpoint(spin_until, 0.0, Setpoint.ENERGY, 12e-3)
    cmd = r.estimate(spin_until, energy=1e-3)
    assert (cmd.power, cmd.peak_current, cmd.last_index) == (1, 8.0, 1)  # below: charge
    assert cmd.header.stamp == stamp(1 / FS)
    cmd = r.estimate(spin_until, energy=13e-3)
    assert cmd.power == -1  # above: discharge (stack Eq. 35, rho = -p_max)
    assert r.node.commands == 3


def test_setpoints_apply_from_their_stamp(rig, spin_until):
    r = rig(law='two_point', adaptive=False)
    r.connect(spin_until)
    r.setpoint(spin_until, 0.0, Setpoint.ENERGY, 5e-3)
    r.setpoint(spin_until, 3 / FS, Setpoint.ENERGY, 15e-3)  # in the future: queued
    assert r.estimate(spin_until, energy=10e-3).power == -1  # t = 0: 5 mJ applies
    assert r.estimate(spin_until, energy=10e-3).power == -1
    assert r.estimate(spin_until, energy=10e-3).power == -1
    assert r.estimate(spin_until, energy=10e-3).power == 1  # t = 3 / FS: 15 mJ applies
    assert r.node.energy_setpoint == pytest.approx(15e-3)


def test_bad_setpoints_are_refused_and_the_last_valid_one_kept(rig, spin_until):
    r = rig(law='two_point', adaptive=False)
    r.connect(spin_until)
    r.setpoint(spin_until, 0.0, Setpoint.ENERGY, 12e-3)
    for quantity, value in ((Setpoint.ENERGY, math.nan), (Setpoint.VOLTAGE, math.inf),
                            (9, 1.0), (Setpoint.ENERGY, 1.0), (Setpoint.VOLTAGE, -5.0),
                            (Setpoint.STRAIN, 0.5), (Setpoint.FORCE, 50.0)):
        r.setpoint(spin_until, 0.0, quantity, value)
    assert r.node.refused_setpoints == 7
    assert r.estimate(spin_until, energy=11e-3).power == 1
    assert r.node.energy_setpoint == pytest.approx(12e-3)


def test_non_finite_estimate_gets_power_off(rig, spin_until):
    r = rig(law='two_point')
    r.connect(spin_until)
    r.setpoint(spin_until, 0.0, Setpoint.ENERGY, 12e-3)
    assert r.estimate(spin_until, energy=math.nan).power == 0
    assert r.estimate(spin_until, energy=1e-3, strain_rate=math.nan).power == 1


@pytest.mark.parametrize('quantity, value, strain, load, expected', [
    # stack Eq. 22: 1/2 C_p v^2 = 12 mJ at 2 kV, eps = 0
    (Setpoint.VOLTAGE, 2000.0, 0.0, 0.0, 0.5 * 6e-9 * 2000.0 ** 2),
    # stack Eq. 20: V / 2 (sigma_elast(1 %) + F / A(eps)), sigma_elast from stack Eq. 3
    (Setpoint.STRAIN, 0.01, 0.01, 0.5,
     0.7e-6 * (1.08e6 / 3 * (1 / 0.99 - 0.99 ** 2) + 0.5 * 0.99 / (1.4e-6 / 9.6e-3))),
    # stack Eq. 21 blocked: V / 2 F / A_0
    (Setpoint.FORCE, 2.0, 0.0, 0.0, 0.7e-6 * 2.0 / (1.4e-6 / 9.6e-3)),
])
def test_feed_forward_from_each_quantity(rig, spin_until, quantity, value, strain, load,
                                         expected):
    r = rig()
    r.connect(spin_until)
    r.setpoint(spin_until, 0.0, quantity, value)
    r.estimate(spin_until, energy=0.0, strain=strain, load_force=load)
    assert r.node.energy_setpoint == pytest.approx(expected, rel=1e-9)


def test_the_feed_forward_load_is_low_passed_and_its_time_constant_changes_live(
        rig, spin_until):
    r = rig()  # feedforward_time 5 ms
    r.connect(spin_until)
    r.setpoint(spin_until, 0.0, Setpoint.STRAIN, 0.01)
    r.estimate(spin_until, energy=0.0)
    unloaded = r.node.energy_setpoint
    per_newton = 0.7e-6 / (1.4e-6 / 9.6e-3)  # stack Eq. 20 at eps = 0: V / 2 F / A_0, J/N
    r.estimate(spin_until, energy=0.0, load_force=1.0)  # a 1 N step, one sample (50 us) on
    assert r.node.energy_setpoint - unloaded == pytest.approx(
        per_newton * (1.0 - math.exp(-1 / FS / 5e-3)), rel=1e-9)
    assert r.node.set_parameters([Parameter('feedforward_time', value=0.0)])[0].successful
    r.estimate(spin_until, energy=0.0, load_force=1.0)  # unfiltered from now on
    assert r.node.energy_setpoint - unloaded == pytest.approx(per_newton, rel=1e-9)


def test_three_point_idles_inside_the_band(rig, spin_until):
    r = rig(law='three_point', adaptive=False, peak_current=4.0)
    r.connect(spin_until)
    r.setpoint(spin_until, 0.0, Setpoint.ENERGY, 12e-3)
    # delta_S = 4 * 6 uH * (4 A)^2 / 2 = 0.192 mJ
    assert r.estimate(spin_until, energy=12.1e-3).power == 0
    assert r.estimate(spin_until, energy=11.7e-3).power == 1
    assert r.estimate(spin_until, energy=11.9e-3).power == 1  # keeps charging to S = 0
    assert r.estimate(spin_until, energy=12.05e-3).power == 0


@pytest.mark.parametrize('params, error, match', [
    ({'law': 'bang_bang'}, ValueError, 'law'),
    ({'peak_current': 20.0}, InvalidParameterValueException, 'peak_current'),
    ({'peak_current': 3.0, 'peak_current_min': 4.0}, ValueError, 'peak_current_max'),
    ({'strain_min': 0.1, 'strain_max': 0.05}, ValueError, 'strain_max'),
])
def test_bad_parameters_are_refused_at_start(ros_context, namespace, params, error, match):
    with pytest.raises(error, match=match):
        SmcControllerNode(context=ros_context, namespace=namespace,
                          parameter_overrides=[Parameter(k, value=v) for k, v in params.items()])


def test_live_parameter_changes_are_validated(ros_context, namespace):
    node = SmcControllerNode(context=ros_context, namespace=namespace)
    try:
        res = node.set_parameters([Parameter('law', value='two_point')])[0]
        assert res.successful and node.loop.smc.config.law == 'two_point'
        res = node.set_parameters([Parameter('peak_current_min', value=9.0)])[0]
        assert not res.successful and 'peak_current_max' in res.reason
        res = node.set_parameters([Parameter('switching_rate', value='sometimes')])[0]
        assert not res.successful and 'switching_rate' in res.reason
        assert node.loop.smc.config.peak_current_min == 4.0
        res = node.set_parameters([Parameter('setpoint_queue', value=5)])[0]
        assert not res.successful and 'read-only' in res.reason
    finally:
        node.destroy_node()


def test_watchdog_discharges_when_estimates_stop(rig, spin_until):
    r = rig(estimate_timeout=0.2)
    r.connect(spin_until)
    r.setpoint(spin_until, 0.0, Setpoint.ENERGY, 6.75e-3)
    r.estimate(spin_until, 1.0e-3)
    n = len(r.got)
    # the estimator "dies": one discharge command within the timeout and a watchdog tick
    assert spin_until(r.executor, lambda: len(r.got) == n + 1, timeout=2.0)
    assert r.got[-1].mode == ActuatorCommand.POWER and r.got[-1].power == -1
    spin_until(r.executor, lambda: False, timeout=0.5)
    assert len(r.got) == n + 1 and r.node.status.counts['estimate_timeout'] == 1
    r.estimate(spin_until, 1.0e-3)  # estimates return: control resumes (charging)
    assert r.got[-1].power == 1


@pytest.mark.parametrize('at_start', [0.0, 30.0])
def test_estimate_timeout_set_live_is_applied(rig, spin_until, at_start):
    # was: accepted live, but read once at start (0: no watchdog ever; 30 s: 30 s)
    r = rig(estimate_timeout=at_start)
    r.connect(spin_until)
    r.setpoint(spin_until, 0.0, Setpoint.ENERGY, 6.75e-3)
    assert r.node.set_parameters([Parameter('estimate_timeout', value=0.2)])[0].successful
    r.estimate(spin_until, 1.0e-3)
    n = len(r.got)
    assert spin_until(r.executor, lambda: len(r.got) == n + 1, timeout=2.0)
    assert r.got[-1].power == -1 and r.node.status.counts['estimate_timeout'] == 1
    # and 0 switches it off again
    r.estimate(spin_until, 1.0e-3)
    assert r.node.set_parameters([Parameter('estimate_timeout', value=0.0)])[0].successful
    n = len(r.got)
    spin_until(r.executor, lambda: False, timeout=0.6)
    assert len(r.got) == n and r.node.status.counts['estimate_timeout'] == 1


def test_an_estimate_stamped_far_ahead_is_refused_and_the_setpoints_keep_their_time(
        rig, spin_until):
    r = rig(law='two_point', adaptive=False)
    r.connect(spin_until)
    r.setpoint(spin_until, 0.0, Setpoint.ENERGY, 12e-3)
    r.setpoint(spin_until, 1.0, Setpoint.ENERGY, 0.5e-3)  # from t = 1 s on
    for _ in range(3):
        assert r.estimate(spin_until, energy=1e-3).power == 1  # below 12 mJ: charge
    bogus = StrainEstimate(last_index=10**6, energy=1e-3, strain=0.0, strain_rate=0.0,
                           load_force=0.0)
    bogus.header.stamp = stamp(1e5)  # 1e5 s ahead
    n = len(r.got)
    r.pub_est.publish(bogus)
    assert spin_until(r.executor, lambda: len(r.got) == n + 1)
    off = r.got[-1]
    # answered (its last_index), power off, stamped with the controller's time
    assert (off.last_index, off.power) == (10**6, 0)
    assert off.header.stamp == stamp(r.index / FS)
    assert r.node.status.counts['stamp_refused'] == 1
    # the 0.5 mJ setpoint due at 1 s was not pulled forward: 12 mJ is still in force
    for _ in range(3):
        assert r.estimate(spin_until, energy=1e-3).power == 1
    assert r.node.energy_setpoint == 12e-3


def test_watchdog_discharges_while_only_refused_stamps_arrive(rig, spin_until):
    import time

    timeout = 0.3
    r = rig(estimate_timeout=timeout)
    r.connect(spin_until)
    r.setpoint(spin_until, 0.0, Setpoint.ENERGY, 6.75e-3)
    r.estimate(spin_until, 1.0e-3)
    assert r.estimate(spin_until, 1.0e-3).power == 1  # charging
    n = len(r.got)
    start = time.monotonic()
    discharge_at = None
    k = 0
    # only refused stamps from now on: the last one again, or one far ahead (10 s apart,
    # so no two are consistent with each other), every 20 ms
    while time.monotonic() - start < timeout + 0.7:
        msg = StrainEstimate(last_index=r.index + 1 + k, energy=1.0e-3, strain=0.0,
                             strain_rate=0.0, load_force=0.0)
        msg.header.stamp = stamp(r.index / FS) if k % 2 == 0 else stamp(1e5 + 10.0 * k)
        r.pub_est.publish(msg)
        k += 1
        spin_until(r.executor, lambda: False, timeout=0.02)
        if discharge_at is None and any(c.power == -1 for c in r.got[n:]):
            discharge_at = time.monotonic() - start
    assert r.node.status.counts.get('estimate_timeout') == 1, 'the watchdog never fired'
    assert discharge_at <= timeout + timeout / 4 + 0.15, discharge_at
    later = r.got[n:]
    first = next(i for i, c in enumerate(later) if c.power == -1)
    assert all(c.power == 0 for c in later[:first])  # refused: off, never the law's +1
    assert all(c.power == -1 for c in later[first:])  # and the discharge is kept
    assert r.node.status.counts['stamp_refused'] >= 20


def test_start_line_does_not_repeat_the_node_name(ros_context, namespace, capfd):
    from de_controllers.smc_controller_node import SmcControllerNode

    node = SmcControllerNode(context=ros_context, namespace=namespace)
    node.destroy_node()
    start = [line for line in capfd.readouterr().err.splitlines() if 'I_m,max' in line]
    assert len(start) == 1 and start[0].count('smc_controller') == 1, start


def test_stopping_commands_0_v_in_voltage_mode_once_and_nothing_after(rig, spin_until):
    # POWER is the law's mode; the safe output is VOLTAGE 0 V, the flyback's voltage
    # control discharging C_p (docs/SAFETY.md)
    from de_node_common.safe_output import SAFE_LAST_INDEX

    r = rig(law='two_point', adaptive=False)
    r.connect(spin_until)
    r.setpoint(spin_until, 0.0, Setpoint.ENERGY, 12e-3)
    assert r.estimate(spin_until, energy=1e-3).power == 1  # charging
    n = len(r.got)
    assert r.node.command_safe_output('SIGTERM') is True
    assert spin_until(r.executor, lambda: len(r.got) == n + 1)
    safe = r.got[-1]
    assert (safe.mode, safe.voltage, safe.last_index) == (
        ActuatorCommand.VOLTAGE, 0.0, SAFE_LAST_INDEX)
    assert safe.header.stamp == stamp(r.index / FS)
    assert r.node.command_safe_output('again') is True
    commands = r.node.commands
    r.index += 1
    msg = StrainEstimate(last_index=r.index, energy=1e-3)
    msg.header.stamp = stamp(r.index / FS)
    r.pub_est.publish(msg)
    assert spin_until(r.executor, lambda: r.node.commands == commands + 1)  # computed
    spin_until(r.executor, lambda: False, timeout=0.3)
    assert len(r.got) == n + 1  # but not sent


def test_strain_of_a_second_node_is_ignored_and_counted(rig, spin_until):
    # a spoofed stream 100 s ahead at 0 J (the law would charge), consistent enough to
    # resynchronise the stamp guard, from a node other than the estimator named
    r = rig(law='two_point', adaptive=False, estimator='probe')
    intruder = Node('intruder', context=r.probe.context, namespace=r.probe.get_namespace())
    pub = intruder.create_publisher(StrainEstimate, 'strain', DATA_QOS)
    try:
        r.connect(spin_until)
        r.setpoint(spin_until, 0.0, Setpoint.ENERGY, 5e-3)
        for k in range(6):
            spoof = StrainEstimate(last_index=10**6 + k, energy=0.0)
            spoof.header.stamp = stamp(100.0 + k / FS)
            pub.publish(spoof)
        assert spin_until(r.executor,
                          lambda: r.node.status.counts.get('strain_ignored') == 6, timeout=8.0)
        assert r.got == []  # none answered
        for _ in range(4):
            assert r.estimate(spin_until, energy=10e-3).power == -1  # above 5 mJ: discharge
        assert [m.last_index for m in r.got] == [0, 1, 2, 3]
        assert 'stamp_refused' not in r.node.status.counts
    finally:
        intruder.destroy_node()
