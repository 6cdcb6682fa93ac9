"""
The ``fft_estimator`` node: probe impedance -> ``capacitance``, sensing model -> ``strain``.

Paper: 000_5ecb031110125d4a.txt, Sec. III-B/C. It pairs each ``voltage`` and ``current``
block by ``first_index``, feeds the windowed estimator (:mod:`de_self_sensing.fft_estimator`,
the paper's 64-sample windows every 32 samples) or the sliding single-bin DFT
(:mod:`de_self_sensing.sliding_dft`, ``estimator: sliding``), and publishes

- ``capacitance``: every valid estimate (C and the series R of tube Eq. 2-5), stamped with the time
  of its last sample;
- ``strain``: once per block when a sensing model is configured: displacement, strain and
  capacitance of the newest valid estimate; strain rate, load, charge and energy are not
  estimated (NaN, as the message defines). ``sensing_model: cubic`` is the paper's static
  z = f(C) (tube Eq. 10, :mod:`de_self_sensing.sensing_model`); ``dynamic`` adds low-passed terms
  of C that carry the tube's creep (:mod:`de_self_sensing.dynamic_sensing_model`, beyond
  the paper): its low-passes advance with every valid estimate, a held block leaves them.

Lockstep needs one ``strain`` per block. A block without a valid estimate (a transient
window, a missing probe, bad samples) re-publishes the last valid estimate, at most
``max_hold`` seconds old, and logs why (throttled). The first block of a run has no full
window yet: a start-up estimate from the samples so far (one probe period) covers it.
When there is nothing valid to hold, no ``strain`` goes out (a bench in lockstep then
waits its timeout and holds its last command; the log says why). Never a NaN displacement.

Stamps and indices: the node's notion of time is the stamps and stream indices of the blocks
it used (the held estimate's age, the stamps it publishes, the windowing), and both are only
the sender's claims. Each paired block's end (the stamp of its last voltage sample, and its
last stream index) is judged against the blocks accepted so far
(:class:`de_node_common.stamp_guard.BlockGuard`): an advance of at most ``max_stamp_step``
(``max_stamp_step`` x ``sample_rate`` samples for the index) is accepted; a block whose end
lies further ahead, repeats the last one or goes back, or whose last index does not fit a
uint64, is refused (counted as ``stamp_refused`` / ``index_refused``, logged, not fed to the
estimator, no ``strain``), so it can neither move the held estimate into the future (which
would hold it for ever), nor stamp an estimate downstream, nor restart the live stream's
windowing. ``stamp_resync_count`` refused blocks in a row, consistent with each other, are a
new time base (a restarted bench, a jump of the indices), accepted and logged once; a held
estimate whose stamp lies after the block being answered (an older time base) counts as
expired. The estimator counts samples from the stream's first block (and from an index
resynchronisation): a uint64 index near 2^64 never reaches its int64 window arithmetic. An
accepted block that does not follow the last one (a gap) restarts the windowing and is
counted (``stream_discontinuity``). A block longer than ``max_block_samples`` is refused
before it is paired (``block_too_long``). Every repeated log line is throttled and carries
its count so far.
"""

from __future__ import annotations

import dataclasses
import math
import sys

from de_interfaces.msg import CapacitanceEstimate
from de_interfaces.msg import SampleBlock
from de_interfaces.msg import StrainEstimate
import numpy as np
from rclpy.node import Node

from de_node_common import topics
from de_node_common.node_main import run_node
from de_node_common.params import check_choice
from de_node_common.params import declare_stamp_guard
from de_node_common.params import float_param
from de_node_common.params import int_param
from de_node_common.params import NodeParameterError
from de_node_common.params import text_param
from de_node_common.qos import DATA_QOS
from de_node_common.qos import SAMPLE_INPUT_QOS
from de_node_common.stamp_guard import BlockGuard
from de_node_common.stamps import last_sample_ns
from de_node_common.stamps import set_stamp
from de_node_common.stamps import stamp_ns
from de_node_common.status import NodeStatus
from de_self_sensing.block_pairing import BlockPairer
from de_self_sensing.dynamic_sensing_model import DynamicSensingModel
from de_self_sensing.dynamic_sensing_model import SensingModelTracker
from de_self_sensing.fft_estimator import FftEstimatorConfig
from de_self_sensing.fft_estimator import FftImpedanceEstimator
from de_self_sensing.impedance import EstimatorConfigError
from de_self_sensing.impedance import EstimatorInputError
from de_self_sensing.impedance import ImpedanceEstimate
from de_self_sensing.impedance import NoEstimate
from de_self_sensing.sensing_model import CubicSensingModel
from de_self_sensing.sensing_model import SensingModelError
from de_self_sensing.sliding_dft import SlidingDftConfig
from de_self_sensing.sliding_dft import SlidingDftEstimator


@dataclasses.dataclass
class _Held:
    """The newest valid estimate."""

    last_index: int
    stamp_ns: int
    capacitance: float
    displacement: float  # m, the sensing model's output for this estimate (NaN: no model)


SLOW_ESTIMATES = 0.5  # s between estimates beyond which the node warns (too slow to control)


class FftEstimatorNode(Node):
    """Self-sensing by impedance at the probing frequency (tube paper)."""

    def __init__(self, **kwargs) -> None:
        super().__init__('fft_estimator', **kwargs)
        self._declare()
        p = {n: self.get_parameter(n).value for n in self._names}
        check_choice('estimator', p['estimator'], ('windowed', 'sliding'))
        self._sample_rate = p['sample_rate']
        self._max_hold_ns = round(p['max_hold'] * 1e9)
        self._max_block = p['max_block_samples']
        if p['max_hold'] > 0.0 and p['window'] / p['sample_rate'] > p['max_hold']:
            # until the first full window (at start and after every stream discontinuity) a
            # block may have no estimate for longer than max_hold: a lockstep bench would
            # then wait its timeout on each block (a crawl at one block per second)
            raise NodeParameterError(
                f'parameter window {p["window"]} samples ({p["window"] / p["sample_rate"]:g} s '
                f'at {p["sample_rate"]:g} Hz) is longer than max_hold {p["max_hold"]:g} s: '
                'shorten the window or raise max_hold')
        if p['estimator'] == 'windowed' and p['hop'] / p['sample_rate'] > SLOW_ESTIMATES:
            # accepted (an offline study may want it), said: a loop closed on it is that slow
            self.get_logger().warning(
                f'hop {p["hop"]} samples: one estimate every {p["hop"] / p["sample_rate"]:g} s '
                f'at {p["sample_rate"]:g} Hz; a controller fed by it corrects that seldom '
                f'(the tube paper: one per 32-sample block, 31.25 ms)')
        common = dict(sample_rate=p['sample_rate'], window=p['window'],
                      probe_frequency=p['probe_frequency'], detrend=p['detrend'],
                      min_probe_voltage=p['min_probe_voltage'],
                      min_probe_current=p['min_probe_current'],
                      max_residual_ratio=p['max_residual_ratio'])
        try:
            windowed = FftEstimatorConfig(hop=p['hop'], method=p['method'], taper=p['taper'],
                                          block_steps=p['block_steps'], startup=p['startup'],
                                          **common)
            # The windowed core has its own start-up windows; the sliding one, which has none,
            # borrows a windowed estimator's until its first valid estimate.
            self._bootstrap = None
            if p['estimator'] == 'sliding':
                self._estimator = SlidingDftEstimator(SlidingDftConfig(**common))
                if p['startup']:
                    self._bootstrap = FftImpedanceEstimator(windowed)
            else:
                self._estimator = FftImpedanceEstimator(windowed)
        except EstimatorConfigError as err:
            raise NodeParameterError(f'estimator parameters: {err}') from None
        self._model = self._sensing_model(p)
        self._tracker = SensingModelTracker(self._model) if self._model is not None else None
        self._held: _Held | None = None
        # the block stream's time: the end (stamp and last index) of the last accepted block
        self._guard = BlockGuard(p['max_stamp_step'], p['stamp_resync_count'], p['sample_rate'])
        # the stream index the estimator counts from (a uint64 index may be near 2^64, the
        # estimator's window arithmetic is int64): the first block's, again at an index resync
        self._origin: int | None = None
        self.pairer = BlockPairer((topics.VOLTAGE, topics.CURRENT))
        self.blocks = 0
        self.dropped = 0
        self.status = NodeStatus(self)
        self._pub_cap = self.create_publisher(CapacitanceEstimate, topics.CAPACITANCE, DATA_QOS)
        self._pub_strain = (self.create_publisher(StrainEstimate, topics.STRAIN, DATA_QOS)
                            if self._model is not None else None)
        # One message of each, refilled for every publish (publish serialises it at once),
        # its stamp too: no message construction per block. The strain fields not estimated
        # stay NaN.
        self._cap_msg = CapacitanceEstimate()
        self._strain_msg = StrainEstimate(strain_rate=math.nan, load_force=math.nan,
                                          charge=math.nan, energy=math.nan, covariance=[])
        self.create_subscription(SampleBlock, topics.VOLTAGE,
                                 lambda m: self._on_block(topics.VOLTAGE, m), SAMPLE_INPUT_QOS)
        self.create_subscription(SampleBlock, topics.CURRENT,
                                 lambda m: self._on_block(topics.CURRENT, m), SAMPLE_INPUT_QOS)
        self.get_logger().info(
            f'{p["estimator"]} estimator at {p["probe_frequency"]:g} Hz probe, window '
            f'{p["window"]}, hop {p["hop"]}; '
            + (f'{p["sensing_model"]} sensing model on C in '
               + '[%.4g, %.4g] F' % self._model.capacitance_range
               + (f', low-pass time constants {list(self._model.time_constants)} s'
                  if p['sensing_model'] == 'dynamic' else '')
               if self._model is not None else 'no sensing model: capacitance only'))

    _names = ('sample_rate', 'window', 'hop', 'probe_frequency', 'detrend', 'method', 'taper',
              'min_probe_voltage', 'min_probe_current', 'max_residual_ratio', 'estimator',
              'startup', 'block_steps', 'max_hold', 'sensing_model', 'model_coefficients',
              'model_capacitance_ref', 'model_capacitance_scale', 'model_length',
              'model_lowpass_times', 'model_lowpass_gains', 'max_stamp_step',
              'stamp_resync_count', 'max_block_samples')

    def _declare(self) -> None:
        d = self.declare_parameter
        d('sample_rate', 1024.0, float_param('sample rate of the blocks, Hz', 1.0, 1e7))
        # the window's operators are N x N (a 2048-sample window: 32 MB each)
        d('window', 64, int_param('samples per window N (tube Eq. 11); at most max_hold long',
                                  4, 2048))
        d('hop', 32, int_param('samples between windows (windowed estimator)', 1, 2048))
        d('max_block_samples', 65536, int_param(
            'longest block accepted, samples; a longer one is refused and counted '
            '(block_too_long)', 1, 10_000_000))
        d('probe_frequency', 32.0, float_param('probing sine frequency F_n, Hz', 1e-3, 5e6))
        d('detrend', 'linear', text_param(
            'trend fitted with the probe: none, constant, linear, quadratic'))
        d('method', 'fit', text_param('fit (joint least squares) or dft (detrend, then DFT bin)'))
        d('taper', 'rectangular', text_param('rectangular or hann'))
        d('min_probe_voltage', 10.0, float_param(
            'probe voltage amplitude below which there is no estimate, V', 0.0, 1e6))
        d('min_probe_current', 1e-8, float_param(
            'probe current amplitude below which there is no estimate, A', 0.0, 1e3))
        d('max_residual_ratio', 0.05, float_param(
            'largest fit residual RMS / probe RMS before a window counts as a transient, 1 '
            '(1e9: no check)', 1e-9, 1e9))
        d('estimator', 'windowed', text_param(
            'windowed (the paper: N samples every hop) or sliding (single-bin DFT every sample)'))
        d('startup', True, text_param(
            'true: estimate from the first probe period before the first full window'))
        d('block_steps', True, text_param(
            'true: fit a step at each block start in a window (the command is held per block); '
            'windowed estimator only'))
        d('max_hold', 0.5, float_param(
            'longest time a valid estimate is re-published for blocks without one, s', 0.0, 3600))
        # the block's end: its stamp and its stream index
        declare_stamp_guard(self, 1.0, 'block end', 'tube: 31.25 ms')
        d('model_coefficients', [0.0], text_param(
            'sensing model z = sum a_k x^k, x = (C - ref) / scale: a_0.. a_3, m (tube Eq. 10); '
            '[0.0] with ref 0: no model (capacitance only)'))
        d('model_capacitance_ref', 0.0, float_param(
            'sensing model C_ref (mid calibration range), F; 0: no model', 0.0, 1.0))
        d('model_capacitance_scale', 1e-12, float_param(
            'sensing model C_scale (half calibration range), F', 1e-18, 1.0))
        d('model_length', 0.110, float_param('tube length strain refers to, m', 1e-6, 100.0))
        d('sensing_model', 'cubic', text_param(
            'cubic (the paper: static z = f(C), tube Eq. 10) or dynamic (cubic plus low-passed '
            'terms of C, model_lowpass_*; de_calibrate --model dynamic fits it)'))
        d('model_lowpass_times', [0.0], text_param(
            'dynamic sensing model: low-pass time constants tau_j, s, ascending '
            '([0.0]: none)'))
        d('model_lowpass_gains', [0.0], text_param(
            'dynamic sensing model: gains g_j of (x_j - x), m, one per time constant'))

    def _sensing_model(self, p: dict) -> DynamicSensingModel | None:
        kind = check_choice('sensing_model', p['sensing_model'], ('cubic', 'dynamic'))
        if p['model_capacitance_ref'] == 0.0:
            return None
        times = [float(v) for v in p['model_lowpass_times']]
        gains = [float(v) for v in p['model_lowpass_gains']]
        if kind == 'cubic':
            times, gains = [], []
        elif times == [0.0] or not times:
            raise NodeParameterError(
                'sensing_model dynamic needs model_lowpass_times and model_lowpass_gains '
                '(de_calibrate --model dynamic writes them)')
        try:
            static = CubicSensingModel(coefficients=tuple(p['model_coefficients']),
                                       capacitance_ref=p['model_capacitance_ref'],
                                       capacitance_scale=p['model_capacitance_scale'],
                                       length=p['model_length'])
            model = DynamicSensingModel(static=static, time_constants=tuple(times),
                                        gains=tuple(gains))
        except (SensingModelError, TypeError) as err:
            raise NodeParameterError(f'sensing model parameters: {err}') from None
        if not any(float(a) != 0.0 for a in static.coefficients[1:]):
            raise NodeParameterError(
                f'parameter model_coefficients {list(p["model_coefficients"])} has no non-zero '
                'a_1 .. a_3: the sensing model would not depend on C (de_calibrate writes them)')
        return model

    # -- input -------------------------------------------------------------------------
    def _on_block(self, kind: str, block: SampleBlock) -> None:
        log = self.get_logger()
        if not block.data:
            self.dropped += 1
            n = self.status.count('block_dropped', f'{kind}: empty block')
            log.warning(f'{kind}: empty block ignored ({n} dropped so far)',
                        throttle_duration_sec=1.0)
            return
        if len(block.data) > self._max_block:
            self.dropped += 1
            n = self.status.count('block_too_long', f'{kind}: {len(block.data)} samples')
            log.error(f'{kind}: block of {len(block.data)} samples at index {block.first_index} '
                      f'refused: longer than max_block_samples {self._max_block} ({n} so far)',
                      throttle_duration_sec=1.0)
            return
        if not math.isclose(block.sample_rate, self._sample_rate, rel_tol=1e-9):
            self.dropped += 1
            n = self.status.count('block_dropped',
                                  f'{kind}: sample rate {block.sample_rate:g} Hz')
            log.error(f'{kind}: block at {block.sample_rate:g} Hz, configured sample_rate is '
                      f'{self._sample_rate:g} Hz: block dropped ({n} dropped so far)',
                      throttle_duration_sec=1.0)
            return
        got = self.pairer.offer(kind, block.first_index, block, len(block.data))
        if got.dropped is not None:
            self.dropped += 1
            lost = got.dropped
            other = topics.CURRENT if lost.side == topics.VOLTAGE else topics.VOLTAGE
            n = self.status.count('block_dropped', f'{lost.side}: no {other} partner')
            log.warning(f'{lost.side}: block at index {lost.key} without its {other} partner '
                        f'dropped ({n} dropped so far)', throttle_duration_sec=1.0)
        if got.pair is not None:
            self._process(*got.pair, got.mismatch)

    def _process(self, v: SampleBlock, i: SampleBlock, mismatch: str | None) -> None:
        log = self.get_logger()
        self.blocks += 1
        if mismatch is not None:
            self.dropped += 1
            n = self.status.count('block_dropped', mismatch)
            log.error(f'{mismatch}: dropped ({n} dropped so far)', throttle_duration_sec=1.0)
            return
        end_ns = last_sample_ns(v.header.stamp, len(v.data), self._sample_rate)
        end_index = v.first_index + len(v.data) - 1
        verdict = self._guard.check(end_ns, end_index)
        if not verdict.accepted:
            self.dropped += 1
            for name, reason in verdict.refusals:
                n = self.status.count(f'{name}_refused', f'index {v.first_index}: {reason}')
                log.error(f'block at index {v.first_index} refused ({n} by {name} so far): '
                          f'{reason}', throttle_duration_sec=1.0)
            return
        if verdict.resync:
            self.status.count('stamp_resync', verdict.resync)
            log.warning(f'block at index {v.first_index}: {verdict.resync}')
        if self._origin is None or verdict.index_resynced:
            self._origin = v.first_index
        first = v.first_index - self._origin  # the estimator's index: from the stream start
        expected = self._estimator.next_index
        if expected is not None and first != expected:
            n = self.status.count('stream_discontinuity')
            log.warning(f'stream discontinuity at index {v.first_index}: '
                        f'{first - expected:+d} samples ({n} so far); windowing restarted',
                        throttle_duration_sec=1.0)
        try:
            results = self._estimate(v, i, first)
        except EstimatorInputError as err:
            self.dropped += 1
            n = self.status.count('block_dropped', str(err))
            log.error(f'block at index {v.first_index} refused ({n} dropped so far): {err}',
                      throttle_duration_sec=1.0)
            return
        first_ns = stamp_ns(v.header.stamp)
        for r in results:
            last_index = self._origin + r.last_index  # the stream's index again
            if isinstance(r, ImpedanceEstimate):
                stamp = first_ns + round((r.last_index - first) * 1e9 / self._sample_rate)
                z = math.nan
                if self._tracker is not None:
                    z = self._tracker.update(last_index / self._sample_rate, r.capacitance)
                self._held = _Held(last_index, stamp, r.capacitance, z)
                msg = self._cap_msg
                msg.last_index = last_index
                msg.capacitance = r.capacitance
                msg.resistance = r.resistance
                set_stamp(msg.header.stamp, stamp)
                self._pub_cap.publish(msg)
            else:
                n = self.status.count('no_estimate', r.reason)
                log.warning(f'no estimate at index {last_index} ({n} so far): {r.reason}',
                            throttle_duration_sec=2.0)
        self._publish_strain(end_index, end_ns)

    def _estimate(self, v: SampleBlock, i: SampleBlock,
                  first: int) -> list[ImpedanceEstimate | NoEstimate]:
        # the messages' float64 sequences are array('d'): numpy views of them, no copies
        v_data, i_data = np.frombuffer(v.data), np.frombuffer(i.data)
        results = self._as_list(self._estimator.update(v_data, i_data, first))
        if self._bootstrap is not None:
            if self._held is None and not any(isinstance(r, ImpedanceEstimate) for r in results):
                boot = self._bootstrap.update(v_data, i_data, first)
                results = [r for r in boot if isinstance(r, ImpedanceEstimate)] or results
            else:
                self._bootstrap = None  # a valid estimate exists: start-up is over
        return results

    @staticmethod
    def _as_list(result) -> list[ImpedanceEstimate | NoEstimate]:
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

    # -- output ------------------------------------------------------------------------
    def _publish_strain(self, last_index: int, stamp: int) -> None:
        """The block's ``strain``: its last index and last sample's stamp (ns), held estimate."""
        if self._pub_strain is None:
            return
        held = self._held
        # too old, or from a time base that lies ahead of this block's (a resynchronisation)
        if held is None or not 0 <= stamp - held.stamp_ns <= self._max_hold_ns:
            n = self.status.count('strain_not_published', f'index {last_index}')
            self.get_logger().error(
                f'no valid estimate within max_hold {self._max_hold_ns * 1e-9:g} s at index '
                f'{last_index}: no strain published ({n} blocks so far)',
                throttle_duration_sec=2.0)
            return
        if held.last_index != last_index:
            self.status.count('estimate_held')
        z = held.displacement
        msg = self._strain_msg
        msg.last_index = last_index
        msg.displacement = z
        msg.strain = z / self._model.length
        msg.capacitance = held.capacitance
        set_stamp(msg.header.stamp, stamp)
        self._pub_strain.publish(msg)


def main(args: list[str] | None = None) -> None:
    sys.exit(run_node(FftEstimatorNode, args))
