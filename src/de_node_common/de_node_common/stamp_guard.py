"""
Judging each stamp of an input stream against the stream accepted so far (no rclpy here).

Accepted: the first, and one advancing by more than 0 and at most ``max_step``; refused
(only counted): further ahead, repeated or back; ``resync_count`` consistent refused stamps
in a row are a new time base. Integer ticks (ns, or samples). Notes: docs/TUBE.md.
"""

from __future__ import annotations

import dataclasses


class StampGuardError(ValueError):
    """A StampGuard setting out of range."""


@dataclasses.dataclass(frozen=True)
class StampVerdict:
    """The judgement of one stamp."""

    accepted: bool  # True: the stamp is the stream's new time (and ``step`` is valid).
    # advance over the stream's previous stamp, ticks (None: the first stamp); for a
    # resynchronisation the advance over the refused stamp before it, i.e. the period in the new
    # time base.
    step: int | None
    reason: str = ''  # why it was refused, or for a resynchronisation what changed; '' else.
    resynced: bool = False  # True: accepted as a new time base.
    # refused stamps in a row that are consistent with each other, this one included (0 when
    # accepted).
    run: int = 0


class StampGuard:
    """
    The accepted time of one input stream (ticks; ``max_step`` > 0, ``resync_count`` >= 2).

    Reasons are written in ``unit`` at ``ticks_per_unit`` (1e9 for ns stamps in s).
    """

    def __init__(self, max_step: int, resync_count: int = 3, *, unit: str = 's',
                 ticks_per_unit: float = 1e9) -> None:
        if not int(max_step) > 0:
            msg = f'StampGuard max_step must be > 0 ticks, got {max_step!r}'
            raise StampGuardError(msg)
        if not int(resync_count) >= 2:
            msg = f'StampGuard resync_count must be >= 2, got {resync_count!r}'
            raise StampGuardError(msg)
        if not ticks_per_unit > 0.0:
            msg = f'StampGuard ticks_per_unit must be > 0, got {ticks_per_unit!r}'
            raise StampGuardError(msg)
        self.max_step = int(max_step)
        self.resync_count = int(resync_count)
        self._unit = unit
        self._per_unit = float(ticks_per_unit)
        self.accepted = 0
        self.refused = 0
        self.resyncs = 0
        self.reset()

    def reset(self) -> None:
        """Forget the stream: the next stamp is accepted as a first one (counts are kept)."""
        self.last: int | None = None  # the newest accepted stamp, ticks
        self._run_last: int | None = None  # the newest refused stamp of the current run
        self._run = 0  # consistent refused stamps in a row

    def _fmt(self, ticks: int) -> str:
        return f'{ticks / self._per_unit:.6g} {self._unit}'

    def _advances(self, stamp: int, previous: int) -> bool:
        return 0 < stamp - previous <= self.max_step

    def judge(self, stamp: int) -> StampVerdict:
        """The verdict on ``stamp``, ticks, without recording it (see :meth:`commit`)."""
        stamp = int(stamp)
        if self.last is None:
            return StampVerdict(True, None)
        step = stamp - self.last
        if 0 < step <= self.max_step:
            return StampVerdict(True, step)
        consistent = self._run > 0 and self._advances(stamp, self._run_last)
        run = self._run + 1 if consistent else 1
        if run >= self.resync_count:
            reason = (f'time base changed by {self._fmt(step)}: {run} stamps in a row '
                      f'consistent with each other, resynchronised at {self._fmt(stamp)}')
            return StampVerdict(True, stamp - self._run_last, reason, resynced=True)
        if step > 0:
            why = (f'{self._fmt(step)} ahead of the last accepted {self._fmt(self.last)} '
                   f'(at most {self._fmt(self.max_step)})')
        elif step == 0:
            why = f'repeats the last accepted {self._fmt(self.last)}'
        else:
            why = f'{self._fmt(-step)} behind the last accepted {self._fmt(self.last)}'
        return StampVerdict(False, None, f'stamp {self._fmt(stamp)} {why}', run=run)

    def commit(self, stamp: int, verdict: StampVerdict) -> StampVerdict:
        """Record ``stamp`` as ``verdict`` (from :meth:`judge` of that stamp) says; returns it."""
        stamp = int(stamp)
        if verdict.accepted:
            self.last = stamp
            self._run_last, self._run = None, 0
            self.accepted += 1
            self.resyncs += verdict.resynced
        else:
            self._run_last, self._run = stamp, verdict.run
            self.refused += 1
        return verdict

    def check(self, stamp: int) -> StampVerdict:
        """Judge ``stamp``, ticks, and record it: the usual one-stream call."""
        return self.commit(stamp, self.judge(stamp))


UINT64_MAX = 2**64 - 1  # the largest stream index a message can carry (uint64 first_index)


@dataclasses.dataclass(frozen=True)
class BlockVerdict:
    """The judgement of one block's end by a :class:`BlockGuard`."""

    accepted: bool  # True: both the stamp and the last index are accepted.
    # (``'stamp'`` or ``'index'``, reason) of each guard that refused.
    refusals: tuple[tuple[str, str], ...] = ()
    resync: str = ''  # what changed when either guard took a new time base ('' else).
    # True: the index guard took a new base (the stream's indices jumped; a windowing or a charge
    # integral over the old ones no longer applies).
    index_resynced: bool = False


class BlockGuard:
    """
    A block stream's time: each block's end judged by its stamp (ns) and its last index.

    Two :class:`StampGuard` s (``max_step`` s, and x ``sample_rate`` samples), both must accept;
    only a refusing one records it; a last index beyond ``UINT64_MAX`` enters neither.
    """

    def __init__(self, max_step: float, resync_count: int, sample_rate: float) -> None:
        if not (sample_rate > 0.0 and max_step > 0.0):
            msg = (f'BlockGuard max_step and sample_rate must be > 0, got {max_step!r} s and '
                   f'{sample_rate!r} Hz')
            raise StampGuardError(msg)
        self.stamps = StampGuard(round(max_step * 1e9), resync_count)
        self.indices = StampGuard(max(1, round(max_step * sample_rate)), resync_count,
                                  unit='samples', ticks_per_unit=1.0)

    def check(self, stamp_ns: int, last_index: int) -> BlockVerdict:
        """Judge and record a block's end: its last sample's stamp (ns) and stream index."""
        last_index = int(last_index)
        if not 0 <= last_index <= UINT64_MAX:
            return BlockVerdict(False, (('index', (
                f'last index {last_index} lies outside the uint64 stream index range '
                f'0 .. 2^64 - 1')),))
        by_stamp, by_index = self.stamps.judge(stamp_ns), self.indices.judge(last_index)
        if by_stamp.accepted and by_index.accepted:
            self.stamps.commit(stamp_ns, by_stamp)
            self.indices.commit(last_index, by_index)
            # one reason for both guards: a restarted bench resynchronises both at once
            resync = next((v.reason for v in (by_stamp, by_index) if v.resynced), '')
            return BlockVerdict(True, resync=resync, index_resynced=by_index.resynced)
        refusals = []
        for name, guard, value, verdict in (('stamp', self.stamps, stamp_ns, by_stamp),
                                            ('index', self.indices, last_index, by_index)):
            if not verdict.accepted:
                guard.commit(value, verdict)
                refusals.append((name, verdict.reason))
        return BlockVerdict(False, tuple(refusals))
