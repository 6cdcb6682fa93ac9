"""
Pairing of two block streams that describe the same samples, by stream index (no ROS here).

A :class:`BlockPairer` holds a block (``voltage``/``current`` by ``first_index``, ``truth`` by its
last index) until its partner arrives, then hands both over, with the reason when their lengths
differ. Invariant: at most ``max_unpaired`` blocks wait per side; one more drops that side's
oldest, so orphans age out.
"""

from __future__ import annotations

from collections.abc import Sequence
import dataclasses
from typing import Any
from typing import NamedTuple

MAX_UNPAIRED = 64  # blocks of one side kept while they wait for their partner


class Block(NamedTuple):
    """One ``SampleBlock``: first stream index, samples (V or A), rate (Hz), first stamp (ns)."""

    first_index: int
    data: Sequence[float]
    sample_rate: float
    stamp_ns: int

    @property
    def end_ns(self) -> int:
        """The stamp of its last sample, ns (:func:`de_node_common.stamps.last_sample_ns`)."""
        return self.stamp_ns + round((len(self.data) - 1) * 1e9 / self.sample_rate)


@dataclasses.dataclass(frozen=True)
class Unpaired:
    """A block dropped without its partner."""

    side: str  # the stream it came on, e.g. 'voltage'
    key: int  # its pairing key (stream index)


@dataclasses.dataclass(frozen=True)
class Pairing:
    """What one offered block completed."""

    pair: tuple[Any, Any] | None = None  # the two blocks in the sides' order; None: waits
    dropped: Unpaired | None = None  # the block dropped to keep the bound
    mismatch: str | None = None  # why the pair cannot be used together (lengths differ)


class BlockPairer:
    """Pairs the blocks of two streams (``sides``, in the pairs' order) by key, either first."""

    def __init__(self, sides: tuple[str, str] = ('voltage', 'current'),
                 max_unpaired: int = MAX_UNPAIRED) -> None:
        if len(sides) != 2 or sides[0] == sides[1]:
            msg = f'sides must be two different names, got {sides!r}'
            raise ValueError(msg)
        if isinstance(max_unpaired, bool) or not isinstance(max_unpaired, int) \
                or max_unpaired < 1:
            msg = f'max_unpaired must be an integer >= 1, got {max_unpaired!r}'
            raise ValueError(msg)
        self.sides = tuple(sides)
        self.max_unpaired = max_unpaired
        # side -> key -> (block, samples), in arrival order
        self._waiting: dict[str, dict[int, tuple[Any, int | None]]] = {s: {} for s in sides}
        self.paired = 0  # pairs handed over (mismatched ones included)
        self.dropped = 0  # blocks dropped without their partner
        self.mismatched = 0  # pairs whose lengths differ

    def waiting(self, side: str) -> int:
        """Blocks of ``side`` waiting for their partner."""
        return len(self._waiting[side])

    def offer(self, side: str, key: int, block: Any, samples: int | None = None) -> Pairing:
        """
        Add one block of ``side`` with its key (stream index) and number of samples (None:
        nothing to compare, truth): the pair it completes, the block dropped to keep the bound.
        """
        if side not in self._waiting:
            msg = f'side must be one of {self.sides}, got {side!r}'
            raise ValueError(msg)
        other = self.sides[1] if side == self.sides[0] else self.sides[0]
        partner = self._waiting[other].pop(key, None)
        if partner is None:
            mine = self._waiting[side]
            mine[key] = (block, samples)  # a repeat of a waiting key replaces it
            if len(mine) <= self.max_unpaired:
                return Pairing()
            oldest = next(iter(mine))
            del mine[oldest]
            self.dropped += 1
            return Pairing(dropped=Unpaired(side, oldest))
        self.paired += 1
        mine_n, other_n = samples, partner[1]
        pair = (block, partner[0]) if side == self.sides[0] else (partner[0], block)
        if mine_n is None or other_n is None or mine_n == other_n:
            return Pairing(pair=pair)
        self.mismatched += 1
        first_n, second_n = (mine_n, other_n) if side == self.sides[0] else (other_n, mine_n)
        return Pairing(pair=pair, mismatch=(
            f'{self.sides[0]} and {self.sides[1]} blocks at index {key} differ in length '
            f'({first_n} and {second_n} samples)'))
