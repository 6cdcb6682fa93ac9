"""
Bag paths and metadata the tools must not take at face value: a file given for a
bag, counts that are no numbers, bag and output paths that cannot be created.
"""

from pathlib import Path

import pytest
from rclpy.serialization import serialize_message

from de_bringup.analysis.series import read_series
from de_bringup.analysis.series import topic_summary
from de_rosbag.opening import bag_segments
from de_rosbag.typestore import BagError
from de_rosbag.writer import BagWriter
from de_rosbag.typestore import make_typestore
from de_interfaces.msg import SampleBlock
from support.processes import de_bag

SAMPLE_BLOCK = 'de_interfaces/msg/SampleBlock'


def write_blocks(path, n_blocks=3, size=4):
    writer = BagWriter(path, 'mcap', make_typestore())
    writer.add_topic('/current', SAMPLE_BLOCK)
    for b in range(n_blocks):
        msg = SampleBlock(first_index=b * size, sample_rate=1000.0, data=[1.0] * size)
        writer.write('/current', b * 1000, serialize_message(msg))
    writer.close()


def one_error_line(out):
    lines = out.stderr.strip().splitlines()
    assert out.returncode == 1 and len(lines) == 1 and 'Traceback' not in out.stderr, out.stderr
    assert lines[0].startswith('de_bag: error: ')
    return lines[0]


def test_a_file_is_not_read_as_the_bag_of_its_folder(tmp_path):
    bag = tmp_path / 'bag'
    write_blocks(bag)
    notes = bag / 'notes.txt'
    notes.write_text('a user file\n')
    for path in (notes, bag / 'metadata.yaml', bag / 'bag.mcap'):
        with pytest.raises(BagError, match='is a file, not a bag'):
            topic_summary(path)
        with pytest.raises(BagError, match='is a file, not a bag'):
            read_series(path, 'current', ['data'])
        with pytest.raises(BagError, match='is a file, not a bag'):
            bag_segments(path)
    line = one_error_line(de_bag('info', notes))
    assert f'{bag}?' in line  # its folder is a bag: named as the likely meaning
    assert topic_summary(bag) == [('/current', SAMPLE_BLOCK, 3)]


@pytest.mark.parametrize('edit, field', [
    (('  message_count: 3', '  message_count: lots'), 'message_count'),
    (('    message_count: 3', '    message_count: lots'), 'message_count'),
    (('  message_count: 3', '  message_count: -3'), 'message_count'),
    (('  message_count: 3', '  message_count: 3.5'), 'message_count'),
    (('nanoseconds_since_epoch: 0', 'nanoseconds_since_epoch: soon'), 'starting_time'),
])
def test_metadata_counts_and_times_that_are_no_integers_are_refused(tmp_path, edit, field):
    bag = tmp_path / 'bag'
    write_blocks(bag)
    meta = bag / 'metadata.yaml'
    text = meta.read_text()
    old, new = edit
    assert old in text
    meta.write_text(text.replace(old, new))
    with pytest.raises(BagError, match=f'unusable rosbag2 metadata: .*{field}'):
        topic_summary(bag)
    for args in (('info', bag), ('csv', bag, 'current', 'data')):
        line = one_error_line(de_bag(*args))
        assert 'unusable rosbag2 metadata' in line and field in line


@pytest.mark.parametrize('where', ['under_a_file', 'sys'])
def test_a_bag_that_cannot_be_created_is_a_bag_error_and_leaves_nothing(tmp_path, where):
    if where == 'sys':
        if not Path('/sys').is_dir():
            pytest.skip('no /sys here')
        path = Path('/sys/de_bag_test_bag')
    else:
        (tmp_path / 'a_file').write_text('x')
        path = tmp_path / 'a_file' / 'bag'
    with pytest.raises(BagError, match='cannot create the bag'):
        BagWriter(path, 'mcap', make_typestore())
    with pytest.raises(BagError, match='cannot create the bag'):
        BagWriter(path, 'mcap', make_typestore(), segment_duration=1.0)
    assert not path.exists()


def test_a_failed_segment_start_removes_only_what_it_made(tmp_path, monkeypatch):
    import de_rosbag.writer as bag_io

    def refuse(self):
        raise PermissionError(13, 'Permission denied')

    monkeypatch.setattr(bag_io.Writer, 'open', refuse)
    with pytest.raises(BagError, match='Permission denied'):
        BagWriter(tmp_path / 'bag', 'mcap', make_typestore(), segment_duration=1.0)
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize('command', ['csv', 'plot'])
@pytest.mark.parametrize('where', ['under_a_file', 'sys', 'a_directory'])
def test_an_output_that_cannot_be_written_is_one_line(tmp_path, command, where):
    bag = tmp_path / 'bag'
    write_blocks(bag)
    (tmp_path / 'a_file').write_text('x')
    out = {'under_a_file': tmp_path / 'a_file' / 'x.png', 'sys': Path('/sys/de_bag_x.png'),
           'a_directory': tmp_path}[where]
    line = one_error_line(de_bag(command, bag, 'current', 'data', '-o', out, '--force'))
    assert str(out) in line
    assert (tmp_path / 'a_file').read_text() == 'x'


def test_a_plot_format_matplotlib_cannot_write_is_one_line(tmp_path):
    bag = tmp_path / 'bag'
    write_blocks(bag)
    line = one_error_line(de_bag('plot', bag, 'current', 'data', '-o', tmp_path / 'x.nope'))
    assert "Format 'nope' is not supported" in line
