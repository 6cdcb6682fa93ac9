"""
Real-time pacing of the bench: when blocks are due, which are late, and the watchdog's say.

Block ``b`` of an unpaced driver is due at ``wall_start + b T`` (``T`` the block period) and late
when simulated more than ``T`` after; a paced driver's block is late when judged more than ``T``
after its read returned. A late tick looks again for half a block (at least ``LOOK_AGAIN_MIN``).
"""

from __future__ import annotations

from de_hw_sim.watchdog import CommandWatchdog
from de_hw_sim.watchdog import LOOK_AGAIN

LOOK_AGAIN_MIN = 0.002  # s wall: the shortest second look of a late tick (watchdog.py)
LATE_TICK_MIN = 0.0005  # s wall: a tick later than this (and a tenth of a block) is late
LOOK_AGAIN_PERIOD = 0.0005  # s wall between two looks
CATCH_UP_MAX = 10  # blocks one tick simulates at most


class RealtimePacing:
    """The blocks' schedule (period T, s), the late ones, and the watchdog (timeout 0: 1.5 T)."""

    def __init__(self, period: float, command_timeout: float) -> None:
        self.period = period
        self.watchdog = CommandWatchdog(
            timeout=command_timeout or 1.5 * period, grace=max(0.5 * period, LOOK_AGAIN_MIN),
            late_after=max(0.1 * period, LATE_TICK_MIN))
        self.wall_start = 0.0  # monotonic s at which block 0 was due
        self.blocks_late = 0  # blocks simulated more than a block period after due

    def start(self, now: float) -> None:
        """Block 0 is due at ``now``; the commander is given the watchdog's timeout from now."""
        self.wall_start = now
        self.watchdog.start(now)

    def tick(self, now: float, block: int) -> tuple[str, int]:
        """The watchdog's verdict at ``now`` (next block ``block``) and the blocks due then."""
        lateness = now - (self.wall_start + block * self.period)
        verdict = self.watchdog.verdict(now, lateness)
        if verdict == LOOK_AGAIN:
            return verdict, 0
        return verdict, int((now - self.wall_start) / self.period) + 1 - block

    def count_late(self, now: float, block: int) -> None:
        """Count ``block``, simulated at ``now``, if it is more than a period after due."""
        if now - (self.wall_start + block * self.period) > self.period:
            self.blocks_late += 1

    def judge_read(self, now: float, read_at: float) -> str:
        """The watchdog's verdict on a paced driver's block that was read at ``read_at``."""
        return self.watchdog.verdict(now, lateness=now - read_at)

    def count_late_read(self, now: float, read_at: float) -> None:
        """Count a paced driver's block judged at ``now`` late if read a period before."""
        if now - read_at > self.period:
            self.blocks_late += 1
