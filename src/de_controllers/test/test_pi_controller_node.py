"""The pi_controller node: one command per measurement, setpoints by stamp, refusals."""

import math

from builtin_interfaces.msg import Time
from de_interfaces.msg import ActuatorCommand
from de_interfaces.msg import SampleBlock
from de_interfaces.msg import Setpoint
from de_interfaces.msg import StrainEstimate
import pytest
from rclpy.node import Node
from rclpy.parameter import Parameter

from de_controllers.pi_controller_node import DATA_QOS
from de_controllers.pi_controller_node import PiControllerNode
from de_controllers.setpoint_waveform_node import SETPOINT_QOS
from de_self_sensing.node_params import NodeParameterError

pytestmark = pytest.mark.ros

DT_NS = 31_250_000  # one 32-sample block at 1024 Hz


def stamp(ns: int) -> Time:
    return Time(sec=ns // 10**9, nanosec=ns % 10**9)


class Rig:
    def __init__(self, graph, ns, overrides):
        ctx = graph.context
        self.node = graph.add(PiControllerNode(context=ctx, namespace=ns,
                                               parameter_overrides=overrides))
        self.probe = graph.add(Node('probe', context=ctx, namespace=ns))
        self.commands = []
        self.probe.create_subscription(ActuatorCommand, 'command', self.commands.append,
                                       DATA_QOS)
        self.pub_sp = self.probe.create_publisher(Setpoint, 'setpoint', SETPOINT_QOS)
        self.pub_strain = self.probe.create_publisher(StrainEstimate, 'strain', DATA_QOS)
        self.pub_v = self.probe.create_publisher(SampleBlock, 'voltage', DATA_QOS)
        self.executor = graph.executor

    def setpoint(self, t_ns, value, quantity=Setpoint.DISPLACEMENT):
        m = Setpoint(quantity=quantity, value=value)
        m.header.stamp = stamp(t_ns)
        self.pub_sp.publish(m)

    def estimate(self, k, displacement):
        m = StrainEstimate(last_index=32 * k + 31, displacement=displacement,
                           strain=displacement / 0.11)
        m.header.stamp = stamp(k * DT_NS + DT_NS - 976_562)
        self.pub_strain.publish(m)



@pytest.fixture
def rig(ros_graph, namespace):
    def make(overrides=()):
        return Rig(ros_graph, namespace, list(overrides))

    return make


def test_pi_answers_each_estimate_with_the_setpoint_in_force(rig, spin_until):
    r = rig([Parameter('kp', value=1e6), Parameter('ki', value=4e6)])
    assert spin_until(r.executor, lambda: r.pub_strain.get_subscription_count() > 0
                      and r.pub_sp.get_subscription_count() > 0)
    r.setpoint(0, 0.3e-3)
    r.setpoint(2 * DT_NS, 0.5e-3)  # a future setpoint: applies from block 2 on
    spin_until(r.executor, lambda: False, timeout=0.2)
    for k in range(3):
        r.estimate(k, 0.1e-3)
        assert spin_until(r.executor, lambda: len(r.commands) == k + 1)
    c = r.commands
    assert [m.last_index for m in c] == [31, 63, 95]
    assert c[0].mode == ActuatorCommand.VOLTAGE
    assert c[0].header.stamp == stamp(DT_NS - 976_562)
    dt = DT_NS * 1e-9
    # u = kp e + I with I the integral of the previous steps (forward Euler): the first
    # output is kp e, the second adds ki e dt of the first step (dt = sample_time there).
    assert math.isclose(c[0].voltage, 1e6 * 0.2e-3, rel_tol=1e-9)
    assert math.isclose(c[1].voltage, 1e6 * 0.2e-3 + 4e6 * 0.2e-3 / 32, rel_tol=1e-9)
    assert dt == 1 / 32
    assert c[2].voltage > c[1].voltage + 1e6 * 0.19e-3  # the 0.5 mm step is in force


@pytest.mark.parametrize('bad', [math.nan, math.inf, 0.5])
def test_bad_setpoints_are_refused_and_the_last_valid_kept(rig, spin_until, bad):
    r = rig([Parameter('setpoint_max', value=0.01)])
    assert spin_until(r.executor, lambda: r.pub_strain.get_subscription_count() > 0
                      and r.pub_sp.get_subscription_count() > 0)
    r.setpoint(0, 0.3e-3)
    r.setpoint(DT_NS // 2, bad)
    r.setpoint(DT_NS // 2, 0.3e-3, quantity=Setpoint.ENERGY)
    assert spin_until(r.executor, lambda: r.node._setpoints.rejected == 2)
    r.estimate(0, 0.3e-3)
    assert spin_until(r.executor, lambda: len(r.commands) == 1)
    assert math.isfinite(r.commands[0].voltage)
    assert r.node._setpoints.current.value == 0.3e-3


def test_a_nan_measurement_holds_the_output(rig, spin_until):
    r = rig()
    assert spin_until(r.executor, lambda: r.pub_strain.get_subscription_count() > 0
                      and r.pub_sp.get_subscription_count() > 0)
    r.setpoint(0, 0.3e-3)
    spin_until(r.executor, lambda: False, timeout=0.1)
    r.estimate(0, 0.1e-3)
    r.estimate(1, math.nan)
    assert spin_until(r.executor, lambda: len(r.commands) == 2)
    assert r.commands[1].voltage == r.commands[0].voltage and r.node.held == 1


def test_integrator_stays_bounded_at_saturation(rig, spin_until):
    r = rig([Parameter('output_max', value=500.0)])
    assert spin_until(r.executor, lambda: r.pub_strain.get_subscription_count() > 0
                      and r.pub_sp.get_subscription_count() > 0)
    r.setpoint(0, 1e-3)
    spin_until(r.executor, lambda: False, timeout=0.1)
    for k in range(200):  # 6 s against an unreachable setpoint
        r.estimate(k, 0.0)
        assert spin_until(r.executor, lambda: len(r.commands) == k + 1)
    assert max(m.voltage for m in r.commands) == 500.0
    # back-calculation: the integrator settles where kp e + I sits just above the limit
    assert r.node._pi.integral < 500.0


def test_open_loop_answers_voltage_blocks_with_the_voltage_setpoint(rig, spin_until):
    r = rig([Parameter('feedback', value='none'), Parameter('rate_limit', value=1000.0)])
    assert spin_until(r.executor, lambda: r.pub_v.get_subscription_count() > 0
                      and r.pub_sp.get_subscription_count() > 0)
    r.setpoint(0, 100.0, quantity=Setpoint.VOLTAGE)
    spin_until(r.executor, lambda: False, timeout=0.1)
    for k in range(2):
        b = SampleBlock(first_index=32 * k, sample_rate=1024.0, data=[0.0] * 32)
        b.header.stamp = stamp(k * DT_NS)
        r.pub_v.publish(b)
        assert spin_until(r.executor, lambda: len(r.commands) == k + 1)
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
])
def test_bad_parameters_are_refused_with_the_reason(ros_context, namespace, overrides, match):
    with pytest.raises(NodeParameterError, match=match):
        PiControllerNode(context=ros_context, namespace=namespace,
                         parameter_overrides=overrides)


def test_live_gain_change_is_checked(rig):
    r = rig()
    ok = r.node.set_parameters([Parameter('ki', value=1e6)])[0]
    assert ok.successful and r.node._pi.config.ki == 1e6
    bad = r.node.set_parameters([Parameter('output_min', value=5000.0)])[0]
    assert not bad.successful and 'output_min' in bad.reason


def test_watchdog_commands_zero_volts_when_measurements_stop(rig, spin_until):
    r = rig([Parameter('measurement_timeout', value=0.2)])
    assert spin_until(r.executor, lambda: r.pub_strain.get_subscription_count() > 0
                      and r.pub_sp.get_subscription_count() > 0)
    r.setpoint(0, 0.3e-3)
    spin_until(r.executor, lambda: False, timeout=0.1)
    r.estimate(0, 0.1e-3)
    assert spin_until(r.executor, lambda: len(r.commands) == 1)
    assert r.commands[0].voltage > 100.0
    # the estimator "dies": within the timeout (+ one watchdog tick) 0 V goes out, once
    assert spin_until(r.executor, lambda: len(r.commands) == 2, timeout=2.0)
    assert r.commands[1].voltage == 0.0 and r.commands[1].last_index == 31
    spin_until(r.executor, lambda: False, timeout=0.5)
    assert len(r.commands) == 2
    assert r.node.status.counts['measurement_timeout'] == 1
    # estimates return: the loop restarts from the safe 0 V (bumpless: only kp e, no windup)
    r.estimate(1, 0.1e-3)
    assert spin_until(r.executor, lambda: len(r.commands) == 3)
    assert r.commands[2].voltage == pytest.approx(3e6 * 0.2e-3, rel=1e-6)
