"""A node's diagnostics: a refusal is WARN with its reason, a fall-back ERROR, then OK again."""

import time

import pytest

from de_node_common.status import ERROR
from de_node_common.status import level_of
from de_node_common.status import OK
from de_node_common.status import WARN

pytestmark = pytest.mark.ros


def test_levels_from_what_rose():
    assert level_of(set(), set()) == OK
    assert level_of({'blocks'}, set()) == OK  # progress only
    assert level_of({'blocks', 'blocks_late'}, set()) == WARN
    assert level_of({'setpoint_refused'}, {'setpoint_refused'}) == WARN
    assert level_of({'blocks', 'watchdog_trips'}, set()) == ERROR


def test_a_node_reports_on_diagnostics_and_recovers(ros_context):
    from diagnostic_msgs.msg import DiagnosticArray
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.node import Node

    from de_node_common.qos import DIAGNOSTICS_QOS
    from de_node_common.status import NodeStatus

    node = Node('watched', namespace='/act9', context=ros_context)
    reader = Node('reader', context=ros_context)
    seen = []
    reader.create_subscription(DiagnosticArray, '/diagnostics',
                               lambda m: seen.extend(m.status), DIAGNOSTICS_QOS)
    executor = SingleThreadedExecutor(context=ros_context)
    executor.add_node(node)
    executor.add_node(reader)
    status = NodeStatus(node, period=0.2)

    def wait_for(predicate, timeout=10.0):
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            executor.spin_once(timeout_sec=0.05)
            if predicate():
                return True
        return False

    try:
        assert wait_for(lambda: any(s.level == OK for s in seen)), 'no heartbeat'
        assert seen[-1].name == '/act9/watched' and seen[-1].message == 'ok'
        status.count('setpoint_refused', 'NaN value')
        assert wait_for(lambda: seen[-1].level == WARN)
        assert seen[-1].message == 'setpoint_refused: NaN value'
        assert {(v.key, v.value) for v in seen[-1].values} == {
            ('setpoint_refused', '1'), ('last_reason', 'setpoint_refused: NaN value')}
        assert wait_for(lambda: seen[-1].level == OK)  # nothing new in the next report
        # the reason stays in every report, for a reader that missed the refusal's own
        assert ('last_reason', 'setpoint_refused: NaN value') in {
            (v.key, v.value) for v in seen[-1].values}
        status.set('watchdog_trips', 1)
        status.maybe_publish()
        assert wait_for(lambda: seen[-1].level == ERROR)
        assert seen[-1].message == 'watchdog_trips rose to 1'  # no reason given: what rose
        # the diagnostics are the only report: no JSON topic of its own beside them
        assert not any(name.endswith('/status') for name, _ in node.get_topic_names_and_types())
    finally:
        executor.shutdown()
        node.destroy_node()
        reader.destroy_node()
