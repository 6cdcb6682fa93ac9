"""
The end of a run: the composed controllers command the safe output before any node is
destroyed, and a real-time run's health is collected from the bench's last report on
``/diagnostics`` and the runner's count of lost blocks (docs/RUNNING.md, "The end of a run").
"""

from __future__ import annotations

import math
import time
from typing import Callable

from diagnostic_msgs.msg import DiagnosticArray

from de_bringup.graph.health import BLOCKS
from de_bringup.graph.health import BlockGaps
from de_bringup.graph.health import counts_during
from de_bringup.graph.health import judge
from de_bringup.graph.health import parse_counters
from de_bringup.graph.health import RealtimeHealth
from de_node_common.qos import DIAGNOSTICS_QOS
from de_node_common.status import DIAGNOSTICS_TOPIC

# Wall s to wait for the bench's next report: every node reports once a second, and a reader
# that joins late hears nothing before the next one (/diagnostics is not latched); a driver of
# a lab's may report less often, or its first report come after discovery. That and a margin.
STATUS_WAIT = 3.5
# Wall s spun after the safe commands so that they are sent before the nodes are destroyed.
SAFE_COMMAND_SPIN = 0.2


class BenchStatus:
    """
    The bench's latest counters and those at :meth:`mark_start`: from the ``DiagnosticStatus``
    on ``/diagnostics`` named by the bench node's fully qualified name ``bench``.
    """

    def __init__(self, node, bench: str) -> None:
        self.bench = bench
        self.latest: dict[str, int] | None = None
        self.received = 0
        self.at_start: dict[str, int] | None = None
        self._late_start = False
        self._node = node
        self._sub = node.create_subscription(DiagnosticArray, DIAGNOSTICS_TOPIC,
                                             self._on_array, DIAGNOSTICS_QOS)

    def _on_array(self, array: DiagnosticArray) -> None:
        for status in array.status:
            if status.name == self.bench:
                self._on_report(parse_counters(status.values))

    def _on_report(self, counts: dict[str, int]) -> None:
        self.received += 1
        if not counts:  # a report that counts nothing (a bench not started yet) is no count
            return
        self.latest = counts
        if self._late_start:  # the first report since the run started is its start
            self._late_start = False
            self.at_start = counts

    @property
    def published(self) -> bool:
        """The bench node publishes ``/diagnostics`` (as the graph shows it, matched or not)."""
        return any(f'{info.node_namespace.rstrip("/")}/{info.node_name}' == self.bench
                   for info in self._node.get_publishers_info_by_topic(DIAGNOSTICS_TOPIC))

    def mark_start(self, counted_before: bool = False) -> None:
        """
        The run starts: the counters so far belong to before it; ``counted_before`` (an external
        bench): with no report yet, the first to come is the start, not zero.
        """
        self.at_start = self.latest
        self._late_start = counted_before and self.latest is None

    def during(self) -> dict[str, int] | None:
        """The counters of the run (None: the bench reported none)."""
        return counts_during(self.at_start, self.latest)

    def covers(self, blocks: int) -> bool:
        """The latest report counts at least ``blocks`` blocks of the run."""
        counts = self.during()
        return counts is not None and counts.get(BLOCKS, -1) >= blocks

    def wait_fresh(self, spin: Callable[[], None], timeout: float = STATUS_WAIT) -> bool:
        """Spin until a report newer than this call arrives (True) or ``timeout``."""
        deadline = time.monotonic() + timeout
        while not self.published:  # a diagnostics writer discovered after the bench's topics
            if time.monotonic() > deadline:
                return False
            spin()
        wanted = self.received + 1  # nothing latched: the next report heard is a fresh one
        while self.received < wanted:
            if time.monotonic() > deadline:
                return False
            spin()
        return True


def collect_health(spin: Callable[[], None], status: BenchStatus | None,
                   gaps: Callable[[], BlockGaps], real_time_factor: float = math.nan, *,
                   runs_on: bool = False, wait: float = STATUS_WAIT) -> RealtimeHealth:
    """The run's health once it has ended, from the bench's reports over the run and ``gaps``."""
    if status is not None and status.published:
        if runs_on:
            status.wait_fresh(spin, wait)
        else:
            seen = gaps().received + gaps().lost
            deadline = time.monotonic() + wait
            while time.monotonic() < deadline and not status.covers(seen):
                counts = status.during()
                if counts is not None and BLOCKS not in counts:
                    break  # a driver's own report: it counts no blocks to wait for
                spin()
    return judge(status.during() if status is not None else None, gaps(), real_time_factor)


def command_safe_outputs(nodes, reason: str, spin: Callable[[], None],
                         log: Callable[[str], None]) -> int:
    """Ask each node with ``command_safe_output`` for it (a failure warned), spin; how many."""
    asked = 0
    for node in nodes:
        method = getattr(node, 'command_safe_output', None)
        if not callable(method):
            continue
        asked += 1
        try:
            method(reason)
        except Exception as err:  # noqa: BLE001 - one node's failure must not keep the rest on
            log(f'warning: {node.get_name()}: the safe command failed: {err}')
    if asked:
        end = time.monotonic() + SAFE_COMMAND_SPIN
        while time.monotonic() < end:
            spin()
    return asked
