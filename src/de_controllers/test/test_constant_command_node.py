"""The constant-command node answers each block, stamped with its last sample."""

from builtin_interfaces.msg import Time
from de_interfaces.msg import ActuatorCommand
from de_interfaces.msg import SampleBlock
import pytest
from rclpy.node import Node
from rclpy.parameter import Parameter

from de_controllers.constant_command_node import ConstantCommandNode
from de_node_common.qos import DATA_QOS

pytestmark = pytest.mark.ros


def test_answers_each_block_with_its_last_index_and_stamp(ros_graph, namespace, spin_until):
    ctx = ros_graph.context
    ros_graph.add(ConstantCommandNode(context=ctx, namespace=namespace,
                                      parameter_overrides=[Parameter('voltage', value=123.0)]))
    probe = ros_graph.add(Node('probe', context=ctx, namespace=namespace))
    got = []
    probe.create_subscription(ActuatorCommand, 'command', got.append, DATA_QOS)
    pub = probe.create_publisher(SampleBlock, 'voltage', DATA_QOS)
    assert spin_until(ros_graph.executor, lambda: pub.get_subscription_count() > 0)
    block = SampleBlock(first_index=64, sample_rate=1024.0, data=[0.0] * 32)
    block.header.stamp = Time(sec=0, nanosec=62_500_000)
    pub.publish(block)
    assert spin_until(ros_graph.executor, lambda: len(got) == 1)
    assert got[0].last_index == 95
    assert got[0].voltage == 123.0 and got[0].mode == ActuatorCommand.VOLTAGE
    assert got[0].header.stamp.nanosec == 62_500_000 + round(31 / 1024 * 1e9)


def test_says_at_start_and_on_a_change_what_it_commands(ros_context, namespace):
    node = ConstantCommandNode(context=ros_context, namespace=namespace, parameter_overrides=[
        Parameter('mode', value=1), Parameter('power', value=-1),
        Parameter('peak_current', value=8.0)])
    try:
        assert node.describe() == ('answering every voltage block with POWER -1 (discharge) '
                                   'at I_m,max 8 A on command')
        node.set_parameters([Parameter('mode', value=0), Parameter('voltage', value=150.0)])
        assert 'VOLTAGE 150 V' in node.describe()
    finally:
        node.destroy_node()


def test_stopping_commands_0_v_even_in_power_mode_and_nothing_after(ros_graph, namespace,
                                                                    spin_until):
    from de_node_common.safe_output import SAFE_LAST_INDEX

    ctx = ros_graph.context
    node = ros_graph.add(ConstantCommandNode(
        context=ctx, namespace=namespace, parameter_overrides=[
            Parameter('mode', value=1), Parameter('power', value=1),
            Parameter('peak_current', value=4.0)]))
    probe = ros_graph.add(Node('probe', context=ctx, namespace=namespace))
    got = []
    probe.create_subscription(ActuatorCommand, 'command', got.append, DATA_QOS)
    pub = probe.create_publisher(SampleBlock, 'voltage', DATA_QOS)
    assert spin_until(ros_graph.executor, lambda: pub.get_subscription_count() > 0
                      and probe.count_publishers('command') > 0)
    block = SampleBlock(first_index=0, sample_rate=1024.0, data=[0.0] * 32)
    pub.publish(block)
    assert spin_until(ros_graph.executor, lambda: len(got) == 1)
    assert got[0].mode == ActuatorCommand.POWER
    assert node.command_safe_output('SIGINT') is True
    assert spin_until(ros_graph.executor, lambda: len(got) == 2)
    assert (got[1].mode, got[1].voltage, got[1].last_index) == (
        ActuatorCommand.VOLTAGE, 0.0, SAFE_LAST_INDEX)
    assert got[1].header.stamp == got[0].header.stamp
    assert node.command_safe_output('SIGINT') is True
    block.first_index = 32
    pub.publish(block)
    spin_until(ros_graph.executor, lambda: False, timeout=0.3)
    assert len(got) == 2
