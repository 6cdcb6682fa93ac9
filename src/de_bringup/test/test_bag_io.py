"""Writing and reading our bags with rosbags: both storages, failures, broken files, segments."""

import hashlib
import logging
from pathlib import Path

import numpy as np
import pytest
from rosbags.rosbag2 import Reader
from rclpy.serialization import serialize_message

from de_bringup.analysis.series import read_series
from de_bringup.analysis.series import topic_summary
from de_rosbag.opening import bag_segments
from de_rosbag.typestore import BagError
from de_rosbag.writer import BagWriter
from de_rosbag.typestore import make_typestore
from de_rosbag.opening import open_bag
from de_rosbag.recover import recover_bag
from de_rosbag.recover import RecoveredFile
from de_interfaces.msg import SampleBlock
from support.bags import kill_while_writing
from support.bags import write_segmented

SAMPLE_BLOCK = 'de_interfaces/msg/SampleBlock'


def write_blocks(path, storage, n_blocks=5, size=4):
    writer = BagWriter(path, storage, make_typestore())
    writer.add_topic('/current', SAMPLE_BLOCK)
    for b in range(n_blocks):
        msg = SampleBlock(first_index=b * size, sample_rate=1000.0,
                          data=[float(b * size + k) for k in range(size)])
        msg.header.stamp.nanosec = b * size * 1_000_000
        assert writer.write('/current', b * 1000, serialize_message(msg))
    writer.close()
    return writer


@pytest.mark.parametrize('storage', ['mcap', 'sqlite3'])
def test_rclpy_bytes_round_trip_through_rosbags(tmp_path, storage):
    bag = tmp_path / 'bag'
    write_blocks(bag, storage)
    assert topic_summary(bag) == [('/current', SAMPLE_BLOCK, 5)]
    series = read_series(bag, 'current', ['index', 'data'])
    assert list(series['index']) == list(range(20))
    assert list(series['data']) == [float(k) for k in range(20)]
    assert series['t'][5] == pytest.approx(0.005)


def test_a_failed_write_is_counted_and_the_bag_survives(tmp_path):
    bag = tmp_path / 'bag'
    writer = BagWriter(bag, 'mcap', make_typestore())
    writer.add_topic('/current', SAMPLE_BLOCK)
    assert not writer.write('/not_registered', 0, b'')
    assert writer.write('/current', 1, serialize_message(SampleBlock(data=[1.0])))
    writer.close()
    writer.close()  # idempotent
    assert writer.failures == 1 and 'not_registered' in writer.last_error
    assert topic_summary(bag) == [('/current', SAMPLE_BLOCK, 1)]


def test_an_existing_bag_is_never_overwritten(tmp_path):
    write_blocks(tmp_path / 'bag', 'mcap')
    with pytest.raises(BagError, match='exists already'):
        BagWriter(tmp_path / 'bag', 'mcap', make_typestore())


def test_unknown_storage_and_type_are_refused(tmp_path):
    with pytest.raises(BagError, match='storage must be one of'):
        BagWriter(tmp_path / 'a', 'rosbag1', make_typestore())
    writer = BagWriter(tmp_path / 'b', 'mcap', make_typestore())
    with pytest.raises(BagError, match='unknown to the typestore'):
        writer.add_topic('/x', 'nope_msgs/msg/Nope')
    writer.close()


def test_missing_unclosed_and_truncated_bags_give_one_line_errors(tmp_path):
    with pytest.raises(BagError, match='no such bag'):
        open_bag(tmp_path / 'missing')
    (tmp_path / 'unclosed').mkdir()
    with pytest.raises(BagError, match='no metadata.yaml'):
        open_bag(tmp_path / 'unclosed')
    bag = tmp_path / 'bag'
    write_blocks(bag, 'mcap')
    mcap = next(bag.glob('*.mcap'))
    mcap.write_bytes(mcap.read_bytes()[:40])
    with pytest.raises(BagError) as info:
        with open_bag(bag) as reader:
            list(reader.messages())
    assert '\n' not in str(info.value)


def test_unknown_topic_and_field_are_named(tmp_path):
    bag = tmp_path / 'bag'
    write_blocks(bag, 'mcap')
    with pytest.raises(BagError, match='no topic /truth'):
        read_series(bag, 'truth', ['strain'])
    with pytest.raises(BagError, match="no field 'strain'"):
        read_series(bag, 'current', ['strain'])


def contiguous_indices(bag):
    indices = read_series(bag, 'current', ['index'])['index'].astype(np.int64)
    assert indices[0] == 0 and np.all(np.diff(indices) == 1)
    return indices


@pytest.mark.parametrize('storage, suffix', [('mcap', 'mcap'), ('sqlite3', 'db3')])
def test_a_segmented_bag_is_one_split_rosbag2_bag(tmp_path, storage, suffix):
    bag = tmp_path / 'run'
    writer = write_segmented(bag, storage)
    assert writer.segments == 4
    assert sorted(p.name for p in bag.iterdir()) == [
        'metadata.yaml', *(f'run_{k}.{suffix}' for k in range(4))]
    assert [(s.name, s.state, s.messages) for s in bag_segments(bag)] == [
        (f'run_{k}.{suffix}', 'closed', 250 if k < 3 else 125) for k in range(4)]
    assert bag_segments(bag)[1].start_ns == 1_000_000_000
    assert topic_summary(bag) == [('/current', SAMPLE_BLOCK, 875)]
    assert len(contiguous_indices(bag)) == 3500
    # every closed segment is a complete storage file that opens on its own
    with Reader(bag / f'run_2.{suffix}') as reader:
        assert reader.message_count == 250


def test_default_layout_is_one_file(tmp_path):
    write_blocks(tmp_path / 'bag', 'mcap')
    assert sorted(p.name for p in (tmp_path / 'bag').iterdir()) == ['bag.mcap', 'metadata.yaml']
    assert [s.state for s in bag_segments(tmp_path / 'bag')] == ['closed']


def test_topics_added_late_and_stamps_that_jump_back(tmp_path):
    bag = tmp_path / 'bag'
    writer = BagWriter(bag, 'mcap', make_typestore(), segment_duration=1.0)
    writer.add_topic('/current', SAMPLE_BLOCK)
    raw = serialize_message(SampleBlock(sample_rate=1.0, data=[0.0]))
    # system-time stamps before /clock runs, then sim time from 0: the segment restarts
    assert writer.write('/current', 1_700_000_000_000_000_000, raw)
    for k in range(30):
        if k == 15:
            writer.add_topic('/voltage', SAMPLE_BLOCK)
        assert writer.write('/current', k * 100_000_000, raw)
        if k >= 15:
            assert writer.write('/voltage', k * 100_000_000, raw)
    writer.close()
    assert [s.messages for s in bag_segments(bag)] == [11, 15, 20]
    assert topic_summary(bag) == [('/current', SAMPLE_BLOCK, 31), ('/voltage', SAMPLE_BLOCK, 15)]


def test_a_bad_segment_duration_is_refused(tmp_path):
    for value in (-1.0, float('nan'), float('inf')):
        with pytest.raises(BagError, match='segment_duration must be'):
            BagWriter(tmp_path / 'bag', 'mcap', make_typestore(), segment_duration=value)


def tree(root):
    """sha256 of every file and the name of every directory under ``root``."""
    return {str(p.relative_to(root)): (hashlib.sha256(p.read_bytes()).hexdigest()
                                       if p.is_file() else 'dir') for p in root.rglob('*')}


def test_the_segment_being_written_at_a_kill_is_skipped_with_one_warning(tmp_path, caplog):
    bag = tmp_path / 'run'
    kill_while_writing(bag, 3.5)
    assert [(s.name, s.state) for s in bag_segments(bag)] == [
        ('run_0.mcap', 'closed'), ('run_1.mcap', 'closed'), ('run_2.mcap', 'closed'),
        ('run_3', 'incomplete')]
    with caplog.at_level(logging.WARNING, logger='de_rosbag'):
        assert len(contiguous_indices(bag)) == 3000  # the last (half) segment lost, no more
        assert topic_summary(bag) == [('/current', SAMPLE_BLOCK, 750)]
    warnings = [r.getMessage() for r in caplog.records]
    assert len(warnings) == 1 and 'skipping run_3 (was being written' in warnings[0]
    before = tree(bag)
    result = recover_bag(bag)
    assert tree(bag) == before
    assert result.output == tmp_path / 'run_recovered' and result.lost == 0
    # (its MCAP header is on disk from the start: the segment's file is torn, not empty)
    assert result.files[-1] == RecoveredFile(
        'run_3/run_3.mcap', 'incomplete', 0, -1, 0,
        'torn: it ends without its footer (written at a kill, or cut short)')
    assert len(contiguous_indices(result.output)) == 3000


def test_a_kill_in_the_first_segment_or_of_a_one_file_bag_is_a_clear_error(tmp_path):
    # 0.5 s of small blocks: all in the open MCAP chunk, no message on disk at the kill
    kill_while_writing(tmp_path / 'seg', 0.5)
    kill_while_writing(tmp_path / 'one', 0.5, segment=0.0)
    for name in ('seg', 'one'):
        with pytest.raises(BagError, match='killed before any message reached the disk'):
            open_bag(tmp_path / name)
    # 1.5 s at 2 MiB/s: chunks on disk, in the first (1.75 s) segment
    kill_while_writing(tmp_path / 'chunks', 1.5, size=256, segment=1.75, rate=256_000)
    with pytest.raises(BagError, match='no closed segment to read, the recording was '
                                       'killed: .* try de_bag recover'):
        open_bag(tmp_path / 'chunks')


def test_recover_reads_a_killed_mcap_up_to_where_it_is_torn(tmp_path):
    # 2 MiB/s in 2 KiB blocks; rosbags writes a chunk every 1 MiB: two closed 1.75 s
    # segments, and 2.5 MiB of the third, of which two chunks are on disk at the kill.
    bag = tmp_path / 'run'
    kill_while_writing(bag, 4.75, size=256, segment=1.75, rate=256_000)
    assert [s.state for s in bag_segments(bag)] == ['closed', 'closed', 'incomplete']
    before = tree(bag)
    assert len(contiguous_indices(bag)) == 3.5 * 256_000
    result = recover_bag(bag)
    assert tree(bag) == before  # the original is never changed
    assert [(f.name, f.state) for f in result.files] == [
        ('run_0.mcap', 'closed'), ('run_1.mcap', 'closed'), ('run_2/run_2.mcap', 'incomplete')]
    assert result.files[2].note.startswith('torn') and result.lost == 0
    after = len(contiguous_indices(result.output))
    assert 4.0 * 256_000 < after < 4.75 * 256_000
    assert result.topics == {'/current': after // 256} == {'/current': result.messages}
    assert sorted(p.name for p in result.output.iterdir()) == [
        'metadata.yaml', 'run_recovered.mcap']


def test_a_kill_during_a_rotation_loses_nothing_after_recover(tmp_path, caplog):
    bag = tmp_path / 'run'
    write_segmented(bag, seconds=2.0)
    # the state between closing segment 2 in its directory and indexing it
    writer = BagWriter(bag / 'run_2', 'mcap', make_typestore())
    writer.add_topic('/current', SAMPLE_BLOCK)
    msg = SampleBlock(first_index=2000, sample_rate=1000.0, data=[0.0] * 4)
    msg.header.stamp.sec = 2
    writer.write('/current', 2_000_000_000, serialize_message(msg))
    writer.close()
    with caplog.at_level(logging.WARNING, logger='de_rosbag'):
        assert len(contiguous_indices(bag)) == 2000
    assert 'closed but not indexed' in caplog.records[0].getMessage()
    before = tree(bag)
    result = recover_bag(bag, tmp_path / 'out')
    assert tree(bag) == before
    assert [(f.name, f.state, f.messages) for f in result.files][-1] == (
        'run_2/run_2.mcap', 'unindexed', 1)
    assert len(contiguous_indices(tmp_path / 'out')) == 2004
    assert recover_bag(tmp_path / 'out').output is None  # complete and readable
    with pytest.raises(BagError, match='out exists already'):
        recover_bag(bag, tmp_path / 'out')


def test_recover_reads_what_is_left_of_a_truncated_sqlite3_file(tmp_path):
    bag = tmp_path / 'run'
    write_segmented(bag, 'sqlite3', seconds=10.0, size=16, segment=0.0)  # 625 messages
    db3 = bag / 'run.db3'
    data = db3.read_bytes()
    db3.write_bytes(data[:len(data) // 2])
    before = tree(bag)
    with pytest.raises(BagError):
        open_bag(bag)
    result = recover_bag(bag)
    assert tree(bag) == before
    kept = len(contiguous_indices(result.output)) // 16  # the first messages, none skipped
    assert 0.3 * 625 < kept < 0.5 * 625 and result.lost == 625 - kept
    assert result.files[0].unreadable == -1 and 'cut short' in result.files[0].note
    assert result.output.joinpath('run_recovered.db3').is_file()


def test_a_segment_moved_while_listing_is_not_a_traceback(tmp_path, monkeypatch):
    """A live recorder renames a segment into place when it closes; listing must not crash."""
    import de_rosbag.opening as bag_io

    bag = tmp_path / 'bag'
    write_segmented(bag, close=False)
    gone = bag / 'ghost'
    real_iterdir = Path.iterdir

    def iterdir(self):
        entries = list(real_iterdir(self))
        if self == bag:
            entries.append(gone)  # listed, then renamed away before it is looked at
        return iter(entries)

    real_is_dir = Path.is_dir
    monkeypatch.setattr(Path, 'iterdir', iterdir)
    monkeypatch.setattr(Path, 'is_dir', lambda self: True if self == gone else real_is_dir(self))
    segments = bag_io.bag_segments(bag)
    assert all(s.name != 'ghost' for s in segments)
