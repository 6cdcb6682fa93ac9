"""
The recorder's MCAP writer (LeanWriter) writes byte for byte the bag rosbags' own writer
writes: the storage file (chunks, indexes, summary) and metadata.yaml; the readers read back
every message as written. No rclpy here.
"""

import random

from mcap.reader import make_reader
import pytest
from rosbags.rosbag2 import Reader
from rosbags.rosbag2 import StoragePlugin
from rosbags.rosbag2 import Writer

from de_rosbag.writer import LeanWriter
from de_rosbag.typestore import make_typestore
from de_rosbag.typestore import message_definition

TOPICS = (('/clock', 'rosgraph_msgs/msg/Clock'), ('/voltage', 'de_interfaces/msg/SampleBlock'),
          ('/command', 'de_interfaces/msg/ActuatorCommand'),
          ('/setpoint', 'de_interfaces/msg/Setpoint'))


def messages(count: int, seed: int = 1):
    """(topic index, stamp ns, bytes): sizes from 4 B to 40 kB (chunks of 1 MiB fill and
    close), stamps that go back now and then (held messages written at a later clock)."""
    rng = random.Random(seed)
    stamp = 10**9
    for _ in range(count):
        stamp += rng.choice((31_250_000, 0, -5_000_000))
        size = rng.choice((4, 12, 44, 300, 1_100, 40_000))
        yield rng.randrange(len(TOPICS)), max(stamp, 0), rng.randbytes(size)


def write(cls, path, storage, items):
    store = make_typestore()
    writer = cls(path, version=9, storage_plugin=storage)
    writer.open()
    writer.set_custom_data('time_base', 'sim')
    conns = [writer.add_connection(topic, msgtype,
                                   msgdef=message_definition(store, msgtype),
                                   rihs01=store.hash_rihs01(msgtype))
             for topic, msgtype in TOPICS]
    for k, stamp, data in items:
        writer.write(conns[k], stamp, data)
    writer.close()
    return path


@pytest.mark.parametrize('count', [0, 1, 3_000])
def test_lean_mcap_bag_is_byte_for_byte_the_bag_rosbags_writes(tmp_path, count):
    items = list(messages(count))
    ours = write(LeanWriter, tmp_path / 'ours' / 'bag', StoragePlugin.MCAP, items)
    theirs = write(Writer, tmp_path / 'theirs' / 'bag', StoragePlugin.MCAP, items)
    assert (ours / 'bag.mcap').read_bytes() == (theirs / 'bag.mcap').read_bytes()
    assert (ours / 'metadata.yaml').read_text() == (theirs / 'metadata.yaml').read_text()
    if count > 1_000:  # several chunks: the 1 MiB limit was crossed
        with open(ours / 'bag.mcap', 'rb') as handle:
            assert len(make_reader(handle).get_summary().chunk_indexes) > 2


def test_every_message_reads_back_as_written_with_rosbags_and_the_mcap_reader(tmp_path):
    items = list(messages(3_000, seed=2))
    bag = write(LeanWriter, tmp_path / 'bag', StoragePlugin.MCAP, items)
    expected = sorted(((TOPICS[k][0], stamp, data) for k, stamp, data in items),
                      key=lambda m: m[1])
    with Reader(bag) as reader:
        got = [(c.topic, stamp, bytes(data)) for c, stamp, data in reader.messages()]
    assert sorted(got, key=lambda m: m[1]) == expected
    assert sorted(got) == sorted(expected)
    with open(bag / 'bag.mcap', 'rb') as handle:
        mcap = [(channel.topic, message.log_time, message.data)
                for _, channel, message in make_reader(handle).iter_messages()]
    assert sorted(mcap) == sorted(expected)


def test_sqlite3_bags_stay_rosbags_own(tmp_path):
    items = list(messages(50))
    bag = write(LeanWriter, tmp_path / 'bag', StoragePlugin.SQLITE3, items)
    with Reader(bag) as reader:
        assert reader.message_count == 50
