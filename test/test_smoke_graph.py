"""
The lockstep smoke scenario end to end: real nodes on the real middleware, a real bag.

Checks every block arrived once and in order and that the recorded current is the analytic
RC response to 1e-9, in one process (MCAP) and in one process per node (SQLite3, and once more
on the nodes' default DDS transport, shared memory); the MCAP bag is also opened with the
independent ``mcap`` + ``mcap-ros2-support`` reader.
"""

import json
import os

import numpy as np
import pytest

from de_bringup.scenarios.run import get_scenario
from de_bringup.scenarios.run import run_scenario

pytestmark = pytest.mark.ros


@pytest.mark.parametrize('storage, separate', [('mcap', False), ('sqlite3', True)])
def test_smoke_scenario_passes_its_checks(tmp_path, storage, separate):
    scenario = get_scenario('smoke')
    bag = tmp_path / 'smoke'
    result, document = run_scenario(scenario, bag=bag, storage=storage,
                                    separate_processes=separate, log=lambda _: None)
    assert not result.interrupted
    failed = {name: document['metrics'][name] for name, ok in document['checks'].items() if not ok}
    assert failed == {}
    assert document['metrics']['max_rel_current_error'] <= 1e-9
    assert document['metrics']['current_blocks'] == 64
    on_disk = json.loads((bag / 'result.json').read_text())
    assert on_disk['scenario'] == 'smoke' and set(on_disk) >= {'metrics', 'paper'}


@pytest.mark.skipif(os.environ.get('DE_TEST_SHM', '').lower() in ('1', 'true', 'yes'),
                    reason='DE_TEST_SHM: the session runs on shared memory')
def test_the_session_shares_no_memory_with_its_dds_peers(ros_context, namespace, spin_until):
    # Fast DDS names its segments fastrtps_* in /dev/shm; a participant on shared memory opens
    # a port segment there while it lives (root conftest.py: why the tests keep it off)
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.node import Node
    from std_msgs.msg import String

    before = set(os.listdir('/dev/shm'))
    node = Node('talker', context=ros_context, namespace=namespace)
    heard = []
    node.create_subscription(String, 'chatter', heard.append, 10)
    pub = node.create_publisher(String, 'chatter', 10)
    node.create_timer(0.01, lambda: pub.publish(String(data='x')))
    executor = SingleThreadedExecutor(context=ros_context)
    executor.add_node(node)
    try:
        assert spin_until(executor, lambda: len(heard) >= 5)
        opened = sorted(f for f in set(os.listdir('/dev/shm')) - before if 'fastrtps' in f)
    finally:
        executor.shutdown()
        node.destroy_node()
    assert opened == []


def test_smoke_scenario_passes_on_the_nodes_default_transport(tmp_path, monkeypatch):
    # The session runs DDS over loopback UDP (root conftest.py); a user's nodes run on their
    # default, LOCALHOST discovery with Fast DDS's shared memory: one run per node on that.
    monkeypatch.delenv('FASTRTPS_DEFAULT_PROFILES_FILE', raising=False)
    monkeypatch.setenv('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    result, document = run_scenario(get_scenario('smoke'), bag=tmp_path / 'smoke',
                                    separate_processes=True, log=lambda _: None)
    assert not result.interrupted
    assert all(document['checks'].values()), document['checks']
    assert document['metrics']['current_blocks'] == 64


def test_independent_mcap_reader_sees_the_same_samples(tmp_path):
    from mcap_ros2.reader import read_ros2_messages

    from de_bringup.analysis.series import read_series

    bag = tmp_path / 'smoke'
    run_scenario(get_scenario('smoke'), bag=bag, log=lambda _: None)
    mcap_file = next(bag.glob('*.mcap'))
    counts = {}
    samples = []
    for item in read_ros2_messages(str(mcap_file)):
        counts[item.channel.topic] = counts.get(item.channel.topic, 0) + 1
        if item.channel.topic == '/current':
            samples.extend(item.ros_msg.data)
    counts.pop('/diagnostics', None)  # the nodes' once-a-second reports: as many as wall s
    assert counts == {'/clock': 64, '/voltage': 64, '/current': 64, '/truth': 64, '/command': 64}
    ours = read_series(bag, 'current', ['data'])['data']
    np.testing.assert_array_equal(np.asarray(samples), ours)  # exact: float64 copies of a bag
