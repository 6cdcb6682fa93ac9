"""
A node's counters of refused and repaired input, published as standard diagnostics.

Every second (at once on a level change) one ``diagnostic_msgs/DiagnosticStatus`` on
``/diagnostics`` (ERROR when a fall-back counter rose, WARN for another refusal, else OK; the last
reason; every counter), and the same counters as JSON on ``~/status`` (``{"node", "counts",
"last"}``). Every refusal is also one throttled log line.
"""

from __future__ import annotations

import json
import time

from diagnostic_msgs.msg import DiagnosticArray
from diagnostic_msgs.msg import DiagnosticStatus
from diagnostic_msgs.msg import KeyValue
from rclpy.clock import Clock
from rclpy.clock import ClockType
from rclpy.node import Node
from std_msgs.msg import String

from de_node_common.qos import DIAGNOSTICS_QOS
from de_node_common.qos import STATUS_QOS

DIAGNOSTICS_TOPIC = '/diagnostics'
OK, WARN, ERROR = DiagnosticStatus.OK, DiagnosticStatus.WARN, DiagnosticStatus.ERROR
# Counters whose rise means the loop fell back or lost data: ERROR.
ERROR_COUNTS = frozenset({'watchdog_trips', 'safe_blocks', 'lost_blocks', 'write_stopped',
                          'divergence', 'measurement_timeout', 'estimate_timeout'})
# Levels set with :meth:`NodeStatus.set` that are progress, not problems: their rise is OK.
PROGRESS = frozenset({'blocks'})


def level_of(risen: set[str], counted: set[str]) -> bytes:
    """
    The diagnostic level for the counters that rose since the last report: ERROR for a
    fall-back counter (:data:`ERROR_COUNTS`), WARN for any other refusal (``counted``: those
    :meth:`NodeStatus.count` added to) or problem level, OK for progress only.
    """
    if risen & ERROR_COUNTS:
        return ERROR
    return WARN if counted or (risen - PROGRESS) else OK


class NodeStatus:
    """Counters by name and the last reason, published at most once per ``period`` s per level."""

    def __init__(self, node: Node, period: float = 1.0) -> None:
        self._node = node
        self._period = period
        self.counts: dict[str, int] = {}
        self.last = ''
        self.level = OK
        self._dirty = False
        self._published_at = -1e9
        self._reported: dict[str, int] = {}
        self._counted: set[str] = set()
        self._pub = node.create_publisher(String, '~/status', STATUS_QOS)
        self._diagnostics = node.create_publisher(DiagnosticArray, DIAGNOSTICS_TOPIC,
                                                  DIAGNOSTICS_QOS)
        steady = Clock(clock_type=ClockType.STEADY_TIME)
        node.create_timer(period, self._on_timer, clock=steady)

    def count(self, name: str, reason: str = '') -> int:
        """Add one to ``name`` (and remember ``reason``); returns the new count."""
        self.counts[name] = self.counts.get(name, 0) + 1
        if reason:
            self.last = f'{name}: {reason}'
        self._counted.add(name)
        self._dirty = True
        self.maybe_publish()
        return self.counts[name]

    def set(self, name: str, value: int) -> None:
        """Set ``name`` to ``value`` (a level, such as blocks so far); published with the next."""
        if self.counts.get(name) != value:
            self.counts[name] = value
            self._dirty = True

    def _current_level(self) -> bytes:
        risen = {k for k, v in self.counts.items() if v > self._reported.get(k, 0)}
        return level_of(risen, self._counted)

    def _on_timer(self) -> None:
        # a tick can come a little early: half a period since the last publication will do
        # (with the full period, every other tick missed and the status came every 2 s)
        if time.monotonic() - self._published_at >= 0.5 * self._period:
            self.publish()

    def maybe_publish(self) -> None:
        """Publish if the level changed, or if something changed and ``period`` has passed."""
        now = time.monotonic()
        if self._current_level() != self.level or (
                self._dirty and now - self._published_at >= self._period):
            self.publish()

    def publish(self) -> None:
        """Publish now: the diagnostics, and ``~/status`` if something changed."""
        self._published_at = time.monotonic()
        self.level = self._current_level()
        name = self._node.get_fully_qualified_name()
        status = DiagnosticStatus(
            level=self.level, name=name, hardware_id=name,
            message=self.last if self.level != OK and self.last else 'ok',
            values=[KeyValue(key=k, value=str(v)) for k, v in sorted(self.counts.items())])
        array = DiagnosticArray(status=[status])
        array.header.stamp = self._node.get_clock().now().to_msg()
        self._diagnostics.publish(array)
        self._reported = dict(self.counts)
        self._counted.clear()
        if self._dirty:
            self._dirty = False
            self._pub.publish(String(data=json.dumps(
                {'node': name, 'counts': self.counts, 'last': self.last}, sort_keys=True)))
