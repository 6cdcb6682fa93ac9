"""Writing and reading our bags with rosbags: both storages, failures, broken files."""

import pytest
from rclpy.serialization import serialize_message

from de_interfaces.msg import SampleBlock
from de_bringup.bag_io import BagError
from de_bringup.bag_io import BagWriter
from de_bringup.bag_io import make_typestore
from de_bringup.bag_io import open_bag
from de_bringup.bag_analysis import read_series
from de_bringup.bag_analysis import topic_summary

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
