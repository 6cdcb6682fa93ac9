"""
What a bag keeps of its topics besides the messages, as rosbag2 (Jazzy, metadata version 9)
keeps it: the publishers' offered QoS in ``metadata.yaml`` and in the MCAP channel metadata,
and the message definitions with their comments (the units); ROS 1 bags are named as such.

The MCAP files are read back with the ``mcap`` library, not with rosbags that wrote them.
"""

from pathlib import Path
import sqlite3

from mcap.reader import make_reader
import pytest
from rclpy.serialization import serialize_message
import yaml

from de_bringup.analysis.series import read_series
from de_rosbag.writer import BagWriter
from de_rosbag.opening import closing_bag
from de_rosbag.typestore import make_typestore
from de_interfaces.msg import SampleBlock
from de_interfaces.msg import Setpoint
from support.processes import de_bag

SAMPLE_BLOCK = 'de_interfaces/msg/SampleBlock'
SETPOINT = 'de_interfaces/msg/Setpoint'
INFINITE = {'sec': 9223372036, 'nsec': 854775807}  # RMW_DURATION_INFINITE as rosbag2 writes it
# What rosbag2 on Jazzy writes for a reliable, transient-local publisher found by discovery
# (DDS discovery carries no history and depth: rmw reports them unknown and 0).
ROSBAG2_TRANSIENT_LOCAL = {
    'history': 'unknown', 'depth': 0, 'reliability': 'reliable',
    'durability': 'transient_local', 'deadline': INFINITE, 'lifespan': INFINITE,
    'liveliness': 'automatic', 'liveliness_lease_duration': INFINITE,
    'avoid_ros_namespace_conventions': False}


class DiscoveredProfile:
    """The attributes of an rclpy QoSProfile as ``get_publishers_info_by_topic`` gives them."""

    class _Duration:
        nanoseconds = 9223372036854775807  # rclpy's Infinite

    history, depth, reliability, durability, liveliness = 3, 0, 1, 1, 1
    deadline = lifespan = liveliness_lease_duration = _Duration()
    avoid_ros_namespace_conventions = False


def metadata_topics(bag):
    info = yaml.safe_load((bag / 'metadata.yaml').read_text())['rosbag2_bagfile_information']
    assert info['version'] == 9
    return {t['topic_metadata']['name']: t['topic_metadata']
            for t in info['topics_with_message_count']}


def mcap_channels(path):
    with open(path, 'rb') as handle:
        summary = make_reader(handle).get_summary()
    return ({c.topic: c for c in summary.channels.values()},
            {s.name: s for s in summary.schemas.values()})


def write_setpoints(bag, storage, segment_duration=0.0):
    from de_rosbag.qos import offered_qos

    writer = BagWriter(bag, storage, make_typestore(), segment_duration)
    writer.add_topic('/setpoint', SETPOINT)
    writer.add_topic('/voltage', SAMPLE_BLOCK)
    # learned from the graph once a publisher is there: before the topic's first message
    writer.set_offered_qos('/setpoint', [offered_qos(DiscoveredProfile())])
    for k in range(3):
        assert writer.write('/setpoint', k * 1_000_000_000,
                            serialize_message(Setpoint(quantity=2, value=100.0 * k)))
    writer.close()


@pytest.mark.parametrize('storage', ['mcap', 'sqlite3'])
def test_offered_qos_is_recorded_as_rosbag2_records_it(tmp_path, storage):
    bag = tmp_path / 'bag'
    write_setpoints(bag, storage)
    topics = metadata_topics(bag)
    assert topics['/setpoint']['offered_qos_profiles'] == [ROSBAG2_TRANSIENT_LOCAL]
    # a topic without a publisher (no message) is listed, with no profile, as rosbag2 does
    assert topics['/voltage']['offered_qos_profiles'] == []
    if storage == 'mcap':
        channels, _ = mcap_channels(bag / 'bag.mcap')
        stored = channels['/setpoint'].metadata['offered_qos_profiles']
    else:
        with sqlite3.connect(bag / 'bag.db3') as conn:
            stored = dict(conn.execute('SELECT name, offered_qos_profiles FROM topics'))[
                '/setpoint']
    # the storage file holds it as a YAML string (the MCAP ros2 profile's user_data)
    assert isinstance(stored, str)
    assert yaml.safe_load(stored) == [ROSBAG2_TRANSIENT_LOCAL]
    with closing_bag(bag) as reader:
        conn = next(c for c in reader.connections if c.topic == '/setpoint')
        (qos,) = conn.ext.offered_qos_profiles
        assert (qos.reliability.name, qos.durability.name) == ('RELIABLE', 'TRANSIENT_LOCAL')


def test_every_segment_of_a_split_bag_keeps_the_offered_qos(tmp_path):
    bag = tmp_path / 'bag'
    write_setpoints(bag, 'mcap', segment_duration=1.0)
    assert metadata_topics(bag)['/setpoint']['offered_qos_profiles'] == [
        ROSBAG2_TRANSIENT_LOCAL]
    files = sorted(bag.glob('*.mcap'))
    assert len(files) == 3
    for path in files:
        channels, _ = mcap_channels(path)
        assert yaml.safe_load(channels['/setpoint'].metadata['offered_qos_profiles']) == [
            ROSBAG2_TRANSIENT_LOCAL]


def test_qos_learned_after_the_first_message_is_refused(tmp_path):
    from de_rosbag.typestore import BagError
    from de_rosbag.qos import offered_qos

    writer = BagWriter(tmp_path / 'bag', 'mcap', make_typestore())
    writer.add_topic('/setpoint', SETPOINT)
    assert writer.write('/setpoint', 0, serialize_message(Setpoint()))
    with pytest.raises(BagError, match='/setpoint.*already written'):
        writer.set_offered_qos('/setpoint', [offered_qos(DiscoveredProfile())])
    writer.close()


def test_replay_qos_follows_rosbag2s_choice():
    from rosbags.interfaces import QosHistory

    from de_rosbag.qos import offered_qos
    from de_rosbag.qos import replay_qos

    recorded = offered_qos(DiscoveredProfile())
    same = replay_qos([recorded, recorded], default_depth=1000)
    assert (same.reliability.name, same.durability.name) == ('RELIABLE', 'TRANSIENT_LOCAL')
    # history and depth are not discovered: the player's own (keep last, default_depth)
    assert (same.history, same.depth) == (QosHistory.KEEP_LAST, 1000)
    volatile = recorded._replace(durability=type(recorded.durability)['VOLATILE'])
    assert replay_qos([recorded, volatile], default_depth=1000) is None  # mixed: default
    assert replay_qos([], default_depth=1000) is None
    kept = recorded._replace(history=QosHistory.KEEP_LAST, depth=7)
    assert replay_qos([kept], default_depth=1000).depth == 7


@pytest.mark.parametrize('storage', ['mcap', 'sqlite3'])
def test_message_definitions_keep_their_comments(tmp_path, storage):
    bag = tmp_path / 'bag'
    writer = BagWriter(bag, storage, make_typestore())
    writer.add_topic('/voltage', SAMPLE_BLOCK)
    assert writer.write('/voltage', 5, serialize_message(
        SampleBlock(first_index=3, sample_rate=1024.0, data=[1.0, 2.0])))
    writer.close()
    if storage == 'mcap':
        _, schemas = mcap_channels(bag / 'bag.mcap')
        assert schemas[SAMPLE_BLOCK].encoding == 'ros2msg'
        text = schemas[SAMPLE_BLOCK].data.decode()
    else:
        with sqlite3.connect(bag / 'bag.db3') as conn:
            text = dict(conn.execute('SELECT topic_type, encoded_message_definition '
                                     'FROM message_definitions'))[SAMPLE_BLOCK]
    source = Path(__file__).resolve().parents[2] / 'de_interfaces' / 'msg' / 'SampleBlock.msg'
    top, *deps = text.split('=' * 80 + '\n')
    # the .msg file as written (units in the comments), then each dependency, as rosbag2 does
    assert top.rstrip('\n') == source.read_text().rstrip('\n')
    assert 'float64 sample_rate         # Hz' in top
    assert [d.split('\n', 1)[0] for d in deps] == ['MSG: std_msgs/Header',
                                                   'MSG: builtin_interfaces/Time']
    assert '# Two-integer timestamp' in deps[0]
    # and readers parse it to the same type (rosbags checks its hash when it opens the bag)
    series = read_series(bag, 'voltage', ['index', 'data'])
    assert list(series['index']) == [3, 4] and list(series['data']) == [1.0, 2.0]


def ros1_bag(path):
    from rosbags.rosbag1 import Writer
    from rosbags.typesys import get_typestore
    from rosbags.typesys import Stores

    store = get_typestore(Stores.ROS1_NOETIC)
    msgtype = 'std_msgs/msg/Float64'
    with Writer(path) as writer:
        conn = writer.add_connection('/load', msgtype, typestore=store)
        writer.write(conn, 42, store.serialize_ros1(store.types[msgtype](data=1.5), msgtype))


@pytest.mark.parametrize('given', ['file', 'folder'])
def test_a_ros1_bag_is_named_as_one(tmp_path, given):
    ros1_bag(tmp_path / 'run.bag')
    target = tmp_path / 'run.bag' if given == 'file' else tmp_path
    for command in ('info', 'csv', 'recover', 'play'):
        out = de_bag(command, target, *(['load', 'data'] if command == 'csv' else []))
        assert out.returncode == 1
        line = out.stderr.strip()
        assert len(line.splitlines()) == 1, line
        assert 'ROS 1 bag' in line and 'rosbags-convert' in line, line
        # not a killed recording, and nothing to recover
        assert 'killed' not in line and 'recover' not in line and 'closed' not in line, line
