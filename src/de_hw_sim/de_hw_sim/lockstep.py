"""
The bench's block clock: stream indices, sample times and the lockstep handshake (no ROS here).

Block ``b`` holds samples ``[b n, (b + 1) n)``, sample ``i`` at ``i / sample_rate``; in lockstep
block ``b + 1`` is simulated once the command answering block ``b`` (``last_index`` its last
sample) has arrived, or ``lockstep_timeout`` has passed (docs/CONTRACT.md).
"""

from __future__ import annotations

import dataclasses
import math

from de_hw_sim.checks import require_count
from de_hw_sim.checks import require_non_negative
from de_hw_sim.checks import require_positive


class LockstepError(ValueError):
    """The block clock was configured with a value it cannot take."""


@dataclasses.dataclass(frozen=True)
class BlockClockConfig:
    """Block timing of the bench."""

    sample_rate: float = 1024.0  # Hz, > 0
    block_size: int = 32  # samples per block, >= 1
    duration: float = 0.0  # s of sim time to run; 0 runs without end

    def __post_init__(self) -> None:
        owner = 'BlockClockConfig'
        require_positive(owner, 'sample_rate', self.sample_rate, 'Hz', error=LockstepError)
        require_count(owner, 'block_size', self.block_size, 1, error=LockstepError)
        require_non_negative(owner, 'duration', self.duration, 's (0: no end)',
                             error=LockstepError)

    @property
    def block_period(self) -> float:
        """Duration of one block, s."""
        return self.block_size / self.sample_rate

    @property
    def total_blocks(self) -> int | None:
        """Blocks in ``duration`` (rounded up), or None for an endless run."""
        if self.duration == 0.0:
            return None
        return max(1, math.ceil(self.duration * self.sample_rate / self.block_size - 1e-9))


class BlockClock:
    """Counts blocks and says which command index answers the block just published."""

    def __init__(self, config: BlockClockConfig) -> None:
        self.config = config
        self.block = 0  # the next block to simulate

    @property
    def first_index(self) -> int:
        """Stream index of the first sample of the next block."""
        return self.block * self.config.block_size

    @property
    def finished(self) -> bool:
        """True once ``duration`` has been simulated."""
        total = self.config.total_blocks
        return total is not None and self.block >= total

    def time_of(self, index: int) -> float:
        """Sample time of stream index ``index``, s."""
        return index / self.config.sample_rate

    def advance(self) -> tuple[int, int]:
        """Take the next block: its (first_index, last_index)."""
        first = self.first_index
        self.block += 1
        return first, first + self.config.block_size - 1

    def answers(self, last_index: int) -> bool:
        """True if a command computed from ``last_index`` answers the block just taken."""
        return self.block > 0 and last_index == self.first_index - 1


class BlockTiming:
    """
    A bench's wall times (``time.monotonic()``, s) by a block's ``last_index``, recorded only
    when set (``BenchNode.timing``): ``started`` simulating, ``published`` (just before its
    blocks went out), ``answered`` (its first ``command`` arrived).
    """

    def __init__(self) -> None:
        self.started: dict[int, float] = {}
        self.published: dict[int, float] = {}
        self.answered: dict[int, float] = {}
