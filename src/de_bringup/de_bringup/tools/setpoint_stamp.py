"""
When a setpoint sent by hand applies: its stamp in the receivers' time base (no rclpy here).

A controller applies the newest setpoint whose stamp is not later than the estimate it
answers, and an estimate carries the time of its samples: sim time in lockstep, where the
bench publishes ``/clock`` once per block, and system time in real time, where nothing is
published on ``/clock`` (a real-time bench keeps a silent ``/clock`` publisher). "Now" is
therefore the newest ``/clock`` heard or, when none is heard, the system time.
:class:`ClockProbe` decides which from what a tool hears of ``/clock`` while it waits for its
subscribers; :func:`setpoint_stamp` gives the stamp for now, for ``--at T`` (an absolute time
in that base) or for ``--in S`` (S after now).

A stamp of 0 is how setpoints used to say "from the next estimate on": it still applies at
once, but a real-time bag then shows it 1.8e9 s before the data. A stamp holds int32 seconds:
2^31 s and beyond would wrap to a negative stamp, which applies at once, so they are refused.
"""

from __future__ import annotations

import dataclasses
import math
import time

STAMP_MAX_S = 2**31 - 1  # the latest second a builtin_interfaces/Time holds (int32)
STAMP_MAX_NS = STAMP_MAX_S * 1_000_000_000 + 999_999_999
# s, how long a matched /clock publisher may stay silent before the rig is taken for a
# real-time one: a running lockstep bench publishes /clock every block (tube: 31.25 ms of sim
# time, run faster than real time), so it is heard within a few ms of matching; a real-time
# bench never publishes on its /clock.
CLOCK_SILENCE = 0.1
SIM, SYSTEM = 'sim', 'system'


@dataclasses.dataclass
class ClockProbe:
    """
    The receivers' time base, from what is heard on ``/clock``.

    Feed it with :meth:`heard` (every ``/clock`` message) and :meth:`publishers` (how many
    ``/clock`` publishers are matched, at each look); :meth:`base` says ``'sim'`` once a
    ``/clock`` was heard, ``'system'`` when no publisher is matched or one has been silent
    for ``silence`` s, and None while it cannot tell yet.

    :param silence: s a matched publisher may stay silent before the base is system time.
    """

    silence: float = CLOCK_SILENCE
    newest_ns: int | None = None  # the newest /clock heard, ns
    _matched_since: float | None = None  # monotonic s when a publisher was first matched

    def heard(self, clock_ns: int) -> None:
        """A ``/clock`` message with time ``clock_ns``."""
        self.newest_ns = clock_ns if self.newest_ns is None else max(self.newest_ns, clock_ns)

    def publishers(self, count: int, now: float) -> None:
        """``count`` ``/clock`` publishers are matched at monotonic time ``now`` (s)."""
        if count > 0 and self._matched_since is None:
            self._matched_since = now

    def base(self, now: float) -> str | None:
        """``'sim'``, ``'system'``, or None: listen on (until ``silence`` has passed)."""
        if self.newest_ns is not None:
            return SIM
        if self._matched_since is None or now - self._matched_since >= self.silence:
            return SYSTEM
        return None


def setpoint_stamp(now_ns: int, at: float | None = None, after: float | None = None) -> int:
    """
    The stamp of a setpoint, ns in the receivers' time base.

    :param now_ns: now in that base: the newest ``/clock``, or the system time.
    :param at: ``--at``: the absolute time from which it applies, s (None: not given).
    :param after: ``--in``: s after now from which it applies (None: not given).
    :raises ValueError: the stamp is not a time a ROS stamp holds (before 0, from 2^31 s on).
    """
    if at is not None:
        stamp = round(at * 1e9)
    elif after is not None:
        stamp = now_ns + round(after * 1e9)
    else:
        stamp = now_ns
    if not 0 <= stamp <= STAMP_MAX_NS:
        raise ValueError(f'the stamp {stamp * 1e-9:.9g} s is not a time of 0 .. {STAMP_MAX_S} s '
                         "(a stamp's int32 seconds)")
    return stamp


def check_times(at: float | None, after: float | None) -> str | None:
    """Why ``--at`` / ``--in`` cannot be a stamp whatever the base, or None."""
    if at is not None and not (math.isfinite(at) and 0.0 <= at <= STAMP_MAX_S):
        return (f"--at must be a time of 0 .. {STAMP_MAX_S} s (a stamp's int32 seconds), "
                f'got {at:g}')
    if after is not None and not (math.isfinite(after) and 0.0 <= after <= STAMP_MAX_S):
        return f'--in must be 0 .. {STAMP_MAX_S} s after now, got {after:g}'
    return None


def describe(stamp_ns: int, base: str) -> str:
    """``12.345 s sim time`` or ``1798179079.123 s system time (06:31:19.123)``."""
    seconds = f'{stamp_ns // 1_000_000_000}.{stamp_ns % 1_000_000_000 // 1_000_000:03d} s'
    if base == SIM:
        return f'{seconds} sim time'
    wall = time.strftime('%H:%M:%S', time.localtime(stamp_ns // 1_000_000_000))
    return f'{seconds} system time ({wall}.{stamp_ns % 1_000_000_000 // 1_000_000:03d})'


def past_note(stamp_ns: int, now_ns: int, base: str) -> str | None:
    """
    A note when ``--at`` lies more than a second before now: it applies at once (a sim time
    given to a real-time rig is 1.8e9 s in the past).
    """
    if now_ns - stamp_ns <= 1_000_000_000:
        return None
    return (f'--at {stamp_ns * 1e-9:g} s is {(now_ns - stamp_ns) * 1e-9:.6g} s before now '
            f'({base} time): it applies at once')


def time_base(probes: list[ClockProbe], now: float) -> tuple[str | None, ClockProbe | None]:
    """
    The base over several ``/clock`` topics (a rig's own ``NS/clock`` first, then ``/clock``):
    sim time from the first one heard; system time when every one says so; else (None, None).
    """
    for probe in probes:
        if probe.newest_ns is not None:
            return SIM, probe
    if all(probe.base(now) == SYSTEM for probe in probes):
        return SYSTEM, None
    return None, None
