"""
The ``sample_stream`` node: the bench's voltage and current blocks as one stamped
scalar per sample, for plot tools that draw a field over message time (Foxglove,
PlotJuggler), every ``decimation``-th sample of the stream.
"""

from builtin_interfaces.msg import Time
from de_interfaces.msg import SampleBlock
from rclpy.node import Node
from rclpy.parameter import Parameter
import pytest

from de_bringup.nodes.sample_stream_node import per_sample
from de_bringup.nodes.sample_stream_node import SampleStreamNode
from de_node_common.qos import RECORD_QOS

pytestmark = pytest.mark.ros

FS = 1024.0
T0_NS = 1_500_000_000 + round(64 * 1e9 / FS)  # stamp of the block's first sample, ns


def ns_of(stamp: Time) -> int:
    return stamp.sec * 1_000_000_000 + stamp.nanosec


def block(first, data, t0_ns=T0_NS, fs=FS):
    msg = SampleBlock(first_index=first, sample_rate=fs, data=[float(x) for x in data])
    msg.header.stamp = Time(sec=t0_ns // 1_000_000_000, nanosec=t0_ns % 1_000_000_000)
    return msg


def test_per_sample_stamps_and_decimation_follow_the_stream_index():
    # every sample: stamp of data[0] + k / sample_rate, index first + k
    assert per_sample(64, T0_NS, FS, 4, 1) == [
        (k, 64 + k, T0_NS + round(k * 1e9 / FS)) for k in range(4)]
    # every 3rd sample of the stream, by its index (66, 69 here), whatever the block edges
    assert [i for _, i, _ in per_sample(64, T0_NS, FS, 8, 3)] == [66, 69]
    assert [i for _, i, _ in per_sample(72, T0_NS, FS, 8, 3)] == [72, 75, 78]
    assert per_sample(64, T0_NS, FS, 0, 1) == []


def test_a_live_block_comes_out_sample_by_sample_with_its_stamps(
        ros_graph, namespace, spin_until):
    ros_graph.add(SampleStreamNode(context=ros_graph.context, namespace=namespace))
    probe = ros_graph.add(Node('probe', context=ros_graph.context, namespace=namespace))
    got = {'voltage_samples': [], 'current_samples': []}
    for topic, out in got.items():
        probe.create_subscription(SampleBlock, topic, out.append, RECORD_QOS)
    pubs = {t: probe.create_publisher(SampleBlock, t, RECORD_QOS) for t in ('voltage', 'current')}
    ex = ros_graph.executor
    assert spin_until(ex, lambda: all(p.get_subscription_count() for p in pubs.values()))
    assert spin_until(ex, lambda: all(probe.count_publishers(t) for t in got))
    volts = [100.0 + k for k in range(32)]
    amps = [1e-6 * k for k in range(32)]
    pubs['voltage'].publish(block(64, volts))
    pubs['current'].publish(block(64, amps))
    assert spin_until(ex, lambda: all(len(v) == 32 for v in got.values()))
    for topic, values in (('voltage_samples', volts), ('current_samples', amps)):
        out = got[topic]
        assert [m.data[0] for m in out] == values
        assert all(len(m.data) == 1 and m.sample_rate == FS for m in out)
        assert [m.first_index for m in out] == list(range(64, 96))
        assert [ns_of(m.header.stamp) for m in out] == [
            T0_NS + round(k * 1e9 / FS) for k in range(32)]


def test_decimation_publishes_every_nth_sample(ros_graph, namespace, spin_until):
    ros_graph.add(SampleStreamNode(context=ros_graph.context, namespace=namespace,
                                   parameter_overrides=[Parameter('decimation', value=10)]))
    probe = ros_graph.add(Node('probe', context=ros_graph.context, namespace=namespace))
    got = []
    probe.create_subscription(SampleBlock, 'voltage_samples', got.append, RECORD_QOS)
    pub = probe.create_publisher(SampleBlock, 'voltage', RECORD_QOS)
    ex = ros_graph.executor
    assert spin_until(ex, lambda: pub.get_subscription_count() > 0)
    assert spin_until(ex, lambda: probe.count_publishers('voltage_samples') > 0)
    for first in (0, 32, 64):  # 96 samples, 20 kHz-like: 10 of them come out
        pub.publish(block(first, [float(first + k) for k in range(32)],
                          t0_ns=round(first * 1e9 / FS)))
    assert spin_until(ex, lambda: len(got) == 10)
    assert [m.first_index for m in got] == list(range(0, 96, 10))
    assert [m.data[0] for m in got] == [float(i) for i in range(0, 96, 10)]
    assert [ns_of(m.header.stamp) for m in got] == [round(i * 1e9 / FS) for i in range(0, 96, 10)]


def test_a_decimation_below_1_is_refused(ros_context):
    from rclpy.exceptions import ParameterException

    with pytest.raises(ParameterException):
        SampleStreamNode(context=ros_context, parameter_overrides=[
            Parameter('decimation', value=0)])
