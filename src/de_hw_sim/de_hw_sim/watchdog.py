"""
The real-time command watchdog: the safe command when the commander falls silent (no ROS here).

After ``timeout`` s of wall time without a command it trips (0 V until the next command). It
times the controller's silence, not the bench's lateness: a tick late by more than
``late_after`` looks again for up to ``grace`` s before it trips, simulating nothing meanwhile,
so the blocks after a trip are the same by the sample clock (docs/SAFETY.md, "Faults").
"""

from __future__ import annotations

import dataclasses
import math

LOOK_AGAIN = 'look_again'
TRIP = 'trip'
HOLD = 'hold'  # the last command holds (commands are coming, or the watchdog is tripped already)


@dataclasses.dataclass
class CommandWatchdog:
    """Silence timing of the commander, in wall time (``time.monotonic()``, s)."""

    timeout: float  # s of silence after which the safe command applies, > 0
    grace: float = 0.0  # s, the longest a late bench looks again before tripping, >= 0
    late_after: float = 0.0  # s, how late a tick must be for the second look, >= 0
    last_heard: float = 0.0
    tripped: bool = False
    trips: int = 0
    second_looks: int = 0  # trips avoided because a command was read during the second look
    _looking_since: float | None = None

    def __post_init__(self) -> None:
        for name in ('timeout', 'grace', 'late_after'):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0.0):
                msg = f'CommandWatchdog.{name} must be finite and >= 0 s, got {value}'
                raise ValueError(msg)
        if self.timeout == 0.0:
            msg = 'CommandWatchdog.timeout must be > 0 s'
            raise ValueError(msg)

    def start(self, now: float) -> None:
        """The run starts: the commander is given ``timeout`` from now."""
        self.last_heard = now
        self.tripped = False
        self._looking_since = None

    def heard(self, now: float) -> bool:
        """A command arrived at ``now``; True if it releases a tripped watchdog."""
        self.last_heard = now
        if self._looking_since is not None:
            self.second_looks += 1
            self._looking_since = None
        if self.tripped:
            self.tripped = False
            return True
        return False

    def silence(self, now: float) -> float:
        """Seconds since the last command."""
        return now - self.last_heard

    def verdict(self, now: float, lateness: float) -> str:
        """
        What a tick at ``now``, ``lateness`` s after its due time, does first: :data:`TRIP`
        (the safe command from this block on, counted), :data:`LOOK_AGAIN` (simulate nothing;
        read the waiting commands, call again shortly) or :data:`HOLD`.
        """
        if self.tripped or self.silence(now) <= self.timeout:
            self._looking_since = None
            return HOLD
        if self._looking_since is None and lateness > self.late_after and self.grace > 0.0:
            self._looking_since = now
            return LOOK_AGAIN
        if self._looking_since is not None and now - self._looking_since < self.grace:
            return LOOK_AGAIN
        self._looking_since = None
        self.tripped = True
        self.trips += 1
        return TRIP
