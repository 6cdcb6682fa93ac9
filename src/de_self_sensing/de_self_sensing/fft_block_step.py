"""
The ``fft_estimator``'s per-block policy, without ROS: pair, guard, estimate, hold, answer.

:meth:`FftBlockStep.on_voltage` and ``on_current`` return what a block completed
(:class:`FftAnswer`: its windows' ``capacitance`` estimates, tube Eq. 2-5 and 11, and its
``strain`` through the sensing model, tube Eq. 10) or None. The rules: docs/TUBE.md, "The
fft_estimator's block handling".
"""

from __future__ import annotations

import math
from typing import Callable
from typing import NamedTuple

import numpy as np

from de_node_common import topics
from de_node_common.stamp_guard import BlockGuard
from de_self_sensing.block_pairing import Block
from de_self_sensing.block_pairing import BlockPairer
from de_self_sensing.dynamic_sensing_model import SensingModelTracker
from de_self_sensing.fft_estimator import FftImpedanceEstimator
from de_self_sensing.impedance import EstimatorInputError
from de_self_sensing.impedance import ImpedanceEstimate
from de_self_sensing.impedance import NoEstimate
from de_self_sensing.sliding_dft import SlidingDftEstimator


class Held(NamedTuple):
    """The newest valid estimate: stream index and stamp (ns) of its last sample, C (F), z (m)."""

    last_index: int
    stamp_ns: int
    capacitance: float
    displacement: float  # NaN: no sensing model


class CapacitanceOut(NamedTuple):
    """One ``capacitance``: last index and stamp (ns) of its window, C (F), series R (ohm)."""

    last_index: int
    stamp_ns: int
    capacitance: float
    resistance: float


class StrainOut(NamedTuple):
    """The block's ``strain``: its last index and stamp (ns), z (m), strain (1), C (F)."""

    last_index: int
    stamp_ns: int
    displacement: float
    strain: float
    capacitance: float


class FftAnswer(NamedTuple):
    """What one block pair gives: its windows' estimates, then its strain (None: none)."""

    capacitances: list[CapacitanceOut]
    strain: StrainOut | None


class FftBlockStep:
    """
    Impedance estimates of each block pair (``estimator``; the sliding one borrows
    ``bootstrap``'s start-up windows), one strain per block from the newest through
    ``tracker`` (None: no strain), held at most ``max_hold`` s; ``count``, ``log``: as
    :class:`~de_self_sensing.ekf_block_step.EkfBlockStep`'s.
    """

    def __init__(self, estimator: FftImpedanceEstimator | SlidingDftEstimator,
                 bootstrap: FftImpedanceEstimator | None, tracker: SensingModelTracker | None,
                 length: float, guard: BlockGuard, *, sample_rate: float, max_hold: float,
                 max_block_samples: int, count: Callable[..., int], log) -> None:
        self._estimator, self._bootstrap, self._tracker = estimator, bootstrap, tracker
        self._length, self._guard = length, guard
        self._sample_rate, self._max_block = sample_rate, max_block_samples
        self._max_hold_ns = round(max_hold * 1e9)
        self._count, self._log = count, log
        self._held: Held | None = None
        # the stream index the estimator counts from (a uint64 index may be near 2^64, the
        # estimator's window arithmetic is int64): the first block's, again at an index resync
        self._origin: int | None = None
        self.pairer = BlockPairer((topics.VOLTAGE, topics.CURRENT))
        self.blocks = 0
        self.dropped = 0

    def _drop(self, name: str, reason: str) -> int:
        """Count a dropped block under ``name`` (with its reason); its count so far."""
        self.dropped += 1
        return self._count(name, reason)

    def on_voltage(self, block: Block) -> FftAnswer | None:
        """A ``voltage`` block arrived."""
        return self._on_block(topics.VOLTAGE, block)

    def on_current(self, block: Block) -> FftAnswer | None:
        """A ``current`` block arrived."""
        return self._on_block(topics.CURRENT, block)

    # -- input -------------------------------------------------------------------------------
    def _on_block(self, kind: str, block: Block) -> FftAnswer | None:
        log = self._log
        if not block.data:
            n = self._drop('block_dropped', f'{kind}: empty block')
            log.warning(f'{kind}: empty block ignored ({n} dropped so far)',
                        throttle_duration_sec=1.0)
            return None
        if len(block.data) > self._max_block:
            n = self._drop('block_too_long', f'{kind}: {len(block.data)} samples')
            log.error(f'{kind}: block of {len(block.data)} samples at index {block.first_index} '
                      f'refused: longer than max_block_samples {self._max_block} ({n} so far)',
                      throttle_duration_sec=1.0)
            return None
        if not math.isclose(block.sample_rate, self._sample_rate, rel_tol=1e-9):
            n = self._drop('block_dropped', f'{kind}: sample rate {block.sample_rate:g} Hz')
            log.error(f'{kind}: block at {block.sample_rate:g} Hz, configured sample_rate is '
                      f'{self._sample_rate:g} Hz: block dropped ({n} dropped so far)',
                      throttle_duration_sec=1.0)
            return None
        got = self.pairer.offer(kind, block.first_index, block, len(block.data))
        if got.dropped is not None:
            lost = got.dropped
            other = topics.CURRENT if lost.side == topics.VOLTAGE else topics.VOLTAGE
            n = self._drop('block_dropped', f'{lost.side}: no {other} partner')
            log.warning(f'{lost.side}: block at index {lost.key} without its {other} partner '
                        f'dropped ({n} dropped so far)', throttle_duration_sec=1.0)
        if got.pair is None:
            return None
        return self._process(*got.pair, got.mismatch)

    def _process(self, v: Block, i: Block, mismatch: str | None) -> FftAnswer | None:
        log = self._log
        self.blocks += 1
        if mismatch is not None:
            n = self._drop('block_dropped', mismatch)
            log.error(f'{mismatch}: dropped ({n} dropped so far)', throttle_duration_sec=1.0)
            return None
        end_ns = v.stamp_ns + round((len(v.data) - 1) * 1e9 / self._sample_rate)
        end_index = v.first_index + len(v.data) - 1
        verdict = self._guard.check(end_ns, end_index)
        if not verdict.accepted:
            self.dropped += 1
            for name, reason in verdict.refusals:
                n = self._count(f'{name}_refused', f'index {v.first_index}: {reason}')
                log.error(f'block at index {v.first_index} refused ({n} by {name} so far): '
                          f'{reason}', throttle_duration_sec=1.0)
            return None
        if verdict.resync:
            self._count('stamp_resync', verdict.resync)
            log.warning(f'block at index {v.first_index}: {verdict.resync}')
        if self._origin is None or verdict.index_resynced:
            self._origin = v.first_index
        first = v.first_index - self._origin  # the estimator's index: from the stream start
        expected = self._estimator.next_index
        if expected is not None and first != expected:
            n = self._count('stream_discontinuity')
            log.warning(f'stream discontinuity at index {v.first_index}: '
                        f'{first - expected:+d} samples ({n} so far); windowing restarted',
                        throttle_duration_sec=1.0)
        try:
            results = self._estimate(v, i, first)
        except EstimatorInputError as err:
            n = self._drop('block_dropped', str(err))
            log.error(f'block at index {v.first_index} refused ({n} dropped so far): {err}',
                      throttle_duration_sec=1.0)
            return None
        caps = []
        for r in results:
            last_index = self._origin + r.last_index  # the stream's index again
            if isinstance(r, ImpedanceEstimate):
                stamp = v.stamp_ns + round((r.last_index - first) * 1e9 / self._sample_rate)
                z = math.nan
                if self._tracker is not None:
                    z = self._tracker.update(last_index / self._sample_rate, r.capacitance)
                self._held = Held(last_index, stamp, r.capacitance, z)
                caps.append(CapacitanceOut(last_index, stamp, r.capacitance, r.resistance))
            else:
                n = self._count('no_estimate', r.reason)
                log.warning(f'no estimate at index {last_index} ({n} so far): {r.reason}',
                            throttle_duration_sec=2.0)
        return FftAnswer(caps, self._strain(end_index, end_ns))

    def _estimate(self, v: Block, i: Block, first: int) -> list[ImpedanceEstimate | NoEstimate]:
        # the messages' float64 sequences are array('d'): numpy views of them, no copies
        v_data, i_data = np.frombuffer(v.data), np.frombuffer(i.data)
        results = _as_list(self._estimator.update(v_data, i_data, first))
        if self._bootstrap is not None:
            if self._held is None and not any(isinstance(r, ImpedanceEstimate) for r in results):
                boot = self._bootstrap.update(v_data, i_data, first)
                results = [r for r in boot if isinstance(r, ImpedanceEstimate)] or results
            else:
                self._bootstrap = None  # a valid estimate exists: start-up is over
        return results

    # -- output --------------------------------------------------------------------------------
    def _strain(self, last_index: int, stamp: int) -> StrainOut | None:
        """The block's ``strain``: its last index and last sample's stamp (ns), held estimate."""
        if self._tracker is None:
            return None
        held = self._held
        # too old, or from a time base that lies ahead of this block's (a resynchronisation)
        if held is None or not 0 <= stamp - held.stamp_ns <= self._max_hold_ns:
            n = self._count('strain_not_published', f'index {last_index}')
            self._log.error(
                f'no valid estimate within max_hold {self._max_hold_ns * 1e-9:g} s at index '
                f'{last_index}: no strain published ({n} blocks so far)',
                throttle_duration_sec=2.0)
            return None
        if held.last_index != last_index:
            self._count('estimate_held')
        z = held.displacement
        return StrainOut(last_index, stamp, z, z / self._length, held.capacitance)


def _as_list(result) -> list[ImpedanceEstimate | NoEstimate]:
    """A windowed estimator's list as it is; a sliding result as its block's newest estimate."""
    if isinstance(result, list):
        return result
    out: list[ImpedanceEstimate | NoEstimate] = []
    if result.discontinuity is not None:
        out.append(result.discontinuity)
    if len(result.last_index):
        k = -1  # a sliding estimate per sample: the block's newest is the one published
        out.append(ImpedanceEstimate(
            last_index=int(result.last_index[k]), capacitance=float(result.capacitance[k]),
            resistance=float(result.resistance[k]),
            voltage_amplitude=float(result.voltage_amplitude[k]),
            current_amplitude=float(result.current_amplitude[k])))
    elif isinstance(result.last, NoEstimate):
        out.append(result.last)
    return out
