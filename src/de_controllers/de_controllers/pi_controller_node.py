"""
The ``pi_controller`` node: PI displacement (or strain) control of a voltage-driven stage.

Tube paper Sec. IV (Fig. 8). A shell over :class:`de_controllers.pi_loop.PiLoop`. ``feedback``:
``estimate`` (``strain`` of the claimed ``estimator``), ``sensor`` (``truth``) or ``none``
(each ``voltage`` block answered with the VOLTAGE setpoint in force). One VOLTAGE command per
measurement; refusals on ``/diagnostics``; at stop 0 V, then nothing. Notes: docs/TUBE.md.
"""

from __future__ import annotations

import math
import sys
import time

from de_interfaces.msg import ActuatorCommand
from de_interfaces.msg import BenchTruth
from de_interfaces.msg import SampleBlock
from de_interfaces.msg import Setpoint
from de_interfaces.msg import StrainEstimate
from rcl_interfaces.msg import SetParametersResult
from rclpy.clock import Clock
from rclpy.clock import ClockType
from rclpy.node import Node

from de_controllers.pi import PiConfig
from de_controllers.pi import PiConfigError
from de_controllers.pi_loop import config_from_parameters
from de_controllers.pi_loop import feed_forward_from
from de_controllers.pi_loop import PiLoop
from de_controllers.pi_loop import VoltageCommand
from de_controllers.setpoint_queue import SetpointQueue
from de_node_common import topics
from de_node_common.claimed_subscription import ClaimedSubscription
from de_node_common.measurement_gate import MeasurementGate
from de_node_common.node_main import run_node
from de_node_common.params import check_choice
from de_node_common.params import declare_stamp_guard
from de_node_common.params import float_param
from de_node_common.params import NodeParameterError
from de_node_common.params import text_param
from de_node_common.qos import DATA_QOS
from de_node_common.qos import SETPOINT_QOS
from de_node_common.safe_output import CommandOutput
from de_node_common.stamps import block_end_ns
from de_node_common.stamps import set_stamp
from de_node_common.stamps import stamp_ns
from de_node_common.status import NodeStatus

_BIG = 1.0e12
# Parameters that make up the PiConfig (live changes rebuild it).
_PI_NAMES = ('kp', 'ki', 'output_min', 'output_max', 'rate_limit', 'anti_windup', 'kaw',
             'setpoint_weight')


class PiControllerNode(Node):
    """PI on the self-sensed (or laser) displacement; 0 V, then nothing, when it stops."""

    def __init__(self, **kwargs) -> None:
        super().__init__('pi_controller', **kwargs)
        self._declare()
        p = {n: self.get_parameter(n).value for n in self._names}
        self._feedback = check_choice('feedback', p['feedback'], ('estimate', 'sensor', 'none'))
        self._track = check_choice('quantity', p['quantity'], ('displacement', 'strain'))
        if p['setpoint_min'] >= p['setpoint_max']:
            msg = (f'parameter setpoint_min ({p["setpoint_min"]:g}) must be < setpoint_max '
                   f'({p["setpoint_max"]:g})')
            raise NodeParameterError(msg)
        if self._feedback == 'none':
            quantity, limits = Setpoint.VOLTAGE, (p['output_min'], p['output_max'])
        else:
            quantity = Setpoint.DISPLACEMENT if self._track == 'displacement' else Setpoint.STRAIN
            limits = (p['setpoint_min'], p['setpoint_max'])
        timeout = p['measurement_timeout'] if self._feedback != 'none' else 0.0
        self.loop = PiLoop(
            self._pi_config(p), SetpointQueue({quantity: limits}),
            MeasurementGate(round(p['max_stamp_step'] * 1e9), p['stamp_resync_count'], timeout),
            open_loop=self._feedback == 'none', feed_forward=self._feed_forward(p),
            preview=p['preview'], sample_time=p['sample_time'])
        self.answered = 0
        self.held = 0
        self.status = NodeStatus(self)
        if timeout > 0.0:
            self.create_timer(min(timeout / 4.0, 0.25), self._watchdog,
                              clock=Clock(clock_type=ClockType.STEADY_TIME))
        self._output = CommandOutput(self)
        # one command, refilled for every publish (publish serialises it at once)
        self._cmd = ActuatorCommand(mode=ActuatorCommand.VOLTAGE)
        self.create_subscription(Setpoint, topics.SETPOINT, self._on_setpoint, SETPOINT_QOS)
        self._estimates = None
        if self._feedback == 'estimate':
            self._estimates = ClaimedSubscription(
                self, StrainEstimate, topics.STRAIN, self._on_measurement, DATA_QOS,
                claimed=p['estimator'], parameter='estimator', status=self.status)
        elif self._feedback == 'sensor':
            self.create_subscription(BenchTruth, topics.TRUTH, self._on_measurement, DATA_QOS)
        else:
            self.create_subscription(SampleBlock, topics.VOLTAGE, self._on_block, DATA_QOS)
        self.add_on_set_parameters_callback(self._on_set_parameters)
        self.get_logger().info(
            f'feedback {self._feedback}'
            + ('' if self._feedback == 'none' else f' on {self._track}')
            + f', kp {p["kp"]:g}, ki {p["ki"]:g}, output {p["output_min"]:g}..'
            f'{p["output_max"]:g} V')

    _names = ('feedback', 'quantity', *_PI_NAMES, 'setpoint_min', 'setpoint_max',
              'feed_forward', 'sample_time', 'measurement_timeout', 'preview',
              'max_stamp_step', 'stamp_resync_count', 'estimator')

    def _declare(self) -> None:
        d = self.declare_parameter
        d('feedback', 'estimate', text_param(
            'what is fed back: estimate (strain topic), sensor (truth topic, laser), none '
            '(open loop: VOLTAGE setpoints answer each voltage block)'))
        d('quantity', 'displacement', text_param(
            'tracked quantity: displacement (m) or strain (1); the gains are per its unit'))
        d('kp', 3.0e6, float_param('proportional gain, V per unit tracked (V/m)', 0.0, _BIG,
                                   read_only=False))
        d('ki', 2.0e7, float_param('integral gain, V/(unit s) (V/(m s))', 0.0, _BIG,
                                   read_only=False))
        d('output_min', 0.0, float_param('lowest command, V (>= 0 in closed loop: a DEA '
                                         'deforms with V^2, so below 0 V the loop reverses; '
                                         '|V| <= 3 kV, the stack converter\'s cut-off)',
                                         -3000.0, 3000.0, read_only=False))
        d('output_max', 2000.0, float_param('highest command, V (the tube paper: 2 kV; '
                                            '|V| <= 3 kV, the stack converter\'s cut-off)',
                                            -3000.0, 3000.0, read_only=False))
        d('rate_limit', 0.0, float_param('largest command slew, V/s (0: none)', 0.0, _BIG,
                                         read_only=False))
        d('anti_windup', 'back_calculation', text_param(
            'back_calculation, clamping (conditional integration) or none', read_only=False))
        d('kaw', -1.0, float_param('back-calculation gain, 1/s (-1: ki / kp)', -1.0, _BIG,
                                   read_only=False))
        d('setpoint_weight', 1.0, float_param(
            'b in kp (b r - y), 1; 0 makes setpoint steps bumpless', 0.0, 1.0, read_only=False))
        d('setpoint_min', 0.0, float_param('lowest accepted setpoint, m (or 1 for strain)',
                                           -_BIG, _BIG))
        d('setpoint_max', 0.01, float_param('highest accepted setpoint, m (or 1 for strain)',
                                            -_BIG, _BIG))
        d('feed_forward', [0.0], text_param(
            'static feed-forward V(r) = sum c_k r^k, V with r in the setpoint unit, ascending '
            'powers ([0.0]: none); de_calibrate fits it'))
        d('sample_time', 1.0 / 32.0, float_param(
            'dt of the first update, s (later: the stamp difference)', 1e-9, 3600.0))
        d('preview', 0.0, float_param(
            'answer the setpoint in force this long after the measurement, s (one block '
            'period: the block the command acts in; setpoints must be published that far '
            'ahead)', 0.0, 10.0))
        d('measurement_timeout', 2.0, float_param(
            'wall time without an accepted measurement after which 0 V is commanded, s '
            '(0: never)', 0.0, 3600.0))
        declare_stamp_guard(self, 1.0, 'measurement', 'tube: 31.25 ms')
        d('estimator', '', text_param(
            'node whose strain estimates are taken (relative names in this namespace); '
            "'': the first publisher heard, warned; every other's are ignored and counted"))

    def _pi_config(self, p: dict) -> PiConfig:
        check_choice('anti_windup', p['anti_windup'], ('back_calculation', 'clamping', 'none'))
        try:
            return config_from_parameters(p, closed_loop=self._feedback != 'none')
        except PiConfigError as err:
            raise NodeParameterError(f'PI parameters: {err}') from None

    @staticmethod
    def _feed_forward(p: dict):
        try:
            return feed_forward_from(p['feed_forward'])
        except PiConfigError as err:
            raise NodeParameterError(str(err)) from None

    def _on_set_parameters(self, params) -> SetParametersResult:
        changed = {q.name: q.value for q in params if q.name in _PI_NAMES}
        if not changed:
            return SetParametersResult(successful=True)
        p = {n: self.get_parameter(n).value for n in _PI_NAMES} | changed
        try:
            config = self._pi_config(p)
        except NodeParameterError as err:
            return SetParametersResult(successful=False, reason=str(err))
        self.loop.reconfigure(config)  # bumpless: continue from the applied output
        self.get_logger().info(f'PI parameters changed: {changed}')
        return SetParametersResult(successful=True)

    # -- input -------------------------------------------------------------------------
    def _on_setpoint(self, msg: Setpoint) -> None:
        reason = self.loop.on_setpoint(msg.quantity, msg.value, stamp_ns(msg.header.stamp))
        if reason is not None:
            self.status.count('setpoint_refused', reason)
            self.get_logger().warning(
                f'setpoint refused ({self.loop.setpoints.rejected} so far): {reason}',
                throttle_duration_sec=1.0)

    def _on_measurement(self, msg: StrainEstimate | BenchTruth) -> None:
        y = msg.displacement if self._track == 'displacement' else msg.strain
        self._answer(msg.last_index, stamp_ns(msg.header.stamp), y)

    def _on_block(self, block: SampleBlock) -> None:
        if not block.data or not block.sample_rate > 0.0:
            self.get_logger().warning('voltage: empty block ignored', throttle_duration_sec=1.0)
            return
        self._answer(block.first_index + len(block.data) - 1, block_end_ns(block), math.nan)

    # -- control -----------------------------------------------------------------------
    def _watchdog(self) -> None:
        command = self.loop.on_timer(time.monotonic_ns())
        if command is not None:
            timeout = self.loop.gate.timeout
            self.status.count('measurement_timeout', f'none for {timeout:g} s')
            self.get_logger().error(f'no measurement accepted for {timeout:g} s: commanding '
                                    '0 V until they return')
            self._publish(command, answer=False)

    def _answer(self, last_index: int, stamp: int, measurement: float) -> None:
        # time.monotonic_ns: CLOCK_MONOTONIC, the clock of rclpy's STEADY_TIME
        step = self.loop.on_measurement(last_index, stamp, measurement, time.monotonic_ns())
        if step.gate.stamp.reason or step.gate.resumed:
            self.loop.gate.report(step.gate, 'measurement', last_index,
                                  f'output held at {step.command.voltage:g} V', self.status,
                                  self.get_logger(), 1.0, 'control resumes from 0 V')
        if step.held:
            self.held += 1
            self.status.count('output_held', step.held)
            self.get_logger().warning(f'output held at {step.command.voltage:g} V: {step.held}',
                                      throttle_duration_sec=1.0)
        self._publish(step.command)

    def _publish(self, command: VoltageCommand, answer: bool = True) -> None:
        cmd = self._cmd
        cmd.last_index = command.last_index
        cmd.voltage = command.voltage
        set_stamp(cmd.header.stamp, command.stamp_ns)
        self._output.publish(cmd)
        self.answered += answer

    def command_safe_output(self, reason: str) -> bool:
        """Command 0 V, then nothing (idempotent); whether every subscriber acknowledged."""
        return self._output.command_safe_output(reason, self.loop.gate.last_stamp)

    def destroy_node(self) -> None:
        if self._estimates is not None:
            self._estimates.close()
        super().destroy_node()


def main(args: list[str] | None = None) -> None:
    sys.exit(run_node(PiControllerNode, args))
