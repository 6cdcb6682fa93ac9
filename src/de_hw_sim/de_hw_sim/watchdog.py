"""
The real-time command watchdog: the safe command when the commander falls silent (no ROS here).

A bench in real time applies the newest command block after block. When no command has been
heard for ``timeout`` seconds of wall time the watchdog trips: the bench commands the safe
output (0 V) until the next command arrives, which releases it. The time that counts is the
controller's silence, not the bench's own scheduling: a bench whose process or executor was
itself held up (another program starting on the host, a recorder writing a chunk in the same
executor) may not yet have read the commands that arrived meanwhile. So when the bench's tick
comes late and the watchdog would trip, it first looks again, for at most ``grace`` seconds,
after the other callbacks and the middleware's threads had their turn (:meth:`verdict` says
``'look_again'``); no block is simulated while it looks, so the blocks that follow a trip are the
same blocks, by the bench's sample clock, as without the second look. A bench that was on time
trips at once.
"""

from __future__ import annotations

import dataclasses
import math

LOOK_AGAIN = 'look_again'
TRIP = 'trip'
HOLD = 'hold'  # the last command holds (commands are coming, or the watchdog is tripped already)


@dataclasses.dataclass
class CommandWatchdog:
    """
    Silence timing of the commander, in wall time (``time.monotonic()``, s).

    :param timeout: silence after which the safe command applies, s (> 0).
    :param grace: the longest a late bench looks again before tripping, s (>= 0).
    :param late_after: how late a tick must be for the second look, s (>= 0).
    """

    timeout: float
    grace: float = 0.0
    late_after: float = 0.0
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
        What the tick at ``now`` does before it simulates the blocks that are due.

        :param lateness: how long after its due time the tick runs, s.
        :returns: ``'trip'`` (apply the safe command from this block on, one trip counted),
            ``'look_again'`` (simulate nothing yet; read the commands that wait and call again
            shortly) or ``'hold'``.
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
