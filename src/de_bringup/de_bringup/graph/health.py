"""
The real-time health of a run (no rclpy here): the bench's counters on ``/diagnostics`` over the
run and the blocks missing from ``voltage``; a count no one reported is unknown.

The loop fell back (:attr:`RealtimeHealth.fell_back`, exit :data:`EXIT_FALLBACK`) when the watchdog
tripped, a block went out at the safe command or a block was lost; late blocks alone are not a
fallback (docs/RUNNING.md, "Real-time health").
"""

from __future__ import annotations

import dataclasses
import math

# de_run's exit status for a real-time run whose loop fell back to the safe command.
EXIT_FALLBACK = 3

# The bench's counters the health line names (the rest are listed when non-zero).
BLOCKS, LATE, TRIPS, SAFE = 'blocks', 'blocks_late', 'watchdog_trips', 'safe_blocks'
LOST = 'lost_blocks'  # blocks the bench's own source (a paced driver) failed to deliver
NAMED = (BLOCKS, LATE, TRIPS, SAFE, LOST)


def parse_counters(values) -> dict[str, int]:
    """
    The counters of one ``diagnostic_msgs/DiagnosticStatus``: its ``values`` (``key``, ``value``
    strings) whose value is a whole number >= 0 in decimal digits. Any other value is not a count
    (a driver's temperature ``41.5``, a state ``armed``, a negative offset): left out, so that it
    is neither added up over the run nor judged a fall-back.
    """
    counts = {}
    for pair in values:
        text = str(pair.value).strip()
        if text.isascii() and text.isdigit():
            counts[str(pair.key)] = int(text)
    return counts


def counts_during(before: dict[str, int] | None, after: dict[str, int] | None
                  ) -> dict[str, int] | None:
    """``after`` less ``before`` (None: zero), a counter that went down counted from zero."""
    if after is None:
        return None
    before = before or {}
    return {name: value - before.get(name, 0) if value >= before.get(name, 0) else value
            for name, value in after.items()}


class BlockGaps:
    """
    Blocks missing from a block stream, by ``first_index``: a gap is rounded up to whole blocks of
    the previous size; a block starting before the previous end is a new start.
    """

    def __init__(self) -> None:
        self.received = 0
        self.lost = 0
        self.lost_samples = 0
        self.restarts = 0
        self._next: int | None = None

    def see(self, first_index: int, samples: int) -> None:
        """One block of ``samples`` samples from ``first_index`` arrived."""
        if samples <= 0:
            return
        if self._next is not None:
            if first_index > self._next:
                missing = first_index - self._next
                self.lost_samples += missing
                self.lost += -(-missing // self._size)
            elif first_index < self._next:
                self.restarts += 1
        self.received += 1
        self._next = first_index + samples
        self._size = samples

    @classmethod
    def total(cls, streams) -> BlockGaps:
        """The counts of several streams as one (one per rig)."""
        out = cls()
        for gaps in streams:
            out.received += gaps.received
            out.lost += gaps.lost
            out.lost_samples += gaps.lost_samples
            out.restarts += gaps.restarts
        return out

    def reset_counts(self) -> None:
        """Count from here on (the stream's position is kept, so the next block is judged)."""
        self.received = self.lost = self.lost_samples = self.restarts = 0


@dataclasses.dataclass(frozen=True)
class RealtimeHealth:
    """
    What a real-time run's loop did, in blocks; ``None``: no one reported it.

    ``blocks``: the bench's count, else received plus lost; ``late``: published more than one block
    period after due; ``watchdog_trips`` and ``safe_blocks``: the watchdog's; ``lost``: the larger
    of the runner's and the bench's count; ``real_time_factor``: bench time over wall time;
    ``other``: the bench's other non-zero counters.
    """

    blocks: int | None
    late: int | None
    watchdog_trips: int | None
    safe_blocks: int | None
    lost: int
    real_time_factor: float = math.nan
    other: dict = dataclasses.field(default_factory=dict)

    @property
    def fell_back(self) -> bool:
        """The loop fell back to the safe command or lost blocks (unknown counts as no)."""
        return bool(self.watchdog_trips) or bool(self.safe_blocks) or self.lost > 0

    @property
    def safe_fraction(self) -> float | None:
        """The share of the run's blocks output at the safe command (None: unknown)."""
        if self.safe_blocks is None or not self.blocks:
            return None
        return self.safe_blocks / self.blocks

    def reasons(self) -> list[str]:
        """Why the loop fell back, one phrase each (empty: it did not)."""
        out = []
        if self.watchdog_trips:
            out.append(f'{self.watchdog_trips} watchdog trip(s)')
        if self.safe_blocks:
            out.append(f'{self.safe_blocks} block(s) at the safe command')
        if self.lost:
            out.append(f'{self.lost} lost block(s)')
        return out

    def line(self) -> str:
        """``real-time health: N blocks, L late, W watchdog trip(s), ...`` (unknown said)."""
        def n(value) -> str:
            return 'unknown' if value is None else str(value)

        fraction = self.safe_fraction
        share = '' if fraction is None else f' ({100.0 * fraction:.3g} % of the time)'
        text = (f'real-time health: {n(self.blocks)} blocks, {n(self.late)} late, '
                f'{n(self.watchdog_trips)} watchdog trip(s), {n(self.safe_blocks)} block(s) '
                f'at the safe command{share}, {self.lost} lost block(s)')
        if self.other:
            text += '; ' + ', '.join(f'{value} {name}' for name, value in self.other.items())
        if all(v is None for v in (self.late, self.watchdog_trips, self.safe_blocks)):
            text += ' (the bench reported no status: its counts are unknown)'
        return text

    def as_dict(self) -> dict:
        """The numbers for ``result.json`` (unknown as null)."""
        fraction = self.safe_fraction
        return {'blocks': self.blocks, 'blocks_late': self.late,
                'watchdog_trips': self.watchdog_trips, 'safe_blocks': self.safe_blocks,
                'safe_fraction': fraction, 'lost_blocks': self.lost,
                'real_time_factor': self.real_time_factor
                if math.isfinite(self.real_time_factor) else None,
                'fell_back': self.fell_back, 'other': dict(self.other)}


def judge(bench_counts: dict[str, int] | None, gaps: BlockGaps,
          real_time_factor: float = math.nan) -> RealtimeHealth:
    """The health of a run from :func:`counts_during` and the runner's ``voltage`` gaps."""
    counts = bench_counts if bench_counts is not None else {}

    def reported(name: str) -> int | None:
        # A bench that counts its blocks counts the other three too (a counter it has not
        # started is zero); a status without ``blocks`` (a driver's own counters) says
        # nothing of them.
        if BLOCKS not in counts:
            return None
        return counts.get(name, 0)

    blocks = reported(BLOCKS)
    if blocks is None:
        blocks = gaps.received + gaps.lost
    other = {name: value for name, value in sorted(counts.items())
             if name not in NAMED and value}
    return RealtimeHealth(blocks=blocks, late=reported(LATE),
                          watchdog_trips=reported(TRIPS), safe_blocks=reported(SAFE),
                          lost=max(gaps.lost, counts.get(LOST, 0)),
                          real_time_factor=real_time_factor, other=other)
