"""
The ``ekf_estimator`` node: the EKF self-sensing state and load estimator on topics.

Stack paper, Section 3 and 5.2: ``voltage`` and ``current`` blocks (``feedback: sensor``:
``current`` and ``truth``) in, one ``strain`` per block out, by the per-block policy of
:class:`~de_self_sensing.ekf_block_step.EkfBlockStep`; the material parameters default to
Table 1. The rules: docs/STACK.md, "The ekf_estimator's block handling".
"""

from __future__ import annotations

import sys

from de_interfaces.msg import BenchTruth
from de_interfaces.msg import SampleBlock
from de_interfaces.msg import StrainEstimate
from rcl_interfaces.msg import SetParametersResult
from rclpy.node import Node

from de_node_common import topics
from de_node_common.node_main import run_node
from de_node_common.params import declare_stamp_guard
from de_node_common.params import float_param
from de_node_common.params import int_param
from de_node_common.params import text_param
from de_node_common.qos import DATA_QOS
from de_node_common.qos import SAMPLE_INPUT_QOS
from de_node_common.stamps import set_stamp
from de_node_common.stamps import stamp_ns
from de_node_common.status import NodeStatus
from de_self_sensing import ekf_setup
from de_models import stack as mat
from de_self_sensing.block_pairing import Block
from de_self_sensing.charge_state_ekf import ChargeStateConfig
from de_self_sensing.ekf_block_step import StrainAnswer
from de_self_sensing.ekf_config import EkfConfig
from de_self_sensing.ekf_config import EkfEstimate
from de_models.stack import StackParameters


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

def _block(msg: SampleBlock) -> Block:
    return Block(msg.first_index, msg.data, msg.sample_rate, stamp_ns(msg.header.stamp))


class EkfEstimatorNode(Node):
    """EKF (or sensor-based) estimate of the stack's mechanical state, one per block."""

    def __init__(self, **kwargs) -> None:
        super().__init__('ekf_estimator', **kwargs)
        self._declare_parameters()
        p = {name: self.get_parameter(name).value for name in (
            'sample_rate', 'implementation', 'feedback', 'estimator_variant', 'initial_voltage',
            'max_stamp_step', 'stamp_resync_count', 'max_block_samples', 'gap_charge_tolerance',
            *ekf_setup.LIVE_CONFIG)}
        # a refusal at start is one line: node_main.run_node prints the reason (exit 2)
        self._variant = ekf_setup.check_choices(p['implementation'], p['feedback'],
                                                p['estimator_variant'])
        self._charge_config = (self._charge_state_config() if self._variant == 'charge_state'
                               else None)
        self._params = self._material()
        self.status = NodeStatus(self)
        self.step = step = ekf_setup.build_step(p, self._params, self._charge_config,
                                                count=self.status.count, log=self.get_logger())
        self._ekf, self.pairer = step.filter, step.pairer
        self.cost = step.cost
        # the outgoing message, refilled for every block; between publishes its values are
        # the held estimate
        self._out = StrainEstimate()
        self._fill(step.initial)
        self._pub = self.create_publisher(StrainEstimate, topics.STRAIN, DATA_QOS)
        if p['feedback'] == 'estimate':
            self.create_subscription(
                SampleBlock, topics.VOLTAGE,
                lambda m: self._send(step.on_voltage(_block(m))), SAMPLE_INPUT_QOS)
        else:
            self.create_subscription(
                BenchTruth, topics.TRUTH,
                lambda m: self._send(step.on_truth(m.last_index, m.strain)), DATA_QOS)
        self.create_subscription(SampleBlock, topics.CURRENT,
                                 lambda m: self._send(step.on_current(_block(m))),
                                 SAMPLE_INPUT_QOS)
        self.add_on_set_parameters_callback(self._on_set_parameters)
        self.get_logger().info(ekf_setup.start_line(step, self._params, self._variant,
                                                    self._charge_config))
        if self.cost is not None:
            ekf_setup.say_cost(self.cost, p['sample_rate'], self.get_logger())

    # the step's counters, read by tests and tools
    blocks = property(lambda self: self.step.blocks)
    refused = property(lambda self: self.step.refused)
    refused_blocks = property(lambda self: self.step.refused_blocks)
    gaps = property(lambda self: self.step.gaps)
    reanchors = property(lambda self: self.step.reanchors)
    unobservable = property(lambda self: self.step.unobservable)
    divergences = property(lambda self: self.step.divergences)

    # -- parameters --------------------------------------------------------------------
    def _charge_state_config(self) -> ChargeStateConfig:
        """The charge-state filter's settings from the ``CHARGE_STATE`` parameters (read once)."""
        return ChargeStateConfig(**{field: self.get_parameter(name).value
                                    for name, (field, *_) in CHARGE_STATE.items()})

    def _material(self) -> StackParameters:
        """The material model from the ``MATERIAL`` parameters; a bad value raises naming it."""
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
        live = ekf_setup.LIVE_CONFIG
        changes = {live[p.name]: p.value for p in params if p.name in live}
        if not changes:
            return SetParametersResult(successful=True)
        reason = self.step.reconfigure(**changes)
        if reason is not None:
            return SetParametersResult(successful=False, reason=reason)
        return SetParametersResult(successful=True)

    # -- output --------------------------------------------------------------------------
    def _fill(self, est: EkfEstimate) -> None:
        """Refill the outgoing message with ``est``: it becomes the held estimate."""
        msg = self._out
        msg.displacement = est.displacement
        msg.strain = est.strain
        msg.strain_rate = est.strain_rate
        msg.load_force = est.load_force
        msg.charge = est.charge
        msg.energy = est.energy
        msg.capacitance = est.capacitance
        msg.covariance = est.covariance.ravel().tolist()

    def _send(self, answer: StrainAnswer | None) -> None:
        """Publish the answer of one input (one message, refilled: publish serialises it)."""
        if answer is not None:
            if answer.estimate is not None:
                self._fill(answer.estimate)
            msg = self._out
            msg.last_index = answer.last_index
            set_stamp(msg.header.stamp, answer.stamp_ns)
            self._pub.publish(msg)
        self.step.published()


def main(args: list[str] | None = None) -> None:
    sys.exit(run_node(EkfEstimatorNode, args))
