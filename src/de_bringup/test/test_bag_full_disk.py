"""
A full disk ends a recording cleanly: what was written before stays readable.

Each test mounts its own 2 MB tmpfs (root only: skipped with the reason otherwise; CI runs as
root) and writes into it until the disk is full: the writer of the recorder (``BagWriter``)
message by message, then ``de_run`` as a user runs it. Before this change an SQLite3 bag kept
0 messages (one transaction, committed at close) and every case ended in a traceback.
"""

import contextlib
import os
from pathlib import Path
import subprocess

import numpy as np
import pytest
from rclpy.serialization import serialize_message

from de_bringup.analysis.series import read_series
from de_bringup.analysis.series import topic_summary
from de_rosbag.durable import COMMIT_BYTES
from de_rosbag.opening import bag_segments
from de_rosbag.writer import BagWriter
from de_rosbag.typestore import make_typestore
from de_rosbag.recover import recover_bag
from de_interfaces.msg import SampleBlock
from support.processes import executable

SAMPLE_BLOCK = 'de_interfaces/msg/SampleBlock'
SIZE = 32  # samples per block, as the bench's
MCAP_CHUNK = 2**20


def _mount(where: Path) -> Path:
    if os.geteuid() != 0:
        pytest.skip('mounting a small tmpfs needs root (CI runs as root)')
    where.mkdir()
    done = subprocess.run(['mount', '-t', 'tmpfs', '-o', 'size=2m', 'tmpfs', str(where)],
                          capture_output=True, text=True, check=False)
    if done.returncode:
        pytest.skip(f'cannot mount a 2 MB tmpfs: {done.stderr.strip() or done.returncode}')
    return where


@pytest.fixture
def small_disk(tmp_path):
    """A 2 MB tmpfs of the test's own, unmounted afterwards."""
    with _disks(tmp_path, 1) as disks:
        yield disks[0]


@contextlib.contextmanager
def _disks(tmp_path, n):
    mounted = []
    try:
        for k in range(n):
            mounted.append(_mount(tmp_path / f'disk{k}'))
        yield mounted
    finally:
        for where in mounted:
            subprocess.run(['umount', '-l', str(where)], check=False)


def block(b: int) -> bytes:
    msg = SampleBlock(first_index=b * SIZE, sample_rate=1024.0,
                      data=[float(b * SIZE + k) for k in range(SIZE)])
    return serialize_message(msg)


def fill(writer, limit=40000):
    """Write blocks (31.25 ms apart) until a write fails; returns (sent, accepted)."""
    accepted = 0
    for b in range(limit):
        if not writer.write('/current', b * 31_250_000, block(b)):
            return b + 1, accepted
        accepted += 1
    pytest.fail(f'{limit} blocks fitted on a 2 MB disk')


def kept_indices(bag) -> np.ndarray:
    """The sample indices the project's reader finds, checked to run 0, 1, 2, ... whole."""
    indices = read_series(bag, 'current', ['index'])['index'].astype(np.int64)
    assert indices[0] == 0 and np.all(np.diff(indices) == 1)
    return indices


@pytest.mark.parametrize('storage, bound', [('sqlite3', COMMIT_BYTES), ('mcap', MCAP_CHUNK)])
def test_a_full_disk_keeps_every_message_committed_before(small_disk, tmp_path, storage, bound):
    bag = small_disk / 'x'
    writer = BagWriter(bag, storage, make_typestore())
    writer.add_topic('/current', SAMPLE_BLOCK)
    sent, accepted = fill(writer)
    assert ('disk is full' in writer.stopped or 'No space left' in writer.stopped), writer.stopped
    assert not writer.write('/current', 10**12, block(sent))  # stopped: nothing more
    writer.close()  # idempotent, no exception
    kept = len(kept_indices(bag)) // SIZE
    print(f'{storage}: {kept} of {sent} blocks sent kept ({accepted} accepted), '
          f'{writer.stopped!r}, note {writer.stop_note!r}')
    assert writer.stop_note == '' and (bag / 'metadata.yaml').is_file()
    assert kept == writer.counts['/current'] > 0
    # lost: at most one uncommitted transaction (SQLite3) or chunk (MCAP)
    assert (accepted - kept) * len(block(0)) <= bound + len(block(0))
    assert recover_bag(bag, tmp_path / 'rec').output is None  # complete and readable


@pytest.mark.parametrize('storage', ['mcap', 'sqlite3'])
def test_a_full_disk_stops_a_segmented_bag_without_rotating_further(small_disk, tmp_path,
                                                                      storage):
    bag = small_disk / 'x'
    writer = BagWriter(bag, storage, make_typestore(), segment_duration=10.0)
    writer.add_topic('/current', SAMPLE_BLOCK)
    sent, accepted = fill(writer)
    assert writer.stopped
    after = sorted(p.name for p in bag.iterdir())
    for k in range(1, 4):  # later stamps, three segments on: no new segment directory
        assert not writer.write('/current', (sent + 320 * k) * 31_250_000, block(sent))
    writer.close()
    assert sorted(p.name for p in bag.iterdir()) == after
    assert len([p for p in bag.iterdir() if p.is_dir()]) <= 1
    segments = bag_segments(bag)
    closed = [s for s in segments if s.state == 'closed']
    assert len(closed) >= 5 and len(segments) - len(closed) <= 1
    listed = len(kept_indices(bag)) // SIZE
    result = recover_bag(bag, tmp_path / 'rec')  # beside the full disk
    recovered = result.messages if result.output else listed
    if result.output:
        assert len(kept_indices(result.output)) // SIZE == recovered
    print(f'{storage} segmented: {listed} of {sent} blocks sent listed in {len(closed)} '
          f'closed segments, {recovered} recovered ({accepted} accepted), '
          f'{writer.stopped!r}, note {writer.stop_note!r}')
    assert result.lost == 0 and recovered == writer.counts['/current'] > 0
    assert (accepted - recovered) * len(block(0)) <= MCAP_CHUNK + len(block(0))


@pytest.mark.ros
@pytest.mark.parametrize('storage, extra', [('sqlite3', []),
                                            ('mcap', ['--segment-duration', '10'])])
def test_de_run_on_a_full_disk_exits_1_with_one_line(small_disk, tmp_path, namespace, storage,
                                                     extra):
    bag = small_disk / 'x'
    proc = subprocess.run(
        [executable('de_bringup', 'de_run'), 'bench', 'constant_command', '--duration', '200',
         '--storage', storage, *extra, '--bag', str(bag), '--namespace', namespace],
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, timeout=120, check=False)
    out = proc.stdout
    lines = out.splitlines()
    errors = [line for line in lines if 'de_run: error' in line]
    print(f'{storage} {extra}: exit {proc.returncode}; ' + ' | '.join(errors))
    assert proc.returncode == 1, out
    assert 'Traceback' not in out, out
    assert len(errors) == 1 and 'the recording stopped at sim time' in errors[0], out
    # one ERROR line of the recorder, one of de_run
    assert len([line for line in lines if 'recording stopped' in line]) == 2, out
    count = int(errors[0].split(' message(s) written before')[0].rsplit(' ', 1)[1])
    if 'de_bag recover' in errors[0]:
        result = recover_bag(bag, tmp_path / 'rec')
        assert result.lost == 0 and result.messages == count
        bag = result.output
    else:
        assert 'metadata.yaml written' in errors[0]
        assert recover_bag(bag, tmp_path / 'rec').output is None
    blocks = read_series(bag, f'{namespace}/current', ['index'])['index']
    assert len(blocks) // SIZE > 0
    total = sum(n for _, _, n in topic_summary(bag))
    assert total == count


@pytest.mark.ros
def test_the_recorder_says_it_stopped_on_its_status(small_disk, ros_context):
    from de_bringup.nodes.recorder_node import RecorderNode
    from rclpy.parameter import Parameter

    recorder = RecorderNode(context=ros_context, parameter_overrides=[
        Parameter('bag', value=str(small_disk / 'x')), Parameter('storage', value='sqlite3'),
        Parameter('stamps', value='system'), Parameter('topics', value=['current'])])
    try:
        on_message = recorder._subs['/current'].callback
        for b in range(40000):
            on_message(block(b))
            if recorder.stopped:
                break
        assert 'database or disk is full' in recorder.stopped
        assert 'readable, metadata.yaml written' in recorder.stopped
        assert recorder._status.counts == {'write_stopped': 1}
        assert recorder._status.last == f'write_stopped: {recorder.stopped}'
        on_message(block(b + 1))  # said once
        assert recorder._status.counts == {'write_stopped': 1}
    finally:
        recorder.destroy_node()
    assert len(kept_indices(small_disk / 'x')) // SIZE == recorder.counts['/current'] > 0
