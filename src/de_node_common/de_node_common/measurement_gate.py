"""
The gate of an event-driven node's measurement stream: stamps and watchdog (no rclpy here).

Each measurement's stamp is judged (:class:`StampGuard`: a refused one changes nothing); the
watchdog expires once when no measurement was accepted for ``timeout`` s of steady time.
Which publisher may feed the stream is decided before the gate (:mod:`source_claim`).
"""

from __future__ import annotations

import dataclasses

from de_node_common.stamp_guard import StampGuard
from de_node_common.stamp_guard import StampVerdict


@dataclasses.dataclass(frozen=True)
class GateVerdict:
    """One measurement judged."""

    stamp: StampVerdict  # its verdict (accepted, step in ns, reason, resynced).
    resumed: bool = False  # True: the first accepted one after the watchdog fired.

    @property
    def accepted(self) -> bool:
        return self.stamp.accepted

    @property
    def refused(self) -> str:
        """Why the stamp was refused ('' accepted)."""
        return '' if self.stamp.accepted else self.stamp.reason

    @property
    def resync(self) -> str:
        """The stamp guard's new time base ('' none)."""
        return self.stamp.reason if self.stamp.resynced else ''


class MeasurementGate:
    """A stream's accepted time and watchdog (``timeout`` s of steady time; 0: never)."""

    def __init__(self, max_step_ns: int, resync_count: int, timeout: float) -> None:
        self.stamps = StampGuard(max_step_ns, resync_count)
        self.timeout = timeout
        self.last_arrival: int | None = None  # steady ns of the last accepted measurement
        self.last_index = 0  # of the last accepted measurement
        self.timed_out = False

    @property
    def last_stamp(self) -> int | None:
        """The stream's time: the last accepted stamp, ns (None before the first)."""
        return self.stamps.last

    def admit(self, stamp_ns: int, last_index: int, now_ns: int) -> GateVerdict:
        """Judge and record one measurement stamped ``stamp_ns`` arriving at steady ``now_ns``."""
        verdict = self.stamps.check(stamp_ns)
        if not verdict.accepted:
            return GateVerdict(verdict)
        self.last_arrival = now_ns
        self.last_index = last_index
        resumed, self.timed_out = self.timed_out, False
        return GateVerdict(verdict, resumed)

    def report(self, verdict: GateVerdict, what: str, last_index: int, kept: str, status,
               logger, throttle: float, resumes: str = 'control resumes') -> None:
        """
        Count (``stamp_refused``, ``stamp_resync``) and log a verdict on ``what``.

        ``resumes`` says how control starts again after the watchdog (the PI: from 0 V).
        """
        if verdict.refused:
            status.count('stamp_refused', f'index {last_index}: {verdict.refused}')
            logger.warning(f'{what} at index {last_index} refused ({self.stamps.refused} so far): '
                           f'{verdict.refused}; {kept}', throttle_duration_sec=throttle)
        if verdict.resync:
            status.count('stamp_resync', verdict.resync)
            logger.warning(f'{what} at index {last_index}: {verdict.resync}')
        if verdict.resumed:
            logger.info(f'{what}s are back: {resumes}')

    def expire(self, now_ns: int) -> bool:
        """True once when ``timeout`` has passed since the last accepted one (then timed out)."""
        if self.timeout <= 0.0 or self.last_arrival is None or self.timed_out:
            return False
        if now_ns - self.last_arrival > self.timeout * 1e9:
            self.timed_out = True
            return True
        return False
