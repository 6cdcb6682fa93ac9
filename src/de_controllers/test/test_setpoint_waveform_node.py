"""The setpoint_waveform node publishes stamped setpoints ahead of the clock."""

import math

from builtin_interfaces.msg import Time
from de_interfaces.msg import Setpoint
import pytest
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import QoSProfile
from rosgraph_msgs.msg import Clock

from de_controllers.setpoint_waveform_node import SetpointWaveformNode
from de_node_common.qos import SETPOINT_QOS
from support.rigs import assert_refused

pytestmark = pytest.mark.ros


def test_first_batch_before_the_clock_then_lead_ahead(ros_graph, namespace, spin_until):
    ctx = ros_graph.context
    ros_graph.add(SetpointWaveformNode(context=ctx, namespace=namespace, parameter_overrides=[
        Parameter('shape', value='sine'), Parameter('frequency', value=1.0),
        Parameter('period', value=0.125), Parameter('lead', value=0.25)]))
    # A late subscriber still gets the first batch (transient local).
    probe = ros_graph.add(Node('probe', context=ctx, namespace=namespace))
    got = []
    probe.create_subscription(Setpoint, 'setpoint', got.append, SETPOINT_QOS)
    clock = probe.create_publisher(Clock, '/clock', QoSProfile(depth=10))
    executor = ros_graph.executor
    assert spin_until(executor, lambda: len(got) == 3)  # t = 0, 0.125, 0.25
    assert [m.header.stamp.nanosec for m in got] == [0, 125_000_000, 250_000_000]
    # sine between 0.2 and 0.6 mm, minimum at t = 0
    assert math.isclose(got[0].value, 0.2e-3)
    assert math.isclose(got[2].value, 0.4e-3)
    assert got[0].quantity == Setpoint.DISPLACEMENT
    assert spin_until(executor, lambda: clock.get_subscription_count() > 0)
    clock.publish(Clock(clock=Time(sec=0, nanosec=500_000_000)))
    assert spin_until(executor, lambda: len(got) == 7)  # up to 0.75 s
    assert got[-1].header.stamp.nanosec == 750_000_000


def test_the_multisine_defaults_are_tube_eq12_in_metres(ros_graph, namespace, spin_until):
    ctx = ros_graph.context
    ros_graph.add(SetpointWaveformNode(context=ctx, namespace=namespace, parameter_overrides=[
        Parameter('shape', value='multisine'), Parameter('period', value=5.0),
        Parameter('lead', value=75.0)]))
    probe = ros_graph.add(Node('probe', context=ctx, namespace=namespace))
    got = []
    probe.create_subscription(Setpoint, 'setpoint', got.append, SETPOINT_QOS)
    assert spin_until(ros_graph.executor, lambda: len(got) == 16)  # t = 0, 5, ..., 75 s
    t = [m.header.stamp.sec for m in got]
    assert t == list(range(0, 80, 5))
    # tube Eq. 12 as printed, in mm
    paper_mm = [0.05 * math.sin(0.1 * math.pi * x) + 0.05 * math.sin(0.02 * math.pi * x + math.pi)
                + 0.3 for x in t]
    assert [m.value for m in got] == pytest.approx([v * 1e-3 for v in paper_mm], rel=1e-12)


def test_steps_publish_their_changes_only(ros_context, namespace):
    node = SetpointWaveformNode(context=ros_context, namespace=namespace, parameter_overrides=[
        Parameter('shape', value='steps'), Parameter('quantity', value=4),
        Parameter('step_times', value=[0.01, 0.02]),
        Parameter('step_values', value=[6.75e-3, 18.75e-3]),
        Parameter('period', value=0.001), Parameter('lead', value=0.05)])
    try:
        assert node.published == 3  # initial 0, then the two steps
    finally:
        node.destroy_node()


@pytest.mark.parametrize('overrides, match', [
    ([Parameter('shape', value='zigzag')], 'shape must be one of'),
    ([Parameter('lead', value=10.0)], 'lead'),
    ([Parameter('shape', value='steps'), Parameter('step_times', value=[0.0, 1.0])],
     'same length'),
    ([Parameter('minimum', value=1.0), Parameter('maximum', value=0.0)], 'maximum must be >='),
])
def test_bad_parameters_are_refused(ros_context, namespace, overrides, match):
    assert_refused(SetpointWaveformNode, ros_context, namespace, overrides, match)


def test_a_setpoint_grid_faster_than_any_bench_is_refused(ros_context, namespace):
    # was: period 1e-7 s accepted (10 million setpoints a second of sim time)
    from rclpy.exceptions import InvalidParameterValueException

    with pytest.raises(InvalidParameterValueException, match='period'):
        SetpointWaveformNode(context=ros_context, namespace=namespace,
                             parameter_overrides=[Parameter('period', value=1e-7),
                                                  Parameter('lead', value=1e-6)])
