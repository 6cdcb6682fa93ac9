"""
One bag, one time base: the recorder's ``stamps: auto`` never mixes wall and sim time.

With hand-started nodes, a setpoint that reached the recorder before the first
``/clock`` was stamped with wall time and the rest of the run with sim time; the bag spanned
31 ms to 57 years. Here the nodes are started as a user starts them (recorder first, a
setpoint sent with ``de_setpoint``, then the rig), and the bag must be in one time base and
say which in ``metadata.yaml`` (``custom_data: time_base``): sim time for a lockstep rig, system
time for a real-time one, also when a ``/clock`` starts after the recorder settled on system
time.
"""

import os
from pathlib import Path
import subprocess
import time

import pytest
from rclpy.parameter import Parameter
from rclpy.serialization import serialize_message
from rosbags.rosbag2 import Reader
from rosgraph_msgs.msg import Clock
import yaml

from de_rosbag.writer import BagWriter
from de_rosbag.opening import closing_bag
from de_rosbag.typestore import make_typestore
from de_bringup.nodes.recorder_node import RecorderNode
from de_controllers.constant_command_node import ConstantCommandNode
from de_hw_sim.bench_node import BenchNode
from de_node_common.stamps import clock_ns
from support.processes import executable
from support.rigs import spin_while_running



def own_clock(namespace):
    """Node arguments that move ``/clock`` into ``namespace`` (no other run's clock here)."""
    return ['--ros-args', '-r', f'/clock:={namespace}/clock']


def stamps_by_topic(bag):
    """Receive stamps (ns) per topic, in bag order."""
    stamps = {}
    with closing_bag(bag) as reader:
        for conn, stamp, _ in reader.messages():
            stamps.setdefault(conn.topic, []).append(stamp)
    return stamps


def time_base(bag):
    info = yaml.safe_load((Path(bag) / 'metadata.yaml').read_text())
    return (info['rosbag2_bagfile_information'].get('custom_data') or {}).get('time_base')


def send_setpoint(graph, namespace, value):
    """``de_setpoint VALUE`` while ``graph`` spins; the tool's exit status."""
    proc = subprocess.Popen([executable('de_bringup', 'de_setpoint'), str(value), '--namespace',
                             namespace, '--linger', '0'], stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True, env=os.environ.copy())
    out, _ = spin_while_running(proc, graph.executor)
    return proc.returncode, out


def test_the_sim_stamp_is_read_from_the_serialised_clock_of_either_byte_order():
    from builtin_interfaces.msg import Time
    for sec, nanosec in ((0, 0), (12, 999_999_999), (2**31 - 1, 5), (-3, 250_000_000)):
        data = serialize_message(Clock(clock=Time(sec=sec, nanosec=nanosec)))
        assert clock_ns(data) == sec * 1_000_000_000 + nanosec
    big_endian = bytes([0, 0, 0, 0]) + (7).to_bytes(4, 'big') + (42).to_bytes(4, 'big')
    assert clock_ns(big_endian) == 7_000_000_042


@pytest.mark.parametrize('storage', ['mcap', 'sqlite3'])
def test_the_time_base_is_in_every_segment_and_rosbags_reads_it(tmp_path, storage):
    # Set after the first segment is open (as the recorder does when the first /clock comes)
    # and kept through the rotations: metadata.yaml is rewritten at each one.
    bag = tmp_path / 'bag'
    writer = BagWriter(bag, storage, make_typestore(), segment_duration=0.1)
    writer.add_topic('/clock', 'rosgraph_msgs/msg/Clock')
    writer.set_custom_data('time_base', 'sim')
    for k in range(5):
        assert writer.write('/clock', k * 100_000_000, serialize_message(Clock()))
    writer.close()
    assert writer.segments == 5
    assert time_base(bag) == 'sim'
    with Reader(bag) as reader:
        # rosbags 0.11 keeps custom_data on the storage reader (no public property)
        assert reader.storage.metadata.custom == {'time_base': 'sim'}
        assert reader.message_count == 5


@pytest.mark.ros
def test_a_setpoint_before_the_first_clock_is_in_sim_time(ros_graph, namespace, tmp_path,
                                                          spin_until):
    kw = {'context': ros_graph.context, 'namespace': namespace, 'cli_args': own_clock(namespace)}
    bag = tmp_path / 'bag'
    recorder = ros_graph.add(RecorderNode(**kw, parameter_overrides=[
        Parameter('bag', value=str(bag))]))  # stamps: auto, the contract's topics and /clock
    code, out = send_setpoint(ros_graph, namespace, 0.4e-3)
    assert code == 0 and f'{namespace}/recorder' in out, out  # it has it, before any clock
    ros_graph.add(ConstantCommandNode(**kw, parameter_overrides=[
        Parameter('voltage', value=10.0)]))
    bench = ros_graph.add(BenchNode(**kw, parameter_overrides=[
        Parameter('duration', value=0.5)]))  # lockstep, 16 blocks of 31.25 ms
    assert spin_until(ros_graph.executor, lambda: bench.finished
                      and recorder.counts[f'{namespace}/current'] >= 16, timeout=30.0)
    recorder.close()
    stamps = stamps_by_topic(bag)
    every = [s for topic in stamps.values() for s in topic]
    assert len(stamps[f'{namespace}/setpoint']) == 1
    # one time base: the run's 0.5 s of sim time, the setpoint within it, not 57 years away
    assert 0 <= min(every) and max(every) <= 10**9, (min(every), max(every))
    assert stamps[f'{namespace}/setpoint'][0] <= stamps[f'{namespace}/current'][0]
    assert time_base(bag) == 'sim'


@pytest.mark.ros
def test_a_clock_after_a_system_time_start_does_not_mix_in(ros_graph, namespace, tmp_path,
                                                           spin_until):
    # A real-time rig (no /clock): after clock_wait the bag is in system time. Then the
    # real-time bench is replaced by a lockstep one, whose /clock must not change the base.
    kw = {'context': ros_graph.context, 'namespace': namespace, 'cli_args': own_clock(namespace)}
    bag = tmp_path / 'bag'
    start = time.time_ns()
    recorder = ros_graph.add(RecorderNode(**kw, parameter_overrides=[
        Parameter('bag', value=str(bag)), Parameter('clock_wait', value=1.0)]))
    ros_graph.add(ConstantCommandNode(**kw, parameter_overrides=[
        Parameter('voltage', value=10.0)]))
    realtime = ros_graph.add(BenchNode(**kw, parameter_overrides=[
        Parameter('lockstep', value=False)]))
    current = f'{namespace}/current'
    assert spin_until(ros_graph.executor, lambda: recorder.counts[current] >= 64, timeout=30.0)
    ros_graph.remove(realtime)
    before = recorder.counts[current]
    lockstep = ros_graph.add(BenchNode(**kw, parameter_overrides=[
        Parameter('duration', value=0.5)]))
    assert spin_until(ros_graph.executor, lambda: lockstep.finished
                      and recorder.counts[current] >= before + 16, timeout=30.0)
    recorder.close()
    end = time.time_ns()
    stamps = stamps_by_topic(bag)
    assert len(stamps[f'{namespace}/clock']) >= 16  # the lockstep bench's clock is recorded
    every = [s for topic in stamps.values() for s in topic]
    assert start <= min(every) and max(every) <= end, (start, min(every), max(every), end)
    assert time_base(bag) == 'system'
