"""
The ``ekf_estimator``'s per-block policy, without ROS: pair, guard, estimate, answer.

One method per event (:meth:`EkfBlockStep.on_voltage`, ``on_current``, ``on_truth``); each
returns the ``strain`` answer its input completed (:class:`StrainAnswer`) or None. The rules
(pairing, guards, gaps, the held answer, real time): docs/STACK.md, "The ekf_estimator's
block handling".
"""

from __future__ import annotations

import dataclasses
import math
import time
from typing import Callable
from typing import NamedTuple

import numpy as np

from de_node_common import topics
from de_node_common.stamp_guard import BlockGuard
from de_models import stack as mat
from de_self_sensing.block_pairing import Block
from de_self_sensing.block_pairing import BlockPairer
from de_self_sensing.ekf_config import EkfConfig
from de_self_sensing.ekf_config import EkfEstimate
from de_self_sensing.ekf_config import GapResume
from de_self_sensing.ekf_model import EkfError
from de_self_sensing.sensor_based_estimator import SensorBasedEstimator

LOG_THROTTLE = 2.0  # s between repeated log lines of one kind
TIMED_BLOCKS = 50  # blocks whose processing time is measured against their period


class StrainAnswer(NamedTuple):
    """
    One ``strain`` to publish: the block's last stream index, its last sample's stamp (ns)
    and the new estimate, or None: the held one (the last published, or the initial state).
    """

    last_index: int
    stamp_ns: int
    estimate: EkfEstimate | None


class EkfBlockStep:
    """
    The estimate of each block pair by ``filt`` (the EKF) or ``sensor`` (the sensor-based
    one), or the held one (``initial`` before the first); refused blocks are not answered.
    ``count(name, reason)`` adds one to a counter and returns its count so far; ``log`` has
    ``info``, ``warning``, ``error`` (text, ``throttle_duration_sec``).
    """

    def __init__(self, filt, sensor: SensorBasedEstimator | None, config: EkfConfig,
                 initial: EkfEstimate, guard: BlockGuard, *, max_block_samples: int,
                 gap_tolerance: float, count: Callable[..., int], log) -> None:
        self.filter, self.sensor, self.config, self.initial = filt, sensor, config, initial
        self.sample_rate = config.sample_rate
        self._guard, self._count, self._log = guard, count, log
        self._max_block, self._gap_tolerance = max_block_samples, gap_tolerance
        self._sensing = sensor is not None
        # voltage and current by first index; in sensor mode current and truth by last index
        self.pairer = BlockPairer((topics.CURRENT, topics.TRUTH) if self._sensing
                                  else (topics.VOLTAGE, topics.CURRENT))
        self._next_index = 0  # stream index of the first sample not yet answered
        self._index_resynced = False  # the last accepted block took a new index base
        self._check_charge = False  # the next block checks the charge against the voltage
        self.blocks = 0  # blocks answered
        self.refused = 0  # blocks answered with the held estimate
        self.refused_blocks = 0  # blocks refused for their stamp or index (not answered)
        self.gaps = 0  # stream gaps seen
        self.reanchors = 0  # gaps after which the charge was re-anchored from the voltage
        self.unobservable = 0  # blocks whose last sample was not corrected (stack Eq. 15)
        self.divergences = 0  # filter restarts after a non-physical state
        self._timed = [0, 0.0, 0]  # blocks, wall s spent, samples (the first TIMED_BLOCKS)
        self._started: tuple[float, int] | None = None  # a pair being estimated: t0, samples
        self.cost: tuple[float, float] | None = None  # the filter's s per block + per sample

    # -- events ----------------------------------------------------------------------------
    def on_voltage(self, block: Block) -> StrainAnswer | None:
        """A ``voltage`` block arrived."""
        if self._usable(block, topics.VOLTAGE):
            return self._offer(topics.VOLTAGE, block.first_index, block, len(block.data))
        return None

    def on_current(self, block: Block) -> StrainAnswer | None:
        """A ``current`` block arrived."""
        if not self._usable(block, topics.CURRENT):
            return None
        n = len(block.data)
        key = block.first_index + n - 1 if self._sensing else block.first_index
        return self._offer(topics.CURRENT, key, block, n)

    def on_truth(self, last_index: int, strain: float) -> StrainAnswer | None:
        """The ``truth`` of the block ending at ``last_index`` arrived (its laser strain, 1)."""
        return self._offer(topics.TRUTH, last_index, strain, None)

    def published(self) -> None:
        """The answer of the last event is out: its processing time counts, publish included."""
        if self._started is None:
            return
        t0, samples = self._started
        self._started = None
        self._time_block(time.perf_counter() - t0, samples)

    def reconfigure(self, **changes) -> str | None:
        """Replace live :class:`EkfConfig` fields; the reason they are refused, or None."""
        try:
            config = dataclasses.replace(self.config, **changes)
        except EkfError as err:
            return str(err)
        if config.zeta_low > config.zeta_high:
            return (f'zeta_low ({config.zeta_low:g}) must not exceed zeta_high '
                    f'({config.zeta_high:g})')
        self.config = config
        if self.filter is not None:
            self.filter.config = config  # read by every step_block; the state is kept
        return None

    # -- pairing and input checks ----------------------------------------------------------
    def _offer(self, side: str, key: int, block, samples: int | None) -> StrainAnswer | None:
        # an index the stream has passed is judged when the pair is complete (_accept): a
        # restarted stream must be able to pair its blocks to be recognised
        got = self.pairer.offer(side, key, block, samples)
        if got.dropped is not None:
            lost = got.dropped
            where = 'ending at' if self._sensing else 'at index'
            n = self._count('block_dropped', f'{lost.side}: no partner {where} {lost.key}')
            self._log.warning(f'{lost.side}: no partner for the block {where} {lost.key}: '
                              f'dropped ({n} so far)', throttle_duration_sec=LOG_THROTTLE)
        if got.pair is None:
            return None
        if self._sensing:
            return self._sensor_block(key, *got.pair)
        self._started = (time.perf_counter(), len(got.pair[1].data))
        return self._estimate_block(key, *got.pair, got.mismatch)

    def _usable(self, block: Block, side: str) -> bool:
        if not block.data:
            n = self._count('block_dropped', f'{side}: empty block')
            self._log.warning(f'{side}: empty block at index {block.first_index} dropped (it '
                              f'has no last sample to answer; {n} so far)',
                              throttle_duration_sec=LOG_THROTTLE)
            return False
        if len(block.data) > self._max_block:
            # refused before it is paired or converted: a 1e6-sample block would hold the
            # filter for seconds and claim an end far ahead of the stream
            self.refused_blocks += 1
            n = self._count('block_too_long', f'{side}: {len(block.data)} samples')
            self._log.error(
                f'{side}: block of {len(block.data)} samples at index {block.first_index} '
                f'refused: longer than max_block_samples {self._max_block} ({n} so far); not '
                'used, not answered', throttle_duration_sec=LOG_THROTTLE)
            return False
        return True

    def _refusal(self, *blocks: Block) -> str | None:
        for b in blocks:
            if not math.isclose(b.sample_rate, self.sample_rate, rel_tol=1e-9):
                return (f'block sample rate {b.sample_rate:g} Hz differs from the '
                        f'sample_rate parameter {self.sample_rate:g} Hz')
        return None

    def _accept(self, last: int, stamp_ns: int) -> bool:
        """Judge a block's end (last index, stamp in ns) against the stream; False: refused."""
        verdict = self._guard.check(stamp_ns, last)
        # kept until an accepted block is fed to the filter (_check_gap)
        self._index_resynced = self._index_resynced or verdict.index_resynced
        if verdict.accepted:
            if verdict.resync:
                self._count('stamp_resync', verdict.resync)
                self._log.warning(f'block ending at {last}: {verdict.resync}')
            return True
        # only the refusing guard records it: the other's time stays where it was
        self.refused_blocks += 1
        for name, reason in verdict.refusals:
            n = self._count(f'{name}_refused', f'block ending at {last}: {reason}')
            self._log.warning(f'block ending at {last} refused ({n} by {name} so far): '
                              f'{reason}; not used, not answered',
                              throttle_duration_sec=LOG_THROTTLE)
        return False

    # -- estimation --------------------------------------------------------------------------
    def _estimate_block(self, index: int, v_blk: Block, i_blk: Block,
                        mismatch: str | None) -> StrainAnswer | None:
        n = len(i_blk.data)
        last = index + n - 1
        reason = self._refusal(v_blk, i_blk) or mismatch
        if reason is not None:
            # Answer with the longer block's end, so the lockstep bench is served.
            longer = v_blk if len(v_blk.data) >= n else i_blk
            last = index + len(longer.data) - 1
            end_ns = longer.end_ns
            return self._held(last, end_ns, reason) if self._accept(last, end_ns) else None
        end_ns = i_blk.end_ns
        if not self._accept(last, end_ns):
            return None
        v = np.asarray(v_blk.data, dtype=float)
        i = np.asarray(i_blk.data, dtype=float)
        if not (np.all(np.isfinite(v)) and np.all(np.isfinite(i))):
            return self._held(last, end_ns, 'non-finite voltage or current samples')
        ekf = self.filter
        missing = self._check_gap(index)
        if missing is None and self._check_charge:
            missing = 0  # after a divergence: is the charge still what the voltage says?
        if missing is not None:
            try:
                resumed = ekf.resume_after_gap(v, i, missing, self._gap_tolerance)
            except mat.MaterialError as err:
                # samples no rest state explains (100 V with 50 mA through R_s is -6.6 kV
                # across C_p): held, and the next block is checked again
                self._check_charge = True
                return self._held(last, end_ns, f'no rest state gives this block: {err}')
            self._check_charge = False
            self._resume(resumed, last)
        try:
            est = ekf.step_block(v, i)
        except EkfError as err:  # the checks above should make this unreachable
            return self._held(last, end_ns, str(err))
        why = ekf.diverged()
        if why:
            # Divergence: restart the mechanics from the initial state (the charge is measured
            # and kept), answer with the held estimate, and say so. A charge that disagrees
            # with the voltage (lost samples) would diverge again: the next block checks it.
            self.divergences += 1
            k = self._count('divergence', why)
            self._log.error(f'filter diverged at index {last} ({why}): state and covariance '
                            f'restarted, charge kept ({k} so far)',
                            throttle_duration_sec=LOG_THROTTLE)
            ekf.reset_state()
            self._check_charge = True
            return self._held(last, end_ns, f'filter diverged: {why}')
        return self._answer(est, last, end_ns)

    def _sensor_block(self, last: int, i_blk: Block, strain: float) -> StrainAnswer | None:
        stamp = i_blk.end_ns
        if not self._accept(last, stamp):
            return None
        reason = self._refusal(i_blk)
        if reason is None and not (math.isfinite(strain) and strain < 1.0):
            reason = f'laser strain {strain!r} is not a finite strain < 1'
        if reason is None:
            i = np.asarray(i_blk.data, dtype=float)
            if not np.all(np.isfinite(i)):
                reason = 'non-finite current samples'
        if reason is not None:
            return self._held(last, stamp, reason)
        if self._check_gap(i_blk.first_index) is not None:
            self._log.warning(
                f'block ending at {last}: the charge is integrated across the gap (feedback '
                'sensor has no voltage to re-anchor it from)', throttle_duration_sec=LOG_THROTTLE)
        return self._answer(self.sensor.step_block(i, float(strain)), last, stamp)

    def _check_gap(self, first_index: int) -> int | None:
        """Samples lost before ``first_index`` of an accepted block (0: a new index base)."""
        if self._index_resynced:  # a restarted stream: the charge so far is the old one's
            self._index_resynced = False
            self.gaps += 1
            n = self._count('stream_gap', f'new index base at {first_index}')
            self._log.warning(f'stream restarted at index {first_index} ({n} gaps so far)',
                              throttle_duration_sec=LOG_THROTTLE)
            return 0
        if first_index > self._next_index:
            self.gaps += 1
            n = self._count('stream_gap', f'samples {self._next_index}..{first_index - 1} lost')
            self._log.warning(
                f'stream gap: samples {self._next_index}..{first_index - 1} never arrived '
                f'({n} gaps so far); their current is missing from the charge (stack Eq. 10)',
                throttle_duration_sec=LOG_THROTTLE)
            return first_index - self._next_index
        return None

    def _resume(self, resume: GapResume, last: int) -> None:
        """Count and say how the charge resumed after a gap."""
        if not resume.reanchored:
            return
        self.reanchors += 1
        n = self._count('charge_reanchored',
                        f'{resume.integrated:.4g} C -> {resume.measured:.4g} C')
        after = (f'after {resume.missing} lost samples' if resume.missing
                 else 'on a new index base or after a divergence')
        self._log.warning(
            f'block ending at {last}: charge re-anchored from the measured voltage {after} '
            f'({n} so far): the integral gave '
            f'{resume.integrated:.4g} C, the voltage at rest {resume.measured:.4g} C '
            '(stack Eq. 10, 12)', throttle_duration_sec=LOG_THROTTLE)

    # -- answers -----------------------------------------------------------------------------
    def _answer(self, est: EkfEstimate, last: int, stamp_ns: int) -> StrainAnswer:
        if not all(math.isfinite(x) for x in (est.strain, est.displacement, est.energy)):
            return self._held(last, stamp_ns, 'the filter produced a non-finite state')
        if not est.observable:
            self.unobservable += 1
            n = self._count('unobservable')
            self._log.info(
                f'charge {est.charge:.3g} C below q_p,min {self.config.min_charge:g} C '
                f'(stack Eq. 15): predicting without correction ({n} blocks so far)',
                throttle_duration_sec=5.0)
        return self._sent(StrainAnswer(last, stamp_ns, est))

    def _held(self, last: int, stamp_ns: int, reason: str) -> StrainAnswer:
        self.refused += 1
        n = self._count('block_answered_held', reason)
        self._log.warning(f'block ending at {last} not used ({reason}): answered with the '
                          f'held estimate ({n} so far)', throttle_duration_sec=LOG_THROTTLE)
        return self._sent(StrainAnswer(last, stamp_ns, None))

    def _sent(self, answer: StrainAnswer) -> StrainAnswer:
        self._next_index = answer.last_index + 1  # the index guard keeps last increasing
        self.blocks += 1
        return answer

    # -- real time -----------------------------------------------------------------------------
    def _time_block(self, seconds: float, samples: int) -> None:
        """Add one block's processing time; after TIMED_BLOCKS, one line against real time."""
        timed = self._timed
        if timed[0] >= TIMED_BLOCKS:
            return
        timed[0] += 1
        timed[1] += seconds
        timed[2] += samples
        if timed[0] < TIMED_BLOCKS:
            return
        busy, span = timed[1], timed[2] / self.sample_rate
        line = (f'the first {TIMED_BLOCKS} blocks ({timed[2] // TIMED_BLOCKS} samples each on '
                f'average) took {busy / TIMED_BLOCKS * 1e3:.3g} ms each to process against '
                f'{span / TIMED_BLOCKS * 1e3:.3g} ms of samples ({100.0 * busy / span:.0f} % '
                'of real time)')
        if busy > span:
            self._count('slower_than_real_time', line)
            self._log.warning(
                f'{line}: this estimator cannot keep up in real time at this rate and block '
                'size (fine in lockstep; in real time blocks are lost, and the charge is '
                're-anchored after each gap)')
        else:
            self._log.info(line)
