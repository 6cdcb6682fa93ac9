"""
The ``ekf_estimator`` node: the EKF self-sensing state and load estimator on topics.

Hoffstadt & Maas (2019), Section 3 and 5.2 (``papers/001_ecc4d4a109eb0710.txt``). A thin
shell around :mod:`de_self_sensing.ekf_filters`: it pairs the ``voltage`` and ``current`` blocks of
the same samples by ``first_index`` (either may arrive first), runs the filter over every
sample of the block and publishes one ``strain`` (``StrainEstimate``) per block, stamped with
the time of the block's last sample and carrying its stream index, as the lockstep rule asks.

``feedback`` chooses what the estimate is built from:

* ``estimate``: the EKF of stack Eq. (10)-(18) on the measured voltage and current (self-sensing);
* ``sensor``: the paper's sensor-based comparison, the charge from the current (stack
  stack Eq. 10) and the strain from the laser (``truth``), paired by the block's last index
  (:class:`de_self_sensing.sensor_based_estimator.SensorBasedEstimator`). Same output topic,
  so a controller does not know which one feeds it.

``estimator_variant`` chooses the self-sensing filter (``feedback: estimate``):

* ``paper``: the paper's four-state filter, the charge integrated from the current (stack
  Eq. 10) as a known input (:func:`de_self_sensing.ekf_filters.make_ekf`);
* ``charge_state``: the charge as a fifth state, corrected from the voltage while the load
  holds, zeta scheduled by the output misfit
  (:class:`de_self_sensing.charge_state_ekf.ChargeStateEkf`, issue 15); its settings are the
  ``charge_state.*`` parameters (:class:`de_self_sensing.charge_state_ekf.ChargeStateConfig`).
  ``implementation`` maps onto its two forms: ``auto`` (its kernel where numba is installed,
  else its numpy reference), ``compiled`` (the kernel, numba) and ``filterpy`` (the numpy
  reference: it has no filterpy form); ``unrolled`` is refused (its kernel runs compiled
  wherever numba is installed). ``feedback: sensor`` runs no EKF and refuses this variant.

The estimator's material model (:class:`de_self_sensing.stack_material.StackParameters`) is
set by read-only parameters of the same names (``youngs_modulus``, ``eta_e``, ``e1``,
``eta1``, ``volume``, ``mass``, ``z0``, ``tau_p``, ``c_p0``, ``r_s``, ``kappa``,
``n_layers``); their defaults are Table 1, so a graph that sets none keeps the paper's
numbers. They let the same filter run on another transducer with a model fitted to it (the
tube cross pairing, ``de_bringup.analysis.tube_ekf_fit``). A value outside its physical range stops
the node at start with a message that names the parameter.

Bad input never stops the node and never puts NaN into displacement, strain or energy:

* below q_p,min the core predicts without correcting (stack Eq. 15); the estimate is published and
  a throttled line says so;
* a block with NaN/inf samples, voltage and current of different lengths, or a sample rate
  other than the ``sample_rate`` parameter is not fed to the filter; it is answered with the
  held estimate (the last one published, or the initial state) so that the lockstep bench
  keeps going, and a throttled line says why;
* an empty block cannot be answered (it has no last index) and is dropped; a block longer
  than ``max_block_samples`` is refused before it is paired (``block_too_long``), not used
  and not answered;
* a gap in the stream indices (lost blocks, or a new index base after a resynchronisation)
  is counted (``stream_gap``) and the filter continues, but the current of the lost samples
  is missing from the charge (stack Eq. 10), and no later sample repairs an integral: the
  first block after the gap gives the charge again from its voltage, ``q_p = C_p v_p`` with
  the strain at rest under the estimated load
  (:meth:`de_self_sensing.ekf_filters.UnrolledEkf.resume_after_gap`); when that and the
  integral differ by more than ``gap_charge_tolerance`` the charge and the mechanical state
  are re-anchored there (``charge_reanchored``), else the integral is kept (a load change
  during the gap moves the voltage too, and the integral is then the better charge);
* real time: at start the node measures the filter's cost per block and per sample and says
  from what block size on it keeps up with ``sample_rate``; after the first 50 blocks it says
  how long they took against their sample time (a warning, counted as
  ``slower_than_real_time``, when it cannot keep up);
* every repeated log line is throttled and carries its count so far;
* stamps and indices are only the sender's claims, and they are this node's notion of time:
  each paired block's end (the stamp of its last sample, and its last stream index) is judged
  against the blocks accepted so far (:class:`de_node_common.stamp_guard.StampGuard`, one
  for the stamp, one for the index, both must accept). An end more than ``max_stamp_step``
  ahead (``max_stamp_step`` x ``sample_rate`` samples for the index), repeated or back is
  refused: counted (``stamp_refused`` / ``index_refused``), logged, not fed to the filter
  and not answered (a stamp 1e5 s ahead would reach the controller; an index far ahead would
  make every later block look "already answered", for good). ``stamp_resync_count`` refused
  blocks in a row, consistent with each other, are a new time base (a restarted bench),
  accepted and logged once. A last index beyond the uint64 range (``first_index`` near 2^64)
  is refused outright (:class:`de_node_common.stamp_guard.BlockGuard`).
"""

from __future__ import annotations

import dataclasses
import math
import sys
import time

from de_interfaces.msg import BenchTruth
from de_interfaces.msg import SampleBlock
from de_interfaces.msg import StrainEstimate
from de_node_common import jit
import numpy as np
from rcl_interfaces.msg import SetParametersResult
from rclpy.node import Node

from de_node_common import topics
from de_node_common.node_main import run_node
from de_node_common.params import check_choice
from de_node_common.params import declare_stamp_guard
from de_node_common.params import float_param
from de_node_common.params import int_param
from de_node_common.params import text_param
from de_node_common.qos import DATA_QOS
from de_node_common.qos import SAMPLE_INPUT_QOS
from de_node_common.stamp_guard import BlockGuard
from de_node_common.stamps import block_end_ns
from de_node_common.stamps import set_stamp
from de_node_common.status import NodeStatus
from de_models import stack as mat
from de_self_sensing.block_pairing import BlockPairer
from de_self_sensing.charge_state_ekf import ChargeStateConfig
from de_self_sensing.charge_state_ekf import ChargeStateEkf
from de_self_sensing.ekf_filters import CompiledEkf
from de_self_sensing.ekf_filters import EkfConfig
from de_self_sensing.ekf_filters import EkfError
from de_self_sensing.ekf_filters import EkfEstimate
from de_self_sensing.ekf_filters import FilterpyEkf
from de_self_sensing.ekf_filters import GapResume
from de_self_sensing.ekf_filters import IMPLEMENTATIONS
from de_self_sensing.ekf_filters import make_ekf
from de_self_sensing.sensor_based_estimator import SensorBasedEstimator
from de_models.stack import StackParameters


FEEDBACKS = ('estimate', 'sensor')
VARIANTS = ('paper', 'charge_state')
# the node's implementation -> ChargeStateEkf's (module docstring); 'unrolled' has none
CHARGE_STATE_IMPLEMENTATIONS = {'auto': 'auto', 'compiled': 'kernel', 'filterpy': 'reference'}


def _implementation_name(filt) -> str:
    """Which EKF runs, for the start-up line (auto resolves to one of the others)."""
    if isinstance(filt, ChargeStateEkf):
        if not filt.kernel:
            return 'numpy reference'
        return 'compiled with numba'  # _make_filter refuses the kernel without numba
    if isinstance(filt, CompiledEkf):
        return 'compiled with numba'
    if isinstance(filt, FilterpyEkf):
        return 'filterpy'
    if jit.AVAILABLE:
        return 'unrolled'
    return f'unrolled (numba unavailable: {jit.IMPORT_ERROR})'


LOG_THROTTLE = 2.0  # s between repeated log lines of one kind
TIMED_BLOCKS = 50  # blocks whose processing time is measured against their period

# The estimator's material model (StackParameters fields, read-only ROS parameters of the same
# names; defaults: Table 1, so a stack graph that does not set them keeps the paper's numbers):
# name -> description with unit and the Table 1 value.
MATERIAL = {
    'youngs_modulus': 'Y of the elastic tension stack Eq. (3), Pa, > 0 (Table 1: 1.08e6)',
    'eta_e': 'viscosity eta_E, Pa s, >= 0 (Table 1: 490)',
    'e1': 'Maxwell stiffness E_1, Pa, > 0 (Table 1: 155e3)',
    'eta1': 'Maxwell viscosity eta_1, Pa s, > 0 (Table 1: 1.7e3)',
    'volume': 'transducer volume V, m^3, > 0 (Table 1: 1.4e-6)',
    'mass': 'accelerated mass m_B, kg, > 0 (Table 1: 0.5e-3)',
    'z0': 'initial height z_0, m, > 0; displacement = strain z_0 (Table 1: 9.6e-3)',
    'tau_p': 'leakage time constant tau_p of stack Eq. (9)-(10), s, > 0 (Table 1: 24)',
    'c_p0': 'initial capacitance C_p,0 of stack Eq. (7), F, > 0 (Table 1: 6e-9)',
    'r_s': 'series resistance R_s of stack Eq. (12), ohm, >= 0 (Table 1: 135e3)',
    'kappa': 'capacitance exponent kappa of stack Eq. (7), 1, > 0 (text: 1.85)',
    'n_layers': 'number of layers N, >= 1 (Section 5.2: 192)',
}

# The charge-state filter's settings (ChargeStateConfig fields, read-only ROS parameters):
# name -> (field, description with unit, low, high).
CHARGE_STATE = {
    'charge_state.current_noise': (
        'current_noise', 'RMS noise sigma_i of one measured current sample, A: the charge '
        "state's process noise (tau_p (1 - a) sigma_i)^2 per sample (stack Eq. 10; bench: "
        '2e-6)', 1e-15, 1.0),
    'charge_state.initial_charge_std': (
        'initial_charge_std', 'standard deviation of the initial charge, C', 1e-18, 1.0),
    'charge_state.zeta_steady': (
        'zeta_steady', 'Q scaling zeta while the load holds, 1', 1e-12, 1e6),
    'charge_state.misfit_threshold': (
        'threshold', 'block-mean output misfit that marks a load change (zeta restarts at '
        'zeta_high), in units of its noise sqrt(R / n), 1', 1e-6, 1e6),
    'charge_state.zeta_settle': (
        'settle', "time constant of zeta's decay from zeta_high to zeta_steady after a "
        'load change, s', 1e-9, 1e6),
    'charge_state.charge_zeta': (
        'charge_zeta', 'the charge is corrected from the voltage only while zeta is at most '
        'this, 1', 1e-12, 1e6),
}

# Parameters that may change while running (they map onto EkfConfig fields).
LIVE_CONFIG = {
    'measurement_noise': 'measurement_noise',
    'zeta_low': 'zeta_low',
    'zeta_high': 'zeta_high',
    'zeta_switch_charge': 'zeta_switch_charge',
    'min_charge': 'min_charge',
}


class EkfEstimatorNode(Node):
    """EKF (or sensor-based) estimate of the stack's mechanical state, one per block."""

    def __init__(self, **kwargs) -> None:
        super().__init__('ekf_estimator', **kwargs)
        self._declare_parameters()
        p = {name: self.get_parameter(name).value for name in (
            'sample_rate', 'implementation', 'feedback', 'estimator_variant', 'initial_voltage',
            'max_stamp_step', 'stamp_resync_count', 'max_block_samples', 'gap_charge_tolerance',
            *LIVE_CONFIG)}
        # a refusal at start is one line: node_main.run_node prints the reason (exit 2)
        if p['implementation'] not in IMPLEMENTATIONS:
            msg = (f"implementation must be one of {', '.join(IMPLEMENTATIONS)}, "
                   f"got {p['implementation']!r}")
            raise ValueError(msg)
        if p['feedback'] not in FEEDBACKS:
            msg = f"feedback must be one of {', '.join(FEEDBACKS)}, got {p['feedback']!r}"
            raise ValueError(msg)
        self._variant = check_choice('estimator_variant', p['estimator_variant'], VARIANTS)
        self._charge_config = None  # the paper's filter
        if self._variant == 'charge_state':
            self._charge_config = self._charge_state_config()
            if p['feedback'] == 'sensor':
                msg = ('estimator_variant charge_state needs feedback estimate: feedback sensor '
                       'runs no EKF')
                raise ValueError(msg)
            if p['implementation'] not in CHARGE_STATE_IMPLEMENTATIONS:
                msg = ("implementation of estimator_variant charge_state must be one of "
                       f"{', '.join(CHARGE_STATE_IMPLEMENTATIONS)}, got {p['implementation']!r} "
                       '(its kernel runs compiled wherever numba is installed)')
                raise ValueError(msg)
        self._params = self._material()
        self._sample_rate = p['sample_rate']
        self._feedback = p['feedback']
        self._max_block = p['max_block_samples']
        self._gap_tolerance = p['gap_charge_tolerance']
        eps0, q0 = mat.rest_state(p['initial_voltage'], self._params)
        try:
            self._config = EkfConfig(
                sample_rate=self._sample_rate, initial_charge=q0,
                initial_state=(eps0, 0.0, 0.0, 0.0),
                **{field: p[name] for name, field in LIVE_CONFIG.items()})
        except EkfError as err:
            bad = [n for n in LIVE_CONFIG if f'EkfConfig.{LIVE_CONFIG[n]} ' in str(err)]
            msg = f'bad parameter {bad[0] if bad else "?"}: {err}'
            raise EkfError(msg) from None
        if self._feedback == 'estimate':
            self._ekf = self._make_filter(self._config, p['implementation'])
            p['running'] = f'{self._variant}, {_implementation_name(self._ekf)}'
            self._sensor = None
        else:
            self._ekf = None
            self._sensor = SensorBasedEstimator(self._params, self._sample_rate, q0)
        # the outgoing message; between publishes its values are the held estimate
        self._out = self._initial_message(eps0, q0)
        # voltage and current by first index; in sensor mode current and truth by last index
        self.pairer = BlockPairer((topics.VOLTAGE, topics.CURRENT)
                                  if self._feedback == 'estimate'
                                  else (topics.CURRENT, topics.TRUTH))
        self._next_index = 0  # stream index of the first sample not yet answered
        # the block stream's time: the end (stamp, ns; last index, samples) of the last block
        # accepted; a block is used only when both guards accept it
        self._guard = BlockGuard(p['max_stamp_step'], p['stamp_resync_count'], self._sample_rate)
        self._index_resynced = False  # the last accepted block took a new index base
        self._check_charge = False  # the next block checks the charge against the voltage
        self.blocks = 0  # blocks answered
        self.refused = 0  # blocks answered with the held estimate
        self.refused_blocks = 0  # blocks refused for their stamp or index (not answered)
        self.status = NodeStatus(self)
        self.gaps = 0  # stream gaps seen
        self.reanchors = 0  # gaps after which the charge was re-anchored from the voltage
        # real-time capability: filter cost per block (a + b n, s) measured at start, and the
        # wall time spent on the first TIMED_BLOCKS blocks against their sample time
        self.cost = self._measure_cost(p['implementation']) if self._ekf is not None else None
        self._timed = [0, 0.0, 0]  # blocks, wall s spent, samples
        self.unobservable = 0  # blocks whose last sample was not corrected (stack Eq. 15)
        self.divergences = 0  # filter restarts after a non-physical state

        self._pub = self.create_publisher(StrainEstimate, topics.STRAIN, DATA_QOS)
        if self._feedback == 'estimate':
            self.create_subscription(SampleBlock, topics.VOLTAGE, self._on_voltage,
                                     SAMPLE_INPUT_QOS)
        else:
            self.create_subscription(BenchTruth, topics.TRUTH, self._on_truth, DATA_QOS)
        self.create_subscription(SampleBlock, topics.CURRENT, self._on_current,
                                 SAMPLE_INPUT_QOS)
        self.add_on_set_parameters_callback(self._on_set_parameters)
        self.get_logger().info(
            f'feedback {self._feedback}'
            + (f' (EKF {p["running"]})' if self._feedback == 'estimate' else '')
            + f', {self._sample_rate:g} Hz, q_p,min {self._config.min_charge:g} C, '
            f'zeta {self._config.zeta_low:g} -> {self._config.zeta_high:g} above '
            f'{self._config.zeta_switch_charge:g} C'
            + (self._charge_state_line() if self._charge_config is not None else '')
            + f'; C_p,0 {self._params.c_p0:g} F, kappa '
            f'{self._params.kappa:g}, Y {self._params.youngs_modulus:g} Pa, z_0 '
            f'{self._params.z0:g} m')
        if self.cost is not None:
            self._say_cost()

    # -- parameters --------------------------------------------------------------------
    def _charge_state_config(self) -> ChargeStateConfig:
        """The charge-state filter's settings from the ``CHARGE_STATE`` parameters (read once)."""
        return ChargeStateConfig(**{field: self.get_parameter(name).value
                                    for name, (field, *_) in CHARGE_STATE.items()})

    def _charge_state_line(self) -> str:
        """The charge-state settings for the start-up line."""
        c = self._charge_config
        return (f', then {c.zeta_steady:g} with time constant {c.settle:g} s after a misfit '
                f'above {c.threshold:g}, charge corrected at zeta <= {c.charge_zeta:g}, '
                f'current noise {c.current_noise:g} A')

    def _make_filter(self, config: EkfConfig, implementation: str):
        """The EKF of ``estimator_variant`` on ``config`` and the estimator's material model."""
        if self._charge_config is None:
            return make_ekf(config, self._params, implementation=implementation)
        kind = CHARGE_STATE_IMPLEMENTATIONS[implementation]
        if kind == 'kernel' and not jit.AVAILABLE:
            msg = f'the compiled charge-state EKF needs numba: {jit.IMPORT_ERROR}'
            raise EkfError(msg)
        return ChargeStateEkf(config, self._charge_config, self._params, implementation=kind)

    def _material(self) -> StackParameters:
        """
        The estimator's StackParameters from the ``MATERIAL`` parameters (read once).

        :raises ValueError: a value out of its physical range; the message names the parameter.
        """
        values = {name: self.get_parameter(name).value for name in MATERIAL}
        try:
            return StackParameters(**values)
        except mat.MaterialError as err:
            bad = [n for n in MATERIAL if f'StackParameters.{n} ' in str(err)]
            name = bad[0] if bad else '?'
            msg = f'bad parameter {name} = {values.get(name)!r}: {err}'
            raise ValueError(msg) from None

    def _declare_parameters(self) -> None:
        d = self.declare_parameter
        cfg = EkfConfig()
        table1 = StackParameters()
        for name, description in MATERIAL.items():
            d(name, getattr(table1, name), text_param(description))
        d('sample_rate', cfg.sample_rate, float_param(
            'sample rate f_DSP of voltage and current, Hz; a block with another rate is '
            'refused', 1.0, 1.0e7, read_only=True))
        d('implementation', 'auto', text_param(
            "EKF implementation: 'auto' (compiled where numba is installed, else unrolled), "
            "'compiled' (numba), 'unrolled' (the same recursion in Python) or 'filterpy' (the "
            'reference); all give the same trajectory (compiled and unrolled bit for bit); '
            "estimator_variant charge_state: 'auto', 'compiled' (its kernel) or 'filterpy' (its "
            "numpy reference), 'unrolled' refused"))
        d('feedback', 'estimate', text_param(
            "'estimate': self-sensing EKF on voltage and current; 'sensor': the sensor-based "
            'comparison, strain from the laser (truth topic)'))
        d('estimator_variant', 'paper', text_param(
            "self-sensing filter: 'paper' (four states, the charge integrated from the current, "
            "stack Eq. 10) or 'charge_state' (the charge a fifth state, corrected from the "
            "voltage while the load holds; settings charge_state.*); feedback estimate only"))
        charge = ChargeStateConfig()
        for name, (field, description, low, high) in CHARGE_STATE.items():
            d(name, getattr(charge, field), float_param(
                f'{description} (estimator_variant charge_state only)', low, high))
        d('initial_voltage', 0.0, float_param(
            'voltage across C_p at the first sample, V (the stack at rest, unloaded, at its '
            'static strain; match the bench)', 0.0, 1.0e4, read_only=True))
        d('measurement_noise', cfg.measurement_noise, float_param(
            'measurement noise R of y = v_DE - R_s i_DE, V^2 (Table 1: 4)',
            1e-9, 1e9, read_only=False))
        d('zeta_low', cfg.zeta_low, float_param(
            'Q scaling zeta up to zeta_switch_charge, 1 (Section 5.2: 1e-3)',
            1e-12, 1e6, read_only=False))
        d('zeta_high', cfg.zeta_high, float_param(
            'Q scaling zeta above zeta_switch_charge, 1 (Section 5.2: 1)',
            1e-12, 1e6, read_only=False))
        d('zeta_switch_charge', cfg.zeta_switch_charge, float_param(
            'charge above which zeta_high applies, C (Section 5.2: 5e-6)',
            0.0, 1.0, read_only=False))
        d('min_charge', cfg.min_charge, float_param(
            'q_p,min, C: below it the filter predicts without correcting (stack Eq. 15)',
            0.0, 1.0, read_only=False))
        # the block's end: its stamp, and its stream index (max_stamp_step x sample_rate)
        declare_stamp_guard(self, 0.1, 'block end', 'stack: 50 us to 1 ms')
        d('max_block_samples', 65536, int_param(
            'longest block accepted, samples; a longer one is refused and counted '
            '(block_too_long), not used and not answered', 1, 10_000_000))
        d('gap_charge_tolerance', 0.05, float_param(
            'after lost samples: largest relative difference between the charge integrated '
            'across the gap and the charge the voltage gives at rest (stack Eq. 10, 12, 19) that '
            'keeps the integral, 1 (0: always re-anchor; 0.05 ~ 2.7 % strain at kappa 1.85)',
            0.0, 1.0))

    def _on_set_parameters(self, params) -> SetParametersResult:
        changes = {LIVE_CONFIG[p.name]: p.value for p in params if p.name in LIVE_CONFIG}
        if not changes:
            return SetParametersResult(successful=True)
        try:
            config = dataclasses.replace(self._config, **changes)
        except EkfError as err:
            return SetParametersResult(successful=False, reason=str(err))
        if config.zeta_low > config.zeta_high:
            return SetParametersResult(
                successful=False,
                reason=f'zeta_low ({config.zeta_low:g}) must not exceed zeta_high '
                       f'({config.zeta_high:g})')
        self._config = config
        if self._ekf is not None:
            self._ekf.config = config  # read by every step_block; the state is kept
        return SetParametersResult(successful=True)

    # -- inputs --------------------------------------------------------------------------
    def _on_voltage(self, block: SampleBlock) -> None:
        if self._usable(block, topics.VOLTAGE):
            self._offer(topics.VOLTAGE, block.first_index, block, len(block.data))

    def _on_current(self, block: SampleBlock) -> None:
        if not self._usable(block, topics.CURRENT):
            return
        if self._feedback == 'sensor':
            last = block.first_index + len(block.data) - 1
            self._offer(topics.CURRENT, last, block, len(block.data))
        else:
            self._offer(topics.CURRENT, block.first_index, block, len(block.data))

    def _on_truth(self, truth: BenchTruth) -> None:
        # The truth of a block carries its last index; it is matched to the current block
        # whose samples end there (keyed by last index in sensor mode).
        self._offer(topics.TRUTH, truth.last_index, truth, None)

    def _offer(self, topic: str, key: int, block, samples: int | None) -> None:
        # an index the stream has passed is judged when the pair is complete (_accept): a
        # restarted stream must be able to pair its blocks to be recognised
        got = self.pairer.offer(topic, key, block, samples)
        if got.dropped is not None:
            lost = got.dropped
            where = 'ending at' if self._feedback == 'sensor' else 'at index'
            n = self.status.count('block_dropped', f'{lost.side}: no partner {where} {lost.key}')
            self.get_logger().warning(
                f'{lost.side}: no partner for the block {where} {lost.key}: dropped '
                f'({n} so far)', throttle_duration_sec=LOG_THROTTLE)
        if got.pair is None:
            return
        if self._feedback == 'sensor':
            self._sensor_block(key, *got.pair)
            return
        started = time.perf_counter()
        self._estimate_block(key, *got.pair, got.mismatch)
        self._time_block(time.perf_counter() - started, len(got.pair[1].data))

    def _usable(self, block: SampleBlock, topic: str) -> bool:
        if not block.data:
            n = self.status.count('block_dropped', f'{topic}: empty block')
            self.get_logger().warning(f'{topic}: empty block at index {block.first_index} '
                                      f'dropped (it has no last sample to answer; {n} so far)',
                                      throttle_duration_sec=LOG_THROTTLE)
            return False
        if len(block.data) > self._max_block:
            # refused before it is paired or converted: a 1e6-sample block would hold the
            # filter for seconds and claim an end far ahead of the stream
            self.refused_blocks += 1
            n = self.status.count('block_too_long', f'{topic}: {len(block.data)} samples')
            self.get_logger().error(
                f'{topic}: block of {len(block.data)} samples at index {block.first_index} '
                f'refused: longer than max_block_samples {self._max_block} ({n} so far); not '
                'used, not answered', throttle_duration_sec=LOG_THROTTLE)
            return False
        return True

    # -- estimation ------------------------------------------------------------------------
    def _estimate_block(self, index: int, v_msg: SampleBlock, i_msg: SampleBlock,
                        mismatch: str | None) -> None:
        n = len(i_msg.data)
        last = index + n - 1
        reason = self._refusal(v_msg, i_msg) or mismatch
        if reason is not None:
            # Answer with the longer block's end, so the lockstep bench is served.
            longer = v_msg if len(v_msg.data) >= n else i_msg
            last = index + len(longer.data) - 1
            end_ns = block_end_ns(longer)
            if self._accept(last, end_ns):
                self._answer_held(last, end_ns, reason)
            return
        end_ns = block_end_ns(i_msg)
        if not self._accept(last, end_ns):
            return
        v = np.asarray(v_msg.data, dtype=float)
        i = np.asarray(i_msg.data, dtype=float)
        if not (np.all(np.isfinite(v)) and np.all(np.isfinite(i))):
            self._answer_held(last, end_ns, 'non-finite voltage or current samples')
            return
        missing = self._check_gap(index)
        if missing is None and self._check_charge:
            missing = 0  # after a divergence: is the charge still what the voltage says?
        if missing is not None:
            try:
                resumed = self._ekf.resume_after_gap(v, i, missing, self._gap_tolerance)
            except mat.MaterialError as err:
                # samples no rest state explains (100 V with 50 mA through R_s is -6.6 kV
                # across C_p): held, and the next block is checked again
                self._check_charge = True
                self._answer_held(last, end_ns, f'no rest state gives this block: {err}')
                return
            self._check_charge = False
            self._resume(resumed, last)
        try:
            est = self._ekf.step_block(v, i)
        except EkfError as err:  # the checks above should make this unreachable
            self._answer_held(last, end_ns, str(err))
            return
        why = self._ekf.diverged()
        if why:
            # Divergence: restart the mechanics from the initial state (the charge is measured
            # and kept), answer with the held estimate, and say so. A charge that disagrees
            # with the voltage (lost samples) would diverge again: the next block checks it.
            self.divergences += 1
            n = self.status.count('divergence', why)
            self.get_logger().error(f'filter diverged at index {last} ({why}): state and '
                                    f'covariance restarted, charge kept ({n} so far)',
                                    throttle_duration_sec=LOG_THROTTLE)
            self._ekf.reset_state()
            self._check_charge = True
            self._answer_held(last, end_ns, f'filter diverged: {why}')
            return
        self._publish(est, last, end_ns)

    def _sensor_block(self, last: int, i_msg: SampleBlock, truth: BenchTruth) -> None:
        stamp = block_end_ns(i_msg)
        if not self._accept(last, stamp):
            return
        reason = self._refusal(None, i_msg)
        if reason is None and not (math.isfinite(truth.strain) and truth.strain < 1.0):
            reason = f'laser strain {truth.strain!r} is not a finite strain < 1'
        if reason is None:
            i = np.asarray(i_msg.data, dtype=float)
            if not np.all(np.isfinite(i)):
                reason = 'non-finite current samples'
        if reason is not None:
            self._answer_held(last, stamp, reason)
            return
        if self._check_gap(i_msg.first_index) is not None:
            self.get_logger().warning(
                f'block ending at {last}: the charge is integrated across the gap (feedback '
                'sensor has no voltage to re-anchor it from)', throttle_duration_sec=LOG_THROTTLE)
        est = self._sensor.step_block(i, float(truth.strain))
        self._publish(est, last, stamp)

    def _accept(self, last: int, stamp_ns: int) -> bool:
        """Judge a block's end (last index, stamp in ns) against the stream; False: refused."""
        verdict = self._guard.check(stamp_ns, last)
        log = self.get_logger()
        # kept until an accepted block is fed to the filter (_check_gap)
        self._index_resynced = self._index_resynced or verdict.index_resynced
        if verdict.accepted:
            if verdict.resync:
                self.status.count('stamp_resync', verdict.resync)
                log.warning(f'block ending at {last}: {verdict.resync}')
            return True
        # only the refusing guard records it: the other's time stays where it was
        self.refused_blocks += 1
        for name, reason in verdict.refusals:
            n = self.status.count(f'{name}_refused', f'block ending at {last}: {reason}')
            log.warning(f'block ending at {last} refused ({n} by {name} so far): {reason}; '
                        'not used, not answered', throttle_duration_sec=LOG_THROTTLE)
        return False

    def _refusal(self, v_msg: SampleBlock | None, i_msg: SampleBlock) -> str | None:
        for msg in (v_msg, i_msg):
            if msg is not None and not math.isclose(msg.sample_rate, self._sample_rate,
                                                    rel_tol=1e-9):
                return (f'block sample rate {msg.sample_rate:g} Hz differs from the '
                        f'sample_rate parameter {self._sample_rate:g} Hz')
        return None

    def _check_gap(self, first_index: int) -> int | None:
        """
        Samples lost before ``first_index`` (0 for a new index base), or None: no gap.

        Call for an accepted block, before the filter sees it.
        """
        if self._index_resynced:  # a restarted stream: the charge so far is the old one's
            self._index_resynced = False
            self.gaps += 1
            n = self.status.count('stream_gap', f'new index base at {first_index}')
            self.get_logger().warning(
                f'stream restarted at index {first_index} ({n} gaps so far)',
                throttle_duration_sec=LOG_THROTTLE)
            return 0
        if first_index > self._next_index:
            self.gaps += 1
            n = self.status.count('stream_gap',
                                  f'samples {self._next_index}..{first_index - 1} lost')
            self.get_logger().warning(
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
        n = self.status.count('charge_reanchored',
                              f'{resume.integrated:.4g} C -> {resume.measured:.4g} C')
        after = (f'after {resume.missing} lost samples' if resume.missing
                 else 'on a new index base or after a divergence')
        self.get_logger().warning(
            f'block ending at {last}: charge re-anchored from the measured voltage {after} '
            f'({n} so far): the integral gave '
            f'{resume.integrated:.4g} C, the voltage at rest {resume.measured:.4g} C '
            '(stack Eq. 10, 12)', throttle_duration_sec=LOG_THROTTLE)

    def _publish(self, est: EkfEstimate, last: int, stamp_ns: int) -> None:
        if not all(math.isfinite(x) for x in (est.strain, est.displacement, est.energy)):
            self._answer_held(last, stamp_ns, 'the filter produced a non-finite state')
            return
        if not est.observable:
            self.unobservable += 1
            n = self.status.count('unobservable')
            self.get_logger().info(
                f'charge {est.charge:.3g} C below q_p,min {self._config.min_charge:g} C '
                f'(stack Eq. 15): predicting without correction ({n} blocks so far)',
                throttle_duration_sec=5.0)
        msg = self._out  # refilled: its values become the held estimate
        msg.displacement = est.displacement
        msg.strain = est.strain
        msg.strain_rate = est.strain_rate
        msg.load_force = est.load_force
        msg.charge = est.charge
        msg.energy = est.energy
        msg.capacitance = est.capacitance
        msg.covariance = est.covariance.ravel().tolist()
        self._send(last, stamp_ns)

    def _answer_held(self, last: int, stamp_ns: int, reason: str) -> None:
        self.refused += 1
        n = self.status.count('block_answered_held', reason)
        self.get_logger().warning(f'block ending at {last} not used ({reason}): answered with '
                                  f'the held estimate ({n} so far)',
                                  throttle_duration_sec=LOG_THROTTLE)
        self._send(last, stamp_ns)

    def _send(self, last: int, stamp_ns: int) -> None:
        """
        Publish the outgoing message, whose values are the newest good estimate (or the
        initial one), for the block ending at ``last`` (stamp ``stamp_ns``). One message is
        refilled for every block (publish serialises it at once): building one per block
        cost 8 us, twice per block before.
        """
        msg = self._out
        msg.last_index = last
        set_stamp(msg.header.stamp, stamp_ns)
        self._next_index = last + 1  # the index guard keeps last increasing (but for a resync)
        self.blocks += 1
        self._pub.publish(msg)

    def _initial_message(self, eps0: float, q0: float) -> StrainEstimate:
        prm = self._params
        c_p = float(mat.capacitance(eps0, prm))
        cov = (np.diag(self._config.initial_covariance).ravel().tolist()
               if self._feedback == 'estimate' else [])
        return StrainEstimate(
            displacement=eps0 * prm.z0, strain=eps0,
            strain_rate=0.0 if self._feedback == 'estimate' else math.nan,
            load_force=0.0, charge=q0, energy=float(mat.energy_from_charge(q0, eps0, prm)),
            capacitance=c_p,
            covariance=cov)


    # -- real-time capability ------------------------------------------------------------
    def _measure_cost(self, implementation: str) -> tuple[float, float]:
        """
        The filter's wall time per block, ``a + b n`` for n samples: (a, b) in s, measured.

        On a scratch filter of this configuration, charged (every sample corrected: the
        dearer path), over blocks of 1 and 256 samples, the best of a few runs each.
        """
        cfg = dataclasses.replace(self._config, initial_charge=1.0e-5)
        scratch = self._make_filter(cfg, implementation)
        volts = 1.0e-5 / float(mat.capacitance(cfg.initial_state[0], self._params))
        best = {}
        for n, runs in ((1, 30), (256, 5)):
            v, i = np.full(n, volts), np.zeros(n)
            times = []
            for _ in range(runs):
                t0 = time.perf_counter()
                scratch.step_block(v, i)
                times.append(time.perf_counter() - t0)
            best[n] = min(times)
        per_sample = max((best[256] - best[1]) / 255.0, 1e-9)
        return max(best[1] - per_sample, 0.0), per_sample

    def _say_cost(self) -> None:
        """One start-up line: can the filter keep up with the sample rate, from what block on."""
        per_block, per_sample = self.cost
        period = 1.0 / self._sample_rate
        head = (f'real-time capability at {self._sample_rate:g} Hz: the filter takes '
                f'{per_block * 1e6:.0f} us per block + {per_sample * 1e6:.2f} us per sample '
                f'(sample period {period * 1e6:.3g} us)')
        if per_sample >= period:
            self.get_logger().warning(
                f'{head}: it cannot keep up in real time at any block size (lockstep only: '
                'in real time blocks are lost, and the charge is re-anchored after each gap)')
            return
        smallest = math.ceil(per_block / (period - per_sample))
        self.get_logger().info(
            f'{head}: it keeps up with blocks of at least {max(smallest, 1)} samples (the '
            f'filter alone; the first {TIMED_BLOCKS} blocks measure it with the messages)')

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
        busy, span = timed[1], timed[2] / self._sample_rate
        line = (f'the first {TIMED_BLOCKS} blocks ({timed[2] // TIMED_BLOCKS} samples each on '
                f'average) took {busy / TIMED_BLOCKS * 1e3:.3g} ms each to process against '
                f'{span / TIMED_BLOCKS * 1e3:.3g} ms of samples ({100.0 * busy / span:.0f} % '
                'of real time)')
        if busy > span:
            self.status.count('slower_than_real_time', line)
            self.get_logger().warning(
                f'{line}: this estimator cannot keep up in real time at this rate and block '
                'size (fine in lockstep; in real time blocks are lost, and the charge is '
                're-anchored after each gap)')
        else:
            self.get_logger().info(line)


def main(args: list[str] | None = None) -> None:
    sys.exit(run_node(EkfEstimatorNode, args))
