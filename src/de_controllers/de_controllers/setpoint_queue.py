"""
Setpoints with a time from which they apply, checked on arrival (no rclpy here).

The one in force at a time is the newest stamped not later than it (DESIGN.md). A setpoint
enters only with a supported quantity, a finite value in range and a stamp at most
``max_lead`` ahead; a refused one changes nothing (the reason is returned, ``rejected``).
"""

from __future__ import annotations

import bisect
import dataclasses
import math


@dataclasses.dataclass(frozen=True)
class Target:
    """A setpoint in force: what to track and its value."""

    quantity: int  # a ``de_interfaces/Setpoint`` quantity constant (0 DISPLACEMENT ... 4 ENERGY).
    value: float  # in the quantity's SI unit.
    stamp_ns: int  # time from which it applies, ns.


class SetpointQueue:
    """
    Pending and current setpoints (``ranges`` quantity -> (low, high), ``max_lead`` s); past
    ``max_pending`` the oldest future one is dropped.
    """

    def __init__(self, ranges: dict[int, tuple[float, float]], max_pending: int = 10_000,
                 max_lead: float = 3600.0) -> None:
        self.ranges = dict(ranges)
        self.max_pending = max_pending
        self.max_lead_ns = round(max_lead * 1e9)
        self._now_ns: int | None = None  # the newest stamp asked for in at(); None: none yet
        self.rejected = 0
        self._pending: list[tuple[int, int, Target]] = []  # (stamp, arrival no., target)
        self._arrivals = 0
        self.current: Target | None = None

    def push(self, quantity: int, value: float, stamp_ns: int) -> str | None:
        """Offer a setpoint; None when accepted, else why it was refused."""
        reason = self._check(quantity, value)
        if (reason is None and self._now_ns is not None
                and stamp_ns - self._now_ns > self.max_lead_ns):
            reason = (f'stamp {stamp_ns * 1e-9:.6g} s is more than {self.max_lead_ns * 1e-9:g} s '
                      f'ahead of the controller\'s time {self._now_ns * 1e-9:.6g} s')
        if reason is not None:
            self.rejected += 1
            return reason
        target = Target(int(quantity), float(value), int(stamp_ns))
        self._arrivals += 1
        bisect.insort(self._pending, (target.stamp_ns, self._arrivals, target))
        if len(self._pending) > self.max_pending:
            self._pending.pop()
            self.rejected += 1
            return f'more than {self.max_pending} future setpoints pending: the latest dropped'
        return None

    def _check(self, quantity: int, value: float) -> str | None:
        if quantity not in self.ranges:
            known = ', '.join(str(q) for q in sorted(self.ranges))
            return f'quantity {quantity} is not supported here (supported: {known})'
        if not math.isfinite(value):
            return f'value {value} is not finite'
        low, high = self.ranges[quantity]
        if not low <= value <= high:
            return f'value {value:g} is outside the accepted range [{low:g}, {high:g}]'
        return None

    def at(self, stamp_ns: int) -> Target | None:
        """The setpoint in force at ``stamp_ns`` (due ones consumed; time never runs back)."""
        self._now_ns = stamp_ns if self._now_ns is None else max(self._now_ns, stamp_ns)
        while self._pending and self._pending[0][0] <= stamp_ns:
            self.current = self._pending.pop(0)[2]
        return self.current

    @property
    def pending(self) -> int:
        """Number of future setpoints held."""
        return len(self._pending)
