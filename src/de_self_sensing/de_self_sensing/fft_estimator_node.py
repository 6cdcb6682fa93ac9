"""
The ``fft_estimator`` node: probe impedance -> ``capacitance``, sensing model -> ``strain``.

Tube paper, Sec. III-B/C: ``voltage`` and ``current`` blocks in; every valid estimate (C and
R, tube Eq. 2-5) on ``capacitance``, and with a sensing model (tube Eq. 10) one ``strain``
per block, by the per-block policy of :class:`~de_self_sensing.fft_block_step.FftBlockStep`.
The rules: docs/TUBE.md, "The fft_estimator's block handling".
"""

from __future__ import annotations

import math
import sys

from de_interfaces.msg import CapacitanceEstimate
from de_interfaces.msg import SampleBlock
from de_interfaces.msg import StrainEstimate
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
from de_node_common.stamps import set_stamp
from de_node_common.stamps import stamp_ns
from de_node_common.status import NodeStatus
from de_self_sensing.block_pairing import Block
from de_self_sensing.dynamic_sensing_model import DynamicSensingModel
from de_self_sensing.dynamic_sensing_model import SensingModelTracker
from de_self_sensing.fft_block_step import FftAnswer
from de_self_sensing.fft_block_step import FftBlockStep
from de_self_sensing.fft_estimator import FftEstimatorConfig
from de_self_sensing.fft_estimator import FftImpedanceEstimator
from de_self_sensing.impedance import EstimatorConfigError
from de_self_sensing.sensing_model import CubicSensingModel
from de_self_sensing.sensing_model import SensingModelError
from de_self_sensing.sliding_dft import SlidingDftConfig
from de_self_sensing.sliding_dft import SlidingDftEstimator


SLOW_ESTIMATES = 0.5  # s between estimates beyond which the node warns (too slow to control)


class FftEstimatorNode(Node):
    """Self-sensing by impedance at the probing frequency (tube paper)."""

    def __init__(self, **kwargs) -> None:
        super().__init__('fft_estimator', **kwargs)
        self._declare()
        p = {n: self.get_parameter(n).value for n in self._names}
        check_choice('estimator', p['estimator'], ('windowed', 'sliding'))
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
            bootstrap = None
            if p['estimator'] == 'sliding':
                estimator = SlidingDftEstimator(SlidingDftConfig(**common))
                if p['startup']:
                    bootstrap = FftImpedanceEstimator(windowed)
            else:
                estimator = FftImpedanceEstimator(windowed)
        except EstimatorConfigError as err:
            raise NodeParameterError(f'estimator parameters: {err}') from None
        self._model = self._sensing_model(p)
        self.status = NodeStatus(self)
        self.step = FftBlockStep(
            estimator, bootstrap,
            SensingModelTracker(self._model) if self._model is not None else None,
            self._model.length if self._model is not None else math.nan,
            BlockGuard(p['max_stamp_step'], p['stamp_resync_count'], p['sample_rate']),
            sample_rate=p['sample_rate'], max_hold=p['max_hold'],
            max_block_samples=p['max_block_samples'], count=self.status.count,
            log=self.get_logger())
        self.pairer = self.step.pairer
        self._pub_cap = self.create_publisher(CapacitanceEstimate, topics.CAPACITANCE, DATA_QOS)
        self._pub_strain = (self.create_publisher(StrainEstimate, topics.STRAIN, DATA_QOS)
                            if self._model is not None else None)
        # One message of each, refilled for every publish (publish serialises it at once),
        # its stamp too: no message construction per block. The strain fields not estimated
        # stay NaN.
        self._cap_msg = CapacitanceEstimate()
        self._strain_msg = StrainEstimate(strain_rate=math.nan, load_force=math.nan,
                                          charge=math.nan, energy=math.nan, covariance=[])
        step = self.step
        self.create_subscription(
            SampleBlock, topics.VOLTAGE, lambda m: self._send(step.on_voltage(_block(m))),
            SAMPLE_INPUT_QOS)
        self.create_subscription(
            SampleBlock, topics.CURRENT, lambda m: self._send(step.on_current(_block(m))),
            SAMPLE_INPUT_QOS)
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


    def _send(self, answer: FftAnswer | None) -> None:
        """Publish what one block gave: its capacitance estimates, then its strain."""
        if answer is None:
            return
        msg = self._cap_msg
        for c in answer.capacitances:
            msg.last_index = c.last_index
            msg.capacitance = c.capacitance
            msg.resistance = c.resistance
            set_stamp(msg.header.stamp, c.stamp_ns)
            self._pub_cap.publish(msg)
        s = answer.strain
        if s is not None:
            out = self._strain_msg
            out.last_index = s.last_index
            out.displacement = s.displacement
            out.strain = s.strain
            out.capacitance = s.capacitance
            set_stamp(out.header.stamp, s.stamp_ns)
            self._pub_strain.publish(out)


def _block(msg: SampleBlock) -> Block:
    return Block(msg.first_index, msg.data, msg.sample_rate, stamp_ns(msg.header.stamp))


def main(args: list[str] | None = None) -> None:
    sys.exit(run_node(FftEstimatorNode, args))
