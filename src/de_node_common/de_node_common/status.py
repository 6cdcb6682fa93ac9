"""
A node's counters of refused and repaired input, published as standard diagnostics.

Every second (at once on a level change) one ``diagnostic_msgs/DiagnosticStatus`` on
``/diagnostics``, named by the node's fully qualified name: ERROR when a fall-back counter rose,
WARN for another refusal, else OK; the message is the last reason (or the counters that rose);
every counter a key with a whole-number value. Every refusal is also one throttled log line.
"""

from __future__ import annotations

import time

from diagnostic_msgs.msg import DiagnosticArray
from diagnostic_msgs.msg import DiagnosticStatus
from diagnostic_msgs.msg import KeyValue
from rclpy.clock import Clock
from rclpy.clock import ClockType
from rclpy.node import Node

from de_node_common.qos import DIAGNOSTICS_QOS

DIAGNOSTICS_TOPIC = '/diagnostics'
# The key of the last refusal's reason ('counter: reason'), in every report once there is one:
# a reader that missed the report of the refusal itself (its subscription matched a moment
# late) still reads why. Not a whole number, so no counter reader takes it for a count.
LAST_REASON = 'last_reason'
OK, WARN, ERROR = DiagnosticStatus.OK, DiagnosticStatus.WARN, DiagnosticStatus.ERROR
# Counters whose rise means the loop fell back or lost data: ERROR.
ERROR_COUNTS = frozenset({'watchdog_trips', 'safe_blocks', 'lost_blocks', 'write_stopped',
                          'divergence', 'measurement_timeout', 'estimate_timeout'})
# Levels set with :meth:`NodeStatus.set` that are progress, not problems: their rise is OK
# (``stopped_blocks``: a bench's blocks at 0 V after a clean stop, de_hw_sim.bench_loop).
PROGRESS = frozenset({'blocks', 'stopped_blocks'})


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

    def _risen(self) -> set[str]:
        return {k for k, v in self.counts.items() if v > self._reported.get(k, 0)}

    def _current_level(self) -> bytes:
        return level_of(self._risen(), self._counted)

    def _message(self) -> str:
        """
        ``ok``, or why not: the last reason given since the last report, and each other
        problem counter that rose (a level set with :meth:`set`, such as ``watchdog_trips``).
        """
        if self.level == OK:
            return 'ok'
        parts = [self.last] if self._counted and self.last else []
        parts += [f'{k} rose to {self.counts[k]}'
                  for k in sorted(self._risen() - PROGRESS - self._counted)]
        return '; '.join(parts) or 'ok'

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
        """Publish the diagnostics now."""
        self._published_at = time.monotonic()
        self.level = self._current_level()
        name = self._node.get_fully_qualified_name()
        status = DiagnosticStatus(
            level=self.level, name=name, hardware_id=name, message=self._message(),
            values=[KeyValue(key=k, value=str(v)) for k, v in sorted(self.counts.items())]
            + ([KeyValue(key=LAST_REASON, value=self.last)] if self.last else []))
        array = DiagnosticArray(status=[status])
        array.header.stamp = self._node.get_clock().now().to_msg()
        self._diagnostics.publish(array)
        self._reported = dict(self.counts)
        self._counted.clear()
        self._dirty = False
