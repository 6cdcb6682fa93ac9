"""
Interrupted runs leave complete bags: Ctrl-C to the runner, SIGTERM to a recorder process;
SIGKILL to a recorder that writes segments loses at most the segment being written.

All are real processes started from the installed executables, stopped by a signal in the
middle of a run that would otherwise last for minutes.
"""

import os
from pathlib import Path
import signal
import subprocess
import time

from ament_index_python.packages import get_package_prefix
import numpy as np
import pytest

from rosbags.highlevel import AnyReader

from de_bringup.bag_analysis import read_series
from de_bringup.bag_analysis import topic_summary
from de_bringup.bag_io import bag_segments
from de_bringup.bag_io import BagError
from de_bringup.bag_io import make_typestore

pytestmark = pytest.mark.ros


def executable(package, name):
    return str(Path(get_package_prefix(package)) / 'lib' / package / name)


def wait_for(predicate, timeout=30.0):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if predicate():
            return True
        time.sleep(0.05)
    return False


def assert_contiguous_blocks(bag, block_size=32):
    indices = read_series(bag, 'current', ['index'])['index'].astype(np.int64)
    assert len(indices) >= 10 * block_size
    assert np.all(np.diff(indices) == 1)  # no sample lost or repeated
    assert indices[0] % block_size == 0


def test_ctrl_c_during_a_run_leaves_a_complete_bag(tmp_path):
    bag = tmp_path / 'interrupted'
    log = open(tmp_path / 'run.log', 'w+')
    proc = subprocess.Popen(
        [executable('de_bringup', 'de_run'), 'bench', 'constant_command',
         '-p', 'constant_command:voltage=10.0', '--duration', '100000', '--bag', str(bag)],
        stdout=log, stderr=subprocess.STDOUT, env=os.environ.copy())
    try:
        assert wait_for(lambda: 'bench released' in Path(log.name).read_text())
        time.sleep(1.5)
        proc.send_signal(signal.SIGINT)
        assert proc.wait(timeout=20) == 130
    finally:
        if proc.poll() is None:
            proc.kill()
    counts = dict((t, n) for t, _, n in topic_summary(bag))
    assert counts['/current'] > 10
    # the handshake stopped mid-block at worst: topics differ by at most one block
    assert abs(counts['/voltage'] - counts['/current']) <= 1
    assert_contiguous_blocks(bag)


def test_sigterm_to_the_recorder_leaves_a_complete_bag(tmp_path):
    # A real-time rig (as with real hardware) in two processes, the recorder in a third.
    bag = tmp_path / 'terminated'
    env = os.environ.copy()
    logs = {name: open(tmp_path / f'{name}.log', 'w+') for name in ('bench', 'ctl', 'rec')}
    procs = [
        subprocess.Popen([executable('de_hw_sim', 'bench'), '--ros-args', '-p', 'lockstep:=false'],
                         stdout=logs['bench'], stderr=subprocess.STDOUT, env=env),
        subprocess.Popen([executable('de_controllers', 'constant_command'), '--ros-args',
                          '-p', 'voltage:=10.0'],
                         stdout=logs['ctl'], stderr=subprocess.STDOUT, env=env),
    ]
    recorder = subprocess.Popen(
        [executable('de_bringup', 'recorder'), '--ros-args', '-p', f'bag:={bag}',
         '-p', 'topics:=[current, voltage, truth]', '-p', 'storage:=sqlite3'],
        stdout=logs['rec'], stderr=subprocess.STDOUT, env=env)
    try:
        assert wait_for(lambda: 'starting' in Path(logs['bench'].name).read_text()
                        and 'recording' in Path(logs['rec'].name).read_text())
        time.sleep(1.5)  # ~48 blocks at 32 blocks/s
        recorder.send_signal(signal.SIGTERM)
        assert recorder.wait(timeout=20) == 0
    finally:
        for proc in (recorder, *procs):
            if proc.poll() is None:
                proc.send_signal(signal.SIGINT)
                try:
                    proc.wait(timeout=10)
                except subprocess.TimeoutExpired:
                    proc.kill()
    assert 'closed' in Path(logs['rec'].name).read_text()
    assert_contiguous_blocks(bag)


def segment_indices(path):
    """Sample indices of /current in one storage file, opened on its own."""
    with AnyReader([path], default_typestore=make_typestore()) as reader:
        conns = [c for c in reader.connections if c.topic == '/current']
        blocks = [reader.deserialize(raw, c.msgtype)
                  for c, _, raw in reader.messages(connections=conns)]
    return np.concatenate([b.first_index + np.arange(len(b.data)) for b in blocks])


def closed_segments(bag):
    try:
        return [s for s in bag_segments(bag) if s.state == 'closed']
    except BagError:
        return []


def test_sigkill_to_a_segmented_recorder_loses_at_most_the_last_segment(tmp_path):
    # A lockstep rig (1 s segments of sim time) and two recorders: the segmented one that is
    # killed, and a reference that is closed normally and tells what the killed one missed.
    bag, ref = tmp_path / 'killed', tmp_path / 'reference'
    env = os.environ.copy()
    logs = {name: open(tmp_path / f'{name}.log', 'w+') for name in ('bench', 'ctl', 'rec', 'ref')}
    topics = '-p', 'topics:=[/clock, current, voltage, truth]'
    recorder = subprocess.Popen(
        [executable('de_bringup', 'recorder'), '--ros-args', '-p', f'bag:={bag}', *topics,
         '-p', 'segment_duration:=1.0'], stdout=logs['rec'], stderr=subprocess.STDOUT, env=env)
    reference = subprocess.Popen(
        [executable('de_bringup', 'recorder'), '--ros-args', '-p', f'bag:={ref}', *topics],
        stdout=logs['ref'], stderr=subprocess.STDOUT, env=env)
    assert wait_for(lambda: all('recording' in Path(logs[n].name).read_text()
                                for n in ('rec', 'ref')))
    rig = [
        subprocess.Popen([executable('de_hw_sim', 'bench')],
                         stdout=logs['bench'], stderr=subprocess.STDOUT, env=env),
        subprocess.Popen([executable('de_controllers', 'constant_command'), '--ros-args',
                          '-p', 'voltage:=10.0'],
                         stdout=logs['ctl'], stderr=subprocess.STDOUT, env=env),
    ]
    try:
        assert wait_for(lambda: len(closed_segments(bag)) >= 3, timeout=60)
        time.sleep(0.3)  # into a segment
        rig[0].send_signal(signal.SIGSTOP)  # freeze the stream, let both recorders drain
        time.sleep(1.0)
        recorder.send_signal(signal.SIGKILL)
        assert recorder.wait(timeout=10) == -signal.SIGKILL
        reference.send_signal(signal.SIGINT)
        assert reference.wait(timeout=20) == 0
    finally:
        rig[0].send_signal(signal.SIGCONT)
        for proc in (recorder, reference, *rig):
            if proc.poll() is None:
                proc.send_signal(signal.SIGINT)
                try:
                    proc.wait(timeout=10)
                except subprocess.TimeoutExpired:
                    proc.kill()
    segments = bag_segments(bag)
    closed = [s for s in segments if s.state == 'closed']
    assert len(closed) >= 3 and [s.state for s in segments[len(closed):]] in ([], ['incomplete'])
    # every closed segment reads back on its own, and they join without a gap
    previous = None
    for seg in closed:
        indices = segment_indices(bag / seg.name)
        assert np.all(np.diff(indices) == 1)
        assert previous is None or indices[0] == previous + 1
        previous = indices[-1]
    # the bag reads as one: the closed segments, contiguous
    recorded = read_series(bag, 'current', ['index'])['index'].astype(np.int64)
    assert np.all(np.diff(recorded) == 1) and recorded[-1] == previous
    # the loss: what the reference has after the killed recorder's last closed segment
    stream = read_series(ref, 'current', ['index'])['index'].astype(np.int64)
    lost = int(stream[-1] - recorded[-1])
    print(f'SIGKILL lost {lost} samples (one 1 s segment: 1024)')
    assert 0 <= lost <= 1024
