"""The pi_controller node: one command per measurement, setpoints by stamp, refusals."""

import math
import time

from builtin_interfaces.msg import Time
from de_interfaces.msg import ActuatorCommand
from de_interfaces.msg import SampleBlock
from de_interfaces.msg import Setpoint
from de_interfaces.msg import StrainEstimate
import pytest
from rclpy.node import Node
from rclpy.parameter import Parameter

from de_controllers.pi_controller_node import PiControllerNode
from de_node_common.qos import DATA_QOS
from de_node_common.qos import SETPOINT_QOS
from support.rigs import assert_refused
from support.rigs import ProbeRig
from support.rigs import rig_factory

pytestmark = pytest.mark.ros

DT_NS = 31_250_000  # one 32-sample block at 1024 Hz


def stamp(ns: int) -> Time:
    return Time(sec=ns // 10**9, nanosec=ns % 10**9)


def estimate_stamp(k: int) -> Time:
    """The stamp of estimate ``k``: the last sample of block k."""
    return stamp(k * DT_NS + DT_NS - 976_562)


class Rig(ProbeRig):
    """A pi_controller and a probe that feeds it and collects its commands."""

    def __init__(self, graph, ns, overrides=()):
        super().__init__(graph, ns, PiControllerNode, overrides)
        self.commands = self.collect(ActuatorCommand, 'command', DATA_QOS)
        self.pub_sp = self.probe.create_publisher(Setpoint, 'setpoint', SETPOINT_QOS)
        self.pub_strain = self.probe.create_publisher(StrainEstimate, 'strain', DATA_QOS)
        self.pub_v = self.probe.create_publisher(SampleBlock, 'voltage', DATA_QOS)

    def connect(self, spin_until, feed='strain'):
        """Wait until the node hears the probe's ``feed`` topic and its setpoints."""
        pub = self.pub_v if feed == 'voltage' else self.pub_strain
        assert spin_until(self.executor, lambda: pub.get_subscription_count() > 0
                          and self.pub_sp.get_subscription_count() > 0)

    def start(self, spin_until, value, quantity=Setpoint.DISPLACEMENT, feed='strain'):
        """Connect, publish the setpoint ``value`` from t = 0 and let it arrive."""
        self.connect(spin_until, feed)
        self.setpoint(0, value, quantity)
        self.settle(spin_until)

    def settle(self, spin_until, seconds=0.1):
        """Spin for ``seconds``: the setpoints published so far arrive."""
        spin_until(self.executor, lambda: False, timeout=seconds)

    def setpoint(self, t_ns, value, quantity=Setpoint.DISPLACEMENT):
        m = Setpoint(quantity=quantity, value=value)
        m.header.stamp = stamp(t_ns)
        self.pub_sp.publish(m)

    def estimate(self, k, displacement):
        m = StrainEstimate(last_index=32 * k + 31, displacement=displacement,
                           strain=displacement / 0.11)
        m.header.stamp = estimate_stamp(k)
        self.pub_strain.publish(m)

    def answer(self, spin_until, k, displacement):
        """Estimate ``k``; wait for the command that answers it."""
        n = len(self.commands)
        self.estimate(k, displacement)
        assert spin_until(self.executor, lambda: len(self.commands) == n + 1)

    def block(self, spin_until, first, n=32):
        """A voltage block of ``n`` samples from index ``first``; wait for its command."""
        count = len(self.commands)
        b = SampleBlock(first_index=first, sample_rate=1024.0, data=[0.0] * n)
        b.header.stamp = stamp(first * DT_NS // 32)
        self.pub_v.publish(b)
        assert spin_until(self.executor, lambda: len(self.commands) == count + 1)


rig = rig_factory(Rig)


def _expected_pi(errors, kp, ki, dts):
    """u_k = kp e_k + sum_{j<k} ki e_j dt_j: forward-Euler PI off the limits."""
    out, integral = [], 0.0
    for e, dt in zip(errors, dts):
        out.append(kp * e + integral)
        integral += ki * e * dt
    return out


def test_pi_answers_each_estimate_with_the_setpoint_in_force(rig, spin_until):
    r = rig([Parameter('kp', value=1e6), Parameter('ki', value=4e6)])
    r.connect(spin_until)
    r.setpoint(0, 0.3e-3)
    r.setpoint(3 * DT_NS, 0.5e-3)  # a future setpoint: applies from block 3 on
    r.settle(spin_until, 0.2)
    for k in range(4):
        r.answer(spin_until, k, 0.1e-3)
    c = r.commands
    assert [m.last_index for m in c] == [31, 63, 95, 127]
    assert all(m.mode == ActuatorCommand.VOLTAGE for m in c)
    assert [m.header.stamp for m in c] == [estimate_stamp(k) for k in range(4)]
    assert c[3].voltage > c[2].voltage + 1e6 * 0.19e-3  # the 0.5 mm step is in force


def test_the_integrator_advances_by_the_stamp_step_of_the_stream(rig, spin_until):
    # sample_time is the dt of the first update only; then dt is the step between the
    # accepted stamps: one block period (31.25 ms), then two when the stream skips a block
    r = rig([Parameter('kp', value=1e6), Parameter('ki', value=4e6),
             Parameter('sample_time', value=0.01)])
    r.start(spin_until, 0.3e-3)
    blocks = (0, 1, 2, 4, 6)
    for k in blocks:
        r.answer(spin_until, k, 0.1e-3)
    # the dt that ends at each update: the first from sample_time, the rest from the stamps
    dts = [0.01] + [(b - a) * DT_NS * 1e-9 for a, b in zip(blocks, blocks[1:])]
    assert [m.voltage for m in r.commands] == pytest.approx(
        _expected_pi([0.2e-3] * len(blocks), 1e6, 4e6, dts), rel=1e-9)
    assert r.commands[4].voltage - r.commands[3].voltage == pytest.approx(
        2 * (r.commands[2].voltage - r.commands[1].voltage), rel=1e-9)


@pytest.mark.parametrize('bad', [math.nan, math.inf, 0.5])
def test_bad_setpoints_are_refused_and_the_last_valid_kept(rig, spin_until, bad):
    r = rig([Parameter('setpoint_max', value=0.01)])
    r.connect(spin_until)
    r.setpoint(0, 0.3e-3)
    r.setpoint(DT_NS // 2, bad)
    r.setpoint(DT_NS // 2, 0.3e-3, quantity=Setpoint.ENERGY)
    assert spin_until(r.executor, lambda: r.node.loop.setpoints.rejected == 2)
    r.answer(spin_until, 0, 0.3e-3)
    assert math.isfinite(r.commands[0].voltage)
    assert r.node.loop.setpoints.current.value == 0.3e-3


def test_a_nan_measurement_holds_the_output(rig, spin_until):
    r = rig()
    r.start(spin_until, 0.3e-3)
    r.answer(spin_until, 0, 0.1e-3)
    r.answer(spin_until, 1, math.nan)
    assert r.commands[1].voltage == r.commands[0].voltage and r.node.held == 1


def test_integrator_stays_bounded_at_saturation(rig, spin_until):
    r = rig([Parameter('output_max', value=500.0)])
    r.start(spin_until, 1e-3)
    for k in range(200):  # 6 s against an unreachable setpoint
        r.answer(spin_until, k, 0.0)
    assert max(m.voltage for m in r.commands) == 500.0
    # back-calculation: the integrator settles where kp e + I sits just above the limit
    assert r.node.loop.pi.integral < 500.0


def test_open_loop_answers_voltage_blocks_with_the_voltage_setpoint(rig, spin_until):
    r = rig([Parameter('feedback', value='none'), Parameter('rate_limit', value=1000.0)])
    r.start(spin_until, 100.0, quantity=Setpoint.VOLTAGE, feed='voltage')
    for k in range(2):
        r.block(spin_until, 32 * k)
    # 1000 V/s over the first dt (31.25 ms) allows 31.25 V, then up to 62.5 V
    assert math.isclose(r.commands[0].voltage, 31.25, rel_tol=1e-6)
    assert math.isclose(r.commands[1].voltage, 62.5, rel_tol=1e-3)


@pytest.mark.parametrize('overrides, match', [
    ([Parameter('feedback', value='laser')], 'feedback must be one of'),
    ([Parameter('anti_windup', value='maybe')], 'anti_windup must be one of'),
    ([Parameter('setpoint_min', value=1.0), Parameter('setpoint_max', value=0.0)],
     'setpoint_min'),
    ([Parameter('output_min', value=100.0), Parameter('output_max', value=10.0)],
     'output_min must be < output_max'),
    # a command range below 0 V reverses the loop's sign (a DEA deforms with V^2)
    ([Parameter('output_min', value=-3000.0)], 'output_min must be >= 0 V in closed loop'),
    ([Parameter('output_min', value=-1.0), Parameter('quantity', value='strain')],
     'reverses the loop'),
    ([Parameter('output_min', value=-1.0), Parameter('feedback', value='sensor')],
     'reverses the loop'),
    ([Parameter('kp', value=0.0), Parameter('ki', value=0.0)], 'nothing is fed back'),
])
def test_bad_parameters_are_refused_with_the_reason(ros_context, namespace, overrides, match):
    assert_refused(PiControllerNode, ros_context, namespace, overrides, match)


def test_live_gain_change_is_checked(rig):
    r = rig()
    ok = r.node.set_parameters([Parameter('ki', value=1e6)])[0]
    assert ok.successful and r.node.loop.pi.config.ki == 1e6
    bad = r.node.set_parameters([Parameter('output_min', value=5000.0)])[0]
    assert not bad.successful and 'output_min' in bad.reason


@pytest.mark.parametrize('params, match', [
    ([Parameter('output_min', value=-3000.0)], 'reverses the loop'),
    ([Parameter('output_min', value=-500.0), Parameter('output_max', value=-100.0)],
     'reverses the loop'),
    ([Parameter('kp', value=0.0), Parameter('ki', value=0.0)], 'nothing is fed back'),
])
def test_a_live_change_that_reverses_or_defeats_the_loop_is_refused(rig, params, match):
    r = rig()
    before = r.node.loop.pi.config
    result = r.node.set_parameters_atomically(params)
    assert not result.successful and match in result.reason
    assert r.node.loop.pi.config == before
    assert r.node.get_parameter('output_min').value == 0.0


def test_open_loop_takes_a_bipolar_range(rig):
    # feedback none closes no loop: a VOLTAGE setpoint is the command, clipped to the range
    r = rig([Parameter('feedback', value='none'), Parameter('output_min', value=-2000.0)])
    assert r.node.loop.pi.config.output_min == -2000.0


def test_watchdog_commands_zero_volts_when_measurements_stop(rig, spin_until):
    r = rig([Parameter('measurement_timeout', value=0.2)])
    r.start(spin_until, 0.3e-3)
    r.answer(spin_until, 0, 0.1e-3)
    assert r.commands[0].voltage > 100.0
    # the estimator "dies": within the timeout (+ one watchdog tick) 0 V goes out, once
    assert spin_until(r.executor, lambda: len(r.commands) == 2, timeout=2.0)
    assert r.commands[1].voltage == 0.0 and r.commands[1].last_index == 31
    r.settle(spin_until, 0.5)
    assert len(r.commands) == 2
    assert r.node.status.counts['measurement_timeout'] == 1
    # estimates return: the loop restarts from the safe 0 V (bumpless: only kp e, no windup)
    r.answer(spin_until, 1, 0.1e-3)
    assert r.commands[2].voltage == pytest.approx(3e6 * 0.2e-3, rel=1e-6)


def test_an_estimate_stamped_far_ahead_is_refused_and_control_goes_on(rig, spin_until):
    r = rig([Parameter('kp', value=1e6), Parameter('ki', value=4e6)])
    r.connect(spin_until)
    r.setpoint(0, 0.3e-3)
    r.setpoint(8 * DT_NS, 0.6e-3)  # from block 8 on
    r.settle(spin_until, 0.2)
    for k in range(4):
        r.answer(spin_until, k, 0.1e-3)
    bogus = StrainEstimate(last_index=10**6, displacement=0.1e-3, strain=0.1e-3 / 0.11)
    bogus.header.stamp = stamp(3 * DT_NS + 10**14)  # 1e5 s ahead
    r.pub_strain.publish(bogus)
    assert spin_until(r.executor, lambda: len(r.commands) == 5)
    for k in range(4, 12):
        r.answer(spin_until, k, 0.1e-3)
    c = r.commands
    # the bogus one is answered (its last_index) with the held output, stamped with the
    # controller's time (the last accepted stamp), not with the bogus one
    assert c[4].last_index == 10**6 and c[4].voltage == c[3].voltage
    assert c[4].header.stamp == c[3].header.stamp
    # every later estimate is controlled: the same outputs as a clean stream, and the
    # 0.6 mm setpoint applies at block 8, not when the bogus stamp came
    live = [m.voltage for m in c[:4] + c[5:]]
    errors = [0.2e-3] * 8 + [0.5e-3] * 4
    assert live == pytest.approx(_expected_pi(errors, 1e6, 4e6, [DT_NS * 1e-9] * 12),
                                 rel=1e-9)
    assert [m.header.stamp for m in c[5:]] == [estimate_stamp(k) for k in range(4, 12)]
    assert r.node.status.counts['stamp_refused'] == 1
    assert 'ahead' in r.node.status.last


def test_open_loop_refuses_a_huge_block_whose_end_lies_ahead(rig, spin_until):
    r = rig([Parameter('feedback', value='none'), Parameter('rate_limit', value=1000.0)])
    r.start(spin_until, 1000.0, quantity=Setpoint.VOLTAGE, feed='voltage')
    for first, n in [(0, 32), (32, 32), (64, 100 * 1024), (64, 32), (96, 32)]:
        r.block(spin_until, first, n)  # the third: 100 s of samples, its end 100 s ahead
    volts = [m.voltage for m in r.commands]
    # 1000 V/s: 31.25 V per block; the huge block gets the held output, then the slew goes on
    assert volts == pytest.approx([31.25, 62.5, 62.5, 93.75, 125.0], rel=1e-6)
    assert r.node.status.counts['stamp_refused'] == 1


def test_watchdog_fires_while_only_refused_stamps_arrive(rig, spin_until):
    timeout = 0.3
    r = rig([Parameter('measurement_timeout', value=timeout)])
    r.start(spin_until, 5e-3)  # far above: the output saturates
    r.answer(spin_until, 0, 0.0)
    r.answer(spin_until, 1, 0.0)
    assert r.commands[-1].voltage == 2000.0
    start = time.monotonic()
    zero_at = None
    k = 0
    # from now on only refused stamps: the last one again, or one far ahead (each 10 s past
    # the one before, so no two are consistent with each other), every 20 ms
    while time.monotonic() - start < timeout + 0.7:
        m = StrainEstimate(last_index=95 + k, displacement=0.0, strain=0.0)
        m.header.stamp = (estimate_stamp(1) if k % 2 == 0
                          else stamp(10**14 + k * 10 * 10**9))
        r.pub_strain.publish(m)
        k += 1
        r.settle(spin_until, 0.02)
        if zero_at is None and any(c.voltage == 0.0 for c in r.commands):
            zero_at = time.monotonic() - start
    assert zero_at is not None, 'no 0 V command'
    assert r.node.status.counts.get('measurement_timeout') == 1, 'the watchdog never fired'
    # the timeout plus one watchdog tick (timeout / 4) and spinning
    assert zero_at <= timeout + timeout / 4 + 0.15, zero_at
    first_zero = next(i for i, c in enumerate(r.commands) if c.voltage == 0.0)
    assert all(c.voltage == 0.0 for c in r.commands[first_zero:])  # and stays at 0 V
    assert r.node.status.counts['stamp_refused'] >= 20


def test_stopping_commands_0_v_once_and_nothing_after(rig, spin_until):
    from de_node_common.safe_output import SAFE_LAST_INDEX

    r = rig()
    r.start(spin_until, 0.3e-3)
    r.answer(spin_until, 0, 0.1e-3)
    r.answer(spin_until, 1, 0.1e-3)
    assert r.commands[-1].voltage > 100.0
    assert r.node.command_safe_output('the end of the test') is True  # in-process: acked
    assert spin_until(r.executor, lambda: len(r.commands) == 3)
    safe = r.commands[-1]
    assert (safe.mode, safe.voltage, safe.last_index) == (
        ActuatorCommand.VOLTAGE, 0.0, SAFE_LAST_INDEX)
    assert safe.header.stamp == estimate_stamp(1)  # the stream's time, as the watchdog's
    # idempotent, and the controller commands nothing more: an estimate goes unanswered
    assert r.node.command_safe_output('again') is True
    answered = r.node.answered
    r.estimate(2, 0.1e-3)
    assert spin_until(r.executor, lambda: r.node.answered == answered + 1)
    spin_until(r.executor, lambda: False, timeout=0.3)
    assert len(r.commands) == 3


def test_a_controller_that_never_commanded_sends_nothing_when_it_stops(rig, spin_until):
    # a bench started alone takes the first node it hears as its commander: a controller
    # that only said 0 V on its way out would take it
    r = rig()
    r.connect(spin_until)
    assert r.node.command_safe_output('SIGINT') is True
    spin_until(r.executor, lambda: False, timeout=0.3)
    assert r.commands == []


@pytest.mark.parametrize('named', [False, True])
def test_strain_of_a_second_node_is_ignored_and_counted(rig, spin_until, named):
    # a spoofed stream 100 s ahead with displacement 0, consistent enough to resynchronise
    # the stamp guard, from a node other than the estimator (the first heard, or the named)
    overrides = [Parameter('kp', value=1e6), Parameter('ki', value=4e6)]
    r = rig(overrides + ([Parameter('estimator', value='probe')] if named else []))
    intruder = Node('intruder', context=r.probe.context, namespace=r.probe.get_namespace())
    pub = intruder.create_publisher(StrainEstimate, 'strain', DATA_QOS)
    try:
        r.connect(spin_until)
        r.setpoint(0, 0.3e-3)
        r.settle(spin_until, 0.2)
        r.answer(spin_until, 0, 0.1e-3)  # the probe is heard first
        for k in range(1, 8):
            spoof = StrainEstimate(last_index=32 * k + 31, displacement=0.0, strain=0.0)
            spoof.header.stamp = stamp(k * DT_NS + 100 * 10**9)
            pub.publish(spoof)
        assert spin_until(r.executor,
                          lambda: r.node.status.counts.get('strain_ignored') == 7, timeout=8.0)
        for k in range(1, 6):
            r.answer(spin_until, k, 0.1e-3)
        assert [m.last_index for m in r.commands] == [32 * k + 31 for k in range(6)]
        assert [m.voltage for m in r.commands] == pytest.approx(
            _expected_pi([0.2e-3] * 6, 1e6, 4e6, [DT_NS * 1e-9] * 6), rel=1e-9)
        assert 'stamp_refused' not in r.node.status.counts
    finally:
        intruder.destroy_node()
