"""
Interrupted runs leave complete bags: Ctrl-C to the runner, SIGTERM to a recorder process;
SIGKILL to a recorder that writes segments loses at most the segment being written.

All are real processes started from the installed executables, stopped by a signal in the
middle of a run that would otherwise last for minutes. Each rig runs in a namespace of its own
(``/clock`` included): another test run on the same DDS domain, as when several runs share a
host, cannot feed its blocks or its clock into these bags.
"""

import os
from pathlib import Path
import signal
import subprocess
import time

import numpy as np
import pytest

from rosbags.highlevel import AnyReader

from de_bringup.analysis.series import read_series
from de_bringup.analysis.series import topic_summary
from de_rosbag.opening import bag_segments
from de_rosbag.typestore import BagError
from de_rosbag.typestore import make_typestore
from support.processes import executable
from support.processes import launch
from support.processes import start
from support.processes import stop_all
from support.processes import wait_for

pytestmark = pytest.mark.ros
TOPICS = ('current', 'voltage', 'truth')  # the bench's sample topics, relative to the rig


def connected(log, topics):
    """True when a recorder's latest ``connected publishers`` line names a publisher per topic."""
    lines = [line for line in Path(log.name).read_text().splitlines()
             if 'connected publishers: ' in line]
    if not lines:
        return False
    items = lines[-1].split('connected publishers: ', 1)[1].split(', ')
    counts = dict(item.rsplit(' ', 1) for item in items)
    return all(int(counts.get(topic, 0)) >= 1 for topic in topics)


def wait_for_blocks(context, topic, count, timeout=60.0):
    """
    True once a probe of this process has received ``count`` blocks on ``topic``: a recorder
    connected before the probe began has them too (reliable), whatever the host's speed.
    """
    from de_interfaces.msg import SampleBlock
    from de_node_common.qos import DATA_QOS
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.node import Node

    node = Node('block_probe', context=context)
    received = []
    node.create_subscription(SampleBlock, topic, received.append, DATA_QOS)
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(node)
    try:
        deadline = time.monotonic() + timeout
        while len(received) < count and time.monotonic() < deadline:
            executor.spin_once(timeout_sec=0.05)
        return len(received) >= count
    finally:
        executor.shutdown()
        node.destroy_node()


def cpu_seconds(pid):
    """User plus system CPU time of a process so far, s."""
    fields = Path(f'/proc/{pid}/stat').read_text().rsplit(')', 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf('SC_CLK_TCK')


def wait_until_idle(procs, quiet=0.3, timeout=20.0):
    """Wait until no process of ``procs`` used 5 % of a core over ``quiet`` s: queues drained."""
    deadline = time.monotonic() + timeout
    before = [cpu_seconds(p.pid) for p in procs]
    while time.monotonic() < deadline:
        time.sleep(quiet)
        after = [cpu_seconds(p.pid) for p in procs]
        if all(a - b <= 0.05 * quiet for a, b in zip(after, before)):
            return True
        before = after
    return False


def rig_clock(namespace):
    """The remap that puts the rig's ``/clock`` into ``namespace`` beside its nodes."""
    return [f'/clock:={namespace}/clock']


def assert_contiguous_blocks(bag, topic, block_size=32):
    indices = read_series(bag, topic, ['index'])['index'].astype(np.int64)
    assert len(indices) >= 10 * block_size
    assert np.all(np.diff(indices) == 1)  # no sample lost or repeated
    assert indices[0] % block_size == 0


def test_ctrl_c_during_a_run_leaves_a_complete_bag(tmp_path, namespace, ros_context):
    bag = tmp_path / 'interrupted'
    log = open(tmp_path / 'run.log', 'w+')
    # Without PYTHONUNBUFFERED (a clean CI shell): the progress reaches the log file as it
    # happens, not only at the end (it did not before the runner set line buffering).
    env = {k: v for k, v in os.environ.items() if k != 'PYTHONUNBUFFERED'}
    proc = launch('de_run', 'bench', 'constant_command', '-p', 'constant_command:voltage=10.0',
                  '--duration', '100000', '--bag', bag, '--namespace', namespace, log=log,
                  env=env)
    try:
        assert wait_for(lambda: 'bench released' in Path(log.name).read_text())
        # the runner's recorder is connected before the release: 20 blocks seen here are in it
        assert wait_for_blocks(ros_context, f'{namespace}/current', 20)
        proc.send_signal(signal.SIGINT)
        assert proc.wait(timeout=20) == 130
    finally:
        if proc.poll() is None:
            proc.kill()
    counts = dict((t, n) for t, _, n in topic_summary(bag))
    assert counts[f'{namespace}/current'] > 10
    # the handshake stopped mid-block at worst: topics differ by at most one block
    assert abs(counts[f'{namespace}/voltage'] - counts[f'{namespace}/current']) <= 1
    assert_contiguous_blocks(bag, f'{namespace}/current')


def realtime_rig_and_recorder(tmp_path, namespace, *recorder_params):
    """
    A real-time rig (as with real hardware: bench and constant_command, a process each) and a
    recorder in a third process with ``recorder_params``; returns (recorder, rig, logs).
    """
    env = os.environ.copy()
    clock = rig_clock(namespace)
    logs = {name: open(tmp_path / f'{name}.log', 'w+') for name in ('bench', 'ctl', 'rec')}
    rig = [
        start('de_hw_sim', 'bench', namespace, logs['bench'], 'lockstep:=false', remaps=clock,
              env=env),
        start('de_controllers', 'constant_command', namespace, logs['ctl'], 'voltage:=10.0',
              remaps=clock, env=env),
    ]
    recorder = start('de_bringup', 'recorder', namespace, logs['rec'], *recorder_params,
                     remaps=clock, env=env)
    return recorder, rig, logs


def test_sigterm_to_the_recorder_leaves_a_complete_bag(tmp_path, namespace, ros_context):
    bag = tmp_path / 'terminated'
    recorder, rig, logs = realtime_rig_and_recorder(
        tmp_path, namespace, f'bag:={bag}', 'topics:=[current, voltage, truth]',
        'storage:=sqlite3')
    try:
        # Started together, the recorder may be connected seconds after the bench starts (a
        # discovery round missed): time the run from the connection, not from the start.
        assert wait_for(lambda: 'starting' in Path(logs['bench'].name).read_text()
                        and connected(logs['rec'], [f'{namespace}/{t}' for t in TOPICS]))
        # blocks published after the connection: ten blocks are what the check needs
        assert wait_for_blocks(ros_context, f'{namespace}/current', 20)
        recorder.send_signal(signal.SIGTERM)
        assert recorder.wait(timeout=20) == 0
    finally:
        stop_all([recorder, *rig])
    assert 'closed' in Path(logs['rec'].name).read_text()
    assert_contiguous_blocks(bag, f'{namespace}/current')


def test_sigkill_within_clock_wait_leaves_a_bag_the_tools_name_in_one_line(
        tmp_path, namespace, ros_context):
    # A real-time bench publishes no /clock: a recorder with stamps auto holds what comes for
    # clock_wait (here 60 s) before it settles on system time. Killed then, no message of the
    # segmented bag reached the disk: de_bag info and recover say so in one line, exit 1.
    bag = tmp_path / 'held'
    recorder, rig, logs = realtime_rig_and_recorder(
        tmp_path, namespace, f'bag:={bag}', 'topics:=[/clock, current, voltage, truth]',
        'segment_duration:=1.0', 'clock_wait:=60.0')
    try:
        assert wait_for(lambda: connected(logs['rec'], [f'{namespace}/{t}' for t in TOPICS]))
        assert wait_for_blocks(ros_context, f'{namespace}/current', 20)  # held by the recorder
        recorder.send_signal(signal.SIGKILL)
        assert recorder.wait(timeout=10) == -signal.SIGKILL
    finally:
        stop_all([recorder, *rig])
    assert 'time base' not in Path(logs['rec'].name).read_text()  # still holding at the kill
    for command in ('info', 'recover'):
        out = subprocess.run([executable('de_bringup', 'de_bag'), command, str(bag)],
                             capture_output=True, text=True, env=os.environ.copy(), timeout=120)
        lines = out.stderr.strip().splitlines()
        assert out.returncode == 1 and len(lines) == 1, (command, out.stderr)
        assert 'killed before any message reached the disk' in lines[0], (command, lines)
    assert not (tmp_path / 'held_recovered').exists()


def segment_indices(path, topic):
    """Sample indices of ``topic`` (SampleBlock) in one storage file, opened on its own."""
    with AnyReader([path], default_typestore=make_typestore()) as reader:
        conns = [c for c in reader.connections if c.topic == topic]
        blocks = [reader.deserialize(raw, c.msgtype)
                  for c, _, raw in reader.messages(connections=conns)]
    return np.concatenate([b.first_index + np.arange(len(b.data)) for b in blocks])


def closed_segments(bag):
    """The closed segments of a bag being written (none while it cannot be read yet)."""
    try:
        return [s for s in bag_segments(bag) if s.state == 'closed']
    except (BagError, OSError):  # OSError: a segment renamed while listed; the next poll sees it
        return []


def test_sigkill_to_a_segmented_recorder_loses_at_most_the_last_segment(tmp_path, namespace):
    # A lockstep rig (1 s segments of sim time) and two recorders: the segmented one that is
    # killed, and a reference that is closed normally and tells what the killed one missed.
    bag, ref = tmp_path / 'killed', tmp_path / 'reference'
    env = os.environ.copy()
    logs = {name: open(tmp_path / f'{name}.log', 'w+') for name in ('bench', 'ctl', 'rec', 'ref')}
    clock = rig_clock(namespace)
    topics = 'topics:=[/clock, current, voltage, truth]'
    recorder = start('de_bringup', 'recorder', namespace, logs['rec'], f'bag:={bag}', topics,
                     'segment_duration:=1.0', remaps=clock, env=env)
    reference = start('de_bringup', 'recorder', namespace, logs['ref'], f'bag:={ref}', topics,
                      remaps=clock, env=env)
    rig = []
    try:
        # The bench waits for a command publisher. Both recorders are connected to it before
        # the controller starts it: a recorder connected late (a discovery round missed, ~3 s)
        # would miss the start of a run that lasts well under a second of wall time, and the
        # reference then held nothing to compare with.
        rig.append(start('de_hw_sim', 'bench', namespace, logs['bench'], remaps=clock, env=env))
        assert wait_for(lambda: all(
            connected(logs[n], [f'{namespace}/{t}' for t in ('clock', *TOPICS)])
            for n in ('rec', 'ref')), timeout=60)
        rig.append(start('de_controllers', 'constant_command', namespace, logs['ctl'],
                         'voltage:=10.0', remaps=clock, env=env))
        assert wait_for(lambda: len(closed_segments(bag)) >= 3, timeout=60)
        time.sleep(0.3)  # into a segment (where is immaterial: any point loses <= 1 segment)
        rig[0].send_signal(signal.SIGSTOP)  # freeze the stream, let both recorders drain
        assert wait_until_idle([recorder, reference])
        # The reference is closed before the kill, not after: with the stream frozen and both
        # drained the bags are the same either way, and a process that shuts its middleware
        # down after a peer was SIGKILLed can crash in Fast DDS's shared-memory transport
        # (SIGSEGV in SharedMemChannelResource::release, seen here: exit -11, bag complete).
        reference.send_signal(signal.SIGINT)
        assert reference.wait(timeout=20) == 0
        recorder.send_signal(signal.SIGKILL)
        assert recorder.wait(timeout=10) == -signal.SIGKILL
    finally:
        if rig:
            rig[0].send_signal(signal.SIGCONT)
        stop_all([recorder, reference, *rig])
    segments = bag_segments(bag)
    closed = [s for s in segments if s.state == 'closed']
    assert len(closed) >= 3 and [s.state for s in segments[len(closed):]] in ([], ['incomplete'])
    # every closed segment reads back on its own, and they join without a gap
    previous = None
    for seg in closed:
        indices = segment_indices(bag / seg.name, f'{namespace}/current')
        assert np.all(np.diff(indices) == 1)
        assert previous is None or indices[0] == previous + 1
        previous = indices[-1]
    # the bag reads as one: the closed segments, contiguous
    recorded = read_series(bag, f'{namespace}/current', ['index'])['index'].astype(np.int64)
    assert np.all(np.diff(recorded) == 1) and recorded[-1] == previous
    # the loss: what the reference has after the killed recorder's last closed segment
    stream = read_series(ref, f'{namespace}/current', ['index'])['index'].astype(np.int64)
    # connected before the first block, the reference holds the stream from its first sample
    assert stream.size and stream[0] == 0, stream[:1]
    lost = int(stream[-1] - recorded[-1])
    print(f'SIGKILL lost {lost} samples (one 1 s segment: 1024)')
    assert 0 <= lost <= 1024
