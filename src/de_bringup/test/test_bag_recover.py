"""
``de_bag recover``: one bag directory in, a new bag out; the original is never changed.

Every test hashes the files it gives to ``recover`` before and after: a recovery tool that
deletes, merges or rewrites what it did not create fails here.
"""

import hashlib
import os
from pathlib import Path
import subprocess

import numpy as np
import pytest
from rclpy.serialization import serialize_message

from de_bringup.analysis.series import read_series
from de_bringup.analysis.series import topic_summary
from de_rosbag.writer import BagWriter
from de_rosbag.typestore import make_typestore
from de_interfaces.msg import SampleBlock
from support.bags import kill_while_writing
from support.processes import de_bag

SAMPLE_BLOCK = 'de_interfaces/msg/SampleBlock'


def tree(root):
    """Every file (sha256) and directory under ``root``, by relative path."""
    root = Path(root)
    return {str(p.relative_to(root)): (hashlib.sha256(p.read_bytes()).hexdigest()
                                       if p.is_file() else 'dir')
            for p in sorted(root.rglob('*'))}


def write_bag(path, storage='mcap', blocks=50, size=4, segment=0.0, rate=1000):
    """/current SampleBlocks of ``size`` samples at ``rate`` Hz, stamped by sample time."""
    writer = BagWriter(path, storage, make_typestore(), segment_duration=segment)
    writer.add_topic('/current', SAMPLE_BLOCK)
    for b in range(blocks):
        stamp = b * size * 1_000_000_000 // rate
        msg = SampleBlock(first_index=b * size, sample_rate=float(rate),
                          data=[float(b * size + k) for k in range(size)])
        msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(stamp, 1_000_000_000)
        assert writer.write('/current', stamp, serialize_message(msg))
    writer.close()
    return path


def indices(bag):
    index = read_series(bag, 'current', ['index'])['index'].astype(np.int64)
    assert index[0] == 0 and np.all(np.diff(index) == 1)
    return index


def assert_one_line_error(out, *parts):
    assert out.returncode == 1, out.stdout + out.stderr
    lines = out.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith('de_bag: error: '), out.stderr
    assert 'Traceback' not in out.stderr
    for part in parts:
        assert part in lines[0]


def test_a_folder_of_bags_is_refused_and_nothing_in_it_changes(tmp_path):
    # a reported case: two bags and a user's file in a sub-folder, recover on the parent
    parent = tmp_path / 'field_day'
    write_bag(parent / 'morning', 'mcap', segment=0.05)
    write_bag(parent / 'afternoon', 'sqlite3')
    (parent / 'notes').mkdir()
    (parent / 'notes' / 'plan.txt').write_text('tube 3 cracked at 1.8 kV\n')
    (parent / 'afternoon' / 'README').write_text('the good run\n')
    before = tree(tmp_path)
    out = de_bag('recover', parent)
    assert_one_line_error(out, str(parent), 'morning', 'afternoon', 'one bag directory')
    assert out.stdout == ''
    assert tree(tmp_path) == before
    assert topic_summary(parent / 'morning') == [('/current', SAMPLE_BLOCK, 50)]


@pytest.mark.parametrize('case, message', [
    ('missing', 'no such bag'),
    ('file', 'is a file, not a bag: give the bag directory'),
    ('empty', 'not a bag directory'),
    ('user_files', 'not a bag directory'),
    ('bag_with_a_bag_inside', 'holds other bags (inner)'),
    ('bags_named_like_segments', 'a folder of bags (tube_1, tube_2)'),
])
def test_anything_but_one_bag_directory_is_refused_touching_nothing(tmp_path, case, message):
    write_bag(tmp_path / 'bag')
    target = {'missing': tmp_path / 'nope', 'file': tmp_path / 'bag' / 'bag.mcap',
              'empty': tmp_path / 'empty', 'user_files': tmp_path / 'docs',
              'bag_with_a_bag_inside': tmp_path / 'bag',
              'bags_named_like_segments': tmp_path / 'tube'}[case]
    (tmp_path / 'empty').mkdir()
    (tmp_path / 'docs' / 'sub').mkdir(parents=True)
    (tmp_path / 'docs' / 'sub' / 'x.txt').write_text('x')
    if case == 'bag_with_a_bag_inside':
        write_bag(tmp_path / 'bag' / 'inner', blocks=3)
    if case == 'bags_named_like_segments':  # two runs, not the recorder's one segment dir
        write_bag(tmp_path / 'tube' / 'tube_1', blocks=3)
        write_bag(tmp_path / 'tube' / 'tube_2', blocks=3)
    before = tree(tmp_path)
    out = de_bag('recover', target)
    assert_one_line_error(out, message)
    assert tree(tmp_path) == before


@pytest.mark.parametrize('storage, segment', [('mcap', 0.0), ('sqlite3', 0.0), ('mcap', 0.05)])
def test_a_healthy_bag_is_reported_complete_and_nothing_is_written(tmp_path, storage,
                                                                   segment):
    bag = write_bag(tmp_path / 'run', storage, segment=segment)
    before = tree(tmp_path)
    out = de_bag('recover', bag)
    assert out.returncode == 0 and out.stderr == ''
    assert out.stdout.strip().splitlines() == [
        f'{bag}: complete and readable ({len(list(bag.glob("*." + bag_suffix(storage))))} '
        f'segment(s), 50 message(s)); nothing written']
    assert tree(tmp_path) == before


def bag_suffix(storage):
    return 'mcap' if storage == 'mcap' else 'db3'


def test_a_truncated_bag_with_metadata_is_recovered_beside_it(tmp_path):
    # 2 KiB blocks: rosbags writes a 1 MiB chunk every ~500 messages; 1600 messages make
    # three complete chunks and a fourth; the cut at half the file falls inside the second
    bag = write_bag(tmp_path / 'run', blocks=1600, size=256, rate=256_000)
    mcap = bag / 'run.mcap'
    data = mcap.read_bytes()
    mcap.write_bytes(data[:len(data) // 2])
    before = tree(bag)
    out = de_bag('recover', bag)
    assert out.returncode == 0, out.stderr
    assert tree(bag) == before
    recovered = tmp_path / 'run_recovered'
    kept = len(indices(recovered)) // 256
    assert 700 < kept < 850  # the whole first chunk and the part of the second before the cut
    assert topic_summary(recovered) == [('/current', SAMPLE_BLOCK, kept)]
    assert f'recovered {kept} message(s) into {recovered}' in out.stdout
    assert f'metadata.yaml lists 1600 message(s): {1600 - kept} lost' in out.stdout
    assert 'run.mcap' in out.stdout and 'torn' in out.stdout
    assert sorted(p.name for p in recovered.iterdir()) == ['metadata.yaml',
                                                           'run_recovered.mcap']
    # a complete MCAP: an independent reader finds its summary and every message
    from mcap.reader import make_reader
    with open(recovered / 'run_recovered.mcap', 'rb') as handle:
        reader = make_reader(handle)
        assert reader.get_summary().statistics.message_count == kept
        assert sum(1 for _ in reader.iter_messages()) == kept
    # the recovered bag is healthy; a second run refuses to overwrite it
    assert 'complete and readable' in de_bag('recover', recovered).stdout
    assert_one_line_error(de_bag('recover', bag), 'exists already', '--force')
    assert tree(bag) == before


def test_a_bag_cut_inside_its_only_chunk_keeps_the_messages_before_the_cut(tmp_path):
    bag = write_bag(tmp_path / 'run', blocks=200)
    mcap = bag / 'run.mcap'
    data = mcap.read_bytes()
    mcap.write_bytes(data[:len(data) * 2 // 5])
    before = tree(bag)
    out = de_bag('recover', bag, '-o', tmp_path / 'out' / 'saved')
    assert out.returncode == 0, out.stderr
    kept = len(indices(tmp_path / 'out' / 'saved')) // 4
    assert 50 < kept < 200
    assert f'metadata.yaml lists 200 message(s): {200 - kept} lost' in out.stdout
    assert tree(bag) == before


@pytest.mark.parametrize('storage', ['mcap', 'sqlite3'])
def test_an_unreadable_bag_says_why_and_writes_nothing(tmp_path, storage):
    bag = write_bag(tmp_path / 'run', storage)
    storage_file = bag / f'run.{bag_suffix(storage)}'
    storage_file.write_bytes(np.random.default_rng(1).bytes(storage_file.stat().st_size))
    before = tree(tmp_path)
    out = de_bag('recover', bag)
    assert_one_line_error(out, str(bag), 'nothing could be recovered', storage_file.name,
                          'not an MCAP file' if storage == 'mcap' else 'not an SQLite3')
    assert tree(tmp_path) == before


def test_an_existing_output_is_replaced_only_with_force_and_only_if_it_is_a_bag(tmp_path):
    bag = write_bag(tmp_path / 'run', blocks=200)
    mcap = bag / 'run.mcap'
    mcap.write_bytes(mcap.read_bytes()[:3000])
    before = tree(bag)
    assert de_bag('recover', bag).returncode == 0
    first = tree(tmp_path / 'run_recovered')
    out = de_bag('recover', bag, '--force')
    assert out.returncode == 0, out.stderr
    assert tree(tmp_path / 'run_recovered') == first  # the same bag again, written afresh
    (tmp_path / 'mine').mkdir()
    (tmp_path / 'mine' / 'thesis.tex').write_text('\\chapter{}')
    mine = tree(tmp_path / 'mine')
    assert_one_line_error(de_bag('recover', bag, '-o', tmp_path / 'mine', '--force'),
                          'not a bag', 'thesis.tex')
    assert tree(tmp_path / 'mine') == mine
    for output in (bag, bag / 'inside', tmp_path):
        assert_one_line_error(de_bag('recover', bag, '-o', output, '--force'), 'output')
    assert tree(bag) == before


def test_a_killed_segmented_recording_is_recovered_into_a_new_bag(tmp_path):
    # 2 MiB/s in 2 KiB blocks, 1.75 s segments: two closed segments, 2.5 MiB of the third,
    # of which two chunks are on disk at the kill (rosbags writes a chunk every 1 MiB)
    bag = tmp_path / 'run'
    kill_while_writing(bag, 4.75, size=256, segment=1.75, rate=256_000)
    before = tree(bag)
    assert len(indices(bag)) == 3.5 * 256_000  # the readers skip the killed segment
    out = de_bag('recover', bag)
    assert out.returncode == 0, out.stderr
    assert tree(bag) == before
    recovered = tmp_path / 'run_recovered'
    assert 4.0 * 256_000 < len(indices(recovered)) < 4.75 * 256_000
    assert 'run_2/run_2.mcap' in out.stdout and 'incomplete' in out.stdout


def test_a_recording_killed_in_its_first_segment_is_recovered_without_metadata(tmp_path):
    # 1.5 MiB of a first 1.75 s segment: one chunk on disk, no metadata.yaml anywhere
    bag = tmp_path / 'run'
    kill_while_writing(bag, 1.5, size=256, segment=1.75, rate=256_000)
    assert sorted(str(p.relative_to(bag)) for p in bag.rglob('*')) == ['run_0',
                                                                      'run_0/run_0.mcap']
    before = tree(bag)
    out = de_bag('recover', bag)
    assert out.returncode == 0, out.stderr
    assert tree(bag) == before
    kept = len(indices(tmp_path / 'run_recovered')) // 256
    assert 400 < kept < 1500
    assert 'no readable metadata.yaml, so the number lost is not known' in out.stdout


def test_a_recording_killed_in_its_first_segment_of_sqlite3_says_why_not(tmp_path):
    bag = tmp_path / 'run'
    kill_while_writing(bag, 0.4, storage='sqlite3', segment=0.0)
    before = tree(tmp_path)
    out = de_bag('recover', bag)
    assert_one_line_error(out, 'nothing could be recovered', 'run.db3', 'SQLite3')
    assert tree(tmp_path) == before


def test_recover_help_says_what_it_does_and_does_not():
    out = de_bag('recover', '--help')
    assert out.returncode == 0
    text = ' '.join(out.stdout.split())
    for part in ('one bag directory', '_recovered', '-o', '--force', 'never changed',
                 'complete and readable', 'exit status 1'):
        assert part in text, part


@pytest.fixture
def read_only_disk(tmp_path):
    """A small tmpfs of the test's own, to be remounted read-only (root only)."""
    if os.geteuid() != 0:
        pytest.skip('mounting a tmpfs needs root (CI runs as root)')
    where = tmp_path / 'ro'
    where.mkdir()
    done = subprocess.run(['mount', '-t', 'tmpfs', '-o', 'size=4m', 'tmpfs', str(where)],
                          capture_output=True, text=True)
    if done.returncode != 0:
        pytest.skip(f'cannot mount a tmpfs: {done.stderr.strip() or done.returncode}')
    try:
        yield where
    finally:
        subprocess.run(['umount', '-l', str(where)], check=False)


def test_a_read_only_output_place_is_one_line_and_nothing_changes(tmp_path, read_only_disk):
    # was: a traceback from mkdtemp, both with -o on a read-only mount and for the
    # default BAG_recovered beside a bag on one
    torn = write_bag(read_only_disk / 'torn', blocks=20)
    (torn / 'metadata.yaml').unlink()  # killed before its metadata: recover would write
    subprocess.run(['mount', '-o', 'remount,ro', str(read_only_disk)], check=True)
    before = tree(read_only_disk)
    for args in ((), ('-o', read_only_disk / 'elsewhere')):
        out = de_bag('recover', torn, *args)
        assert out.returncode == 1
        assert 'cannot write the recovered bag there (Read-only file system)' in out.stderr
        assert 'Traceback' not in out.stderr and len(out.stderr.strip().splitlines()) == 1
    assert tree(read_only_disk) == before
    # elsewhere, the same bag is recovered
    out = de_bag('recover', torn, '-o', tmp_path / 'recovered')
    assert out.returncode == 0, out.stderr
    assert len(indices(tmp_path / 'recovered')) == 20 * 4
