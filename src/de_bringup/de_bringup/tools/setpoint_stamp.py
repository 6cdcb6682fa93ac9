"""
When a setpoint sent by hand applies: its stamp in the receivers' time base (no rclpy here).

The estimates carry sim time in lockstep (``/clock``) and system time in real time;
:func:`time_base` decides which from what a tool hears (:class:`ClockProbe`, :class:`DataProbe`),
:func:`setpoint_stamp` gives the stamp for now, ``--at T`` or ``--in S``. Invariant: int32 seconds;
2^31 s and beyond are refused.
"""

from __future__ import annotations

import dataclasses
import math
import time

STAMP_MAX_S = 2**31 - 1  # the latest second a builtin_interfaces/Time holds (int32)
STAMP_MAX_NS = STAMP_MAX_S * 1_000_000_000 + 999_999_999
# s, how long a matched /clock publisher may stay silent before the rig is taken for a
# real-time one: a running lockstep bench publishes /clock every block (tube: 31.25 ms of sim
# time, run faster than real time), but a lockstep rig in a busy process stalled beyond
# 0.1 s, and a system-time stamp then never applies in sim time; a real-time bench, which
# never publishes on its /clock, is recognised by its data's stamps long before this.
CLOCK_SILENCE = 2.0
# ns, how near the system time a sample's stamp must be to say the rig runs in real time
# (a real-time bench stamps a block up to a block ahead, or behind by its lateness; sim time
# is 1.8e9 s away)
SYSTEM_TIME_SLACK_NS = 3600 * 1_000_000_000
# s after the subscribers matched before "no /clock publisher and no sample" means system
# time: a rig's publications (its /clock, its voltage) can reach a new process some of Fast
# DDS's 1 s discovery rounds after its subscriptions (over 2 s in a busy test process).
NOTHING_HEARD_WAIT = 4.0
SIM, SYSTEM = 'sim', 'system'
NO_PUBLISHER = 'no publisher'


@dataclasses.dataclass
class ClockProbe:
    """
    The time base from one ``/clock`` topic (:meth:`heard`, :meth:`publishers`): system time after
    ``silence`` s of a silent publisher.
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
        """``'sim'`` (heard), ``'system'`` (silent for ``silence``), ``NO_PUBLISHER`` or None."""
        if self.newest_ns is not None:
            return SIM
        if self._matched_since is None:
            return NO_PUBLISHER
        if now - self._matched_since >= self.silence:
            return SYSTEM
        return None


@dataclasses.dataclass
class DataProbe:
    """Whether the rig's samples are stamped in system time: a real-time bench or driver."""

    in_system_time: bool | None = None  # None: no block heard yet

    def heard(self, stamp_ns: int, system_ns: int) -> None:
        """A block stamped ``stamp_ns``, heard at system time ``system_ns``."""
        self.in_system_time = abs(stamp_ns - system_ns) <= SYSTEM_TIME_SLACK_NS


def setpoint_stamp(now_ns: int, at: float | None = None, after: float | None = None) -> int:
    """
    A stamp, ns: ``now_ns``, ``at`` s or ``now_ns`` + ``after`` s; ValueError outside 0..2^31 s.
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
    """A note when ``--at`` lies more than a second before now: it applies at once."""
    if now_ns - stamp_ns <= 1_000_000_000:
        return None
    return (f'--at {stamp_ns * 1e-9:g} s is {(now_ns - stamp_ns) * 1e-9:.6g} s before now '
            f'({base} time): it applies at once')


def time_base(probes: list[ClockProbe], now: float, data: DataProbe | None = None,
              since: float | None = None,
              silence: float = NOTHING_HEARD_WAIT) -> tuple[str | None, ClockProbe | None]:
    """
    The receivers' (time base, clock), (None, None) while undecided: system time when samples are
    stamped in it; sim time from the first ``/clock`` (``NS/clock`` first); system time after a
    publisher's silence or ``silence`` s after ``since``.
    """
    if data is not None and data.in_system_time:
        return SYSTEM, None
    states = []
    for probe in probes:
        state = probe.base(now)
        if state == SIM:
            return SIM, probe
        if state is None:
            return None, None
        states.append(state)
    if SYSTEM in states:
        return SYSTEM, None
    if since is not None and now - since >= silence:
        return SYSTEM, None
    return None, None
