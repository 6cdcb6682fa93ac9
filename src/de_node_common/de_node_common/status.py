"""
A node's counters of refused and repaired input, published on ``~/status``.

There is no ``diagnostic_msgs`` in the PyPI Jazzy wheels used here, so the status is a
``std_msgs/String`` holding one JSON object (``{"node": ..., "counts": {...}, "last": ...}``),
published at most once per ``period`` of wall time when something changed, and readable
in-process (``counts``). Every refusal is also one (throttled) log line; the counters are what a
monitoring tool or a test reads without parsing logs.
"""

from __future__ import annotations

import json
import time

from rclpy.clock import Clock
from rclpy.clock import ClockType
from rclpy.node import Node
from std_msgs.msg import String

from de_node_common.qos import STATUS_QOS



class NodeStatus:
    """
    Counters by name, the last reason, and their publication on ``~/status``.

    :param node: the node that owns them.
    :param period: shortest wall time between two publications, s.
    """

    def __init__(self, node: Node, period: float = 1.0) -> None:
        self._node = node
        self._period = period
        self.counts: dict[str, int] = {}
        self.last = ''
        self._dirty = False
        self._published_at = -1e9
        self._pub = node.create_publisher(String, '~/status', STATUS_QOS)
        steady = Clock(clock_type=ClockType.STEADY_TIME)
        node.create_timer(period, self.maybe_publish, clock=steady)

    def count(self, name: str, reason: str = '') -> int:
        """Add one to ``name`` (and remember ``reason``); returns the new count."""
        self.counts[name] = self.counts.get(name, 0) + 1
        if reason:
            self.last = f'{name}: {reason}'
        self._dirty = True
        self.maybe_publish()
        return self.counts[name]

    def set(self, name: str, value: int) -> None:
        """Set ``name`` to ``value`` (a level, such as blocks so far); published with the next."""
        if self.counts.get(name) != value:
            self.counts[name] = value
            self._dirty = True

    def maybe_publish(self) -> None:
        """Publish if something changed and ``period`` has passed since the last time."""
        now = time.monotonic()
        if self._dirty and now - self._published_at >= self._period:
            self.publish()

    def publish(self) -> None:
        """Publish now."""
        self._published_at = time.monotonic()
        self._dirty = False
        self._pub.publish(String(data=json.dumps(
            {'node': self._node.get_fully_qualified_name(), 'counts': self.counts,
             'last': self.last}, sort_keys=True)))
