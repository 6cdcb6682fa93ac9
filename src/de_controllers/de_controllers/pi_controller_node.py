"""
The ``pi_controller`` node: PI displacement (or strain) control of a voltage-driven stage.

Paper: 000_5ecb031110125d4a.txt (the tube paper), Sec. IV (tube Fig. 8): the self-sensed
displacement is fed back to a PI controller (:mod:`de_controllers.pi`) whose output is the
high-voltage amplifier's input. One ``command`` (mode VOLTAGE) answers each measurement,
with its ``last_index`` and stamp. What is fed back is chosen by ``feedback``:

- ``estimate``: ``strain`` from a self-sensing estimator (the paper's scheme);
- ``sensor``: ``truth`` from the bench's laser sensor (the sensor-based baseline both
  papers compare with);
- ``none``: open loop. Each ``voltage`` block is answered with the VOLTAGE setpoint in force
  (:meth:`de_controllers.pi.PiController.open_loop`: clipped and rate limited like the PI
  output): the paper's open-loop runs (tube Table II) and the calibration run.

Setpoints (``setpoint``) apply from their stamp (DESIGN.md): the newest one not later than
the measurement being answered, or, with ``preview`` > 0, not later than that measurement's
stamp plus ``preview``. A command answering block k acts over block k + 1 (lockstep's one
block of latency), and setpoint sources publish ahead, so ``preview`` = one block period
lets the PI answer the setpoint of the block its command acts in (the two-degree-of-freedom
tube chain: ``preview`` plus the static ``feed_forward`` from the calibration). Refused
setpoints (not finite, the wrong quantity, out of ``setpoint_min``..``setpoint_max``) are
logged and counted; the one in force stays. Before the first setpoint, and for a measurement
that is not finite, the output is held and the integrator does not move. Gains and limits
can be changed live; the change is bumpless.

Stamps: a measurement's stamp is only its sender's claim, and the node has no clock of its
own (DESIGN.md), so each stamp is judged against the stream accepted so far
(:class:`de_node_common.stamp_guard.StampGuard`): one that advances by at most
``max_stamp_step`` is accepted; one that jumps further ahead, repeats the last or goes back is
refused, counted (``stamp_refused``) and answered with the held output, stamped with the
last accepted stamp: the PI, the setpoint queue and dt do not see it. ``stamp_resync_count``
refused stamps in a row that are consistent with each other are a new time base (a restarted
bench), accepted and logged once. dt of the PI comes from accepted stamps only.

Watchdog: with feedback ``estimate`` or ``sensor``, when no measurement has been accepted for
``measurement_timeout`` seconds of wall time (steady clock; refused ones do not count,
whatever their stamps say), the node commands 0 V (once, and says so), and the PI restarts
from 0 V when accepted measurements return (bumpless from the safe state); refused ones are
answered with that 0 V meanwhile. Counters of everything refused or held are published on
``~/status`` (:mod:`de_node_common.status`).

Stopping: :meth:`PiControllerNode.command_safe_output` commands 0 V and ends the output (no
command after it); ``run_node`` calls it on SIGINT, SIGTERM and an unhandled error, the
runner at the end of a run (:mod:`de_node_common.safe_output`).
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
from numpy.polynomial import Polynomial
from rcl_interfaces.msg import SetParametersResult
from rclpy.clock import Clock
from rclpy.clock import ClockType
from rclpy.node import Node

from de_controllers.pi import closed_loop_error
from de_controllers.pi import PiConfig
from de_controllers.pi import PiConfigError
from de_controllers.pi import PiController
from de_controllers.pi import PiInputError
from de_controllers.setpoint_queue import SetpointQueue
from de_node_common import topics
from de_node_common.node_main import run_node
from de_node_common.params import check_choice
from de_node_common.params import declare_stamp_guard
from de_node_common.params import float_param
from de_node_common.params import NodeParameterError
from de_node_common.params import text_param
from de_node_common.qos import DATA_QOS
from de_node_common.qos import SETPOINT_QOS
from de_node_common.safe_output import CommandOutput
from de_node_common.stamp_guard import StampGuard
from de_node_common.stamps import block_end_ns
from de_node_common.stamps import set_stamp
from de_node_common.stamps import stamp_ns
from de_node_common.status import NodeStatus

_BIG = 1.0e12
# Parameters that make up the PiConfig (live changes rebuild it).
_PI_NAMES = ('kp', 'ki', 'output_min', 'output_max', 'rate_limit', 'anti_windup', 'kaw',
             'setpoint_weight')


class PiControllerNode(Node):
    """
    PI on the self-sensed (or laser) displacement; open-loop pass-through with ``none``;
    when it stops (SIGINT, SIGTERM, the end of a run) it commands 0 V, then nothing.
    """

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
        self._pi = PiController(self._pi_config(p), feed_forward=self._feed_forward(p))
        self._sample_time = p['sample_time']
        self._preview_ns = round(p['preview'] * 1e9)
        if self._feedback == 'none':
            quantity, limits = Setpoint.VOLTAGE, (p['output_min'], p['output_max'])
        else:
            quantity = Setpoint.DISPLACEMENT if self._track == 'displacement' else Setpoint.STRAIN
            limits = (p['setpoint_min'], p['setpoint_max'])
        self._setpoints = SetpointQueue({quantity: limits})
        # the measurement stream's time: the last accepted stamp (self._stamps.last), ns
        self._stamps = StampGuard(round(p['max_stamp_step'] * 1e9), p['stamp_resync_count'])
        self._last_index = 0  # of the last accepted measurement
        self.answered = 0
        self.held = 0
        self.status = NodeStatus(self)
        self._timeout = p['measurement_timeout']
        # steady ns (time.monotonic_ns: CLOCK_MONOTONIC, the clock of rclpy's STEADY_TIME,
        # read without building a rclpy Time per block) of the last accepted measurement
        self._last_arrival: int | None = None
        self._timed_out = False
        if self._feedback != 'none' and self._timeout > 0.0:
            self.create_timer(min(self._timeout / 4.0, 0.25), self._watchdog,
                              clock=Clock(clock_type=ClockType.STEADY_TIME))
        self._output = CommandOutput(self)
        # one command, refilled for every publish (publish serialises it at once)
        self._cmd = ActuatorCommand(mode=ActuatorCommand.VOLTAGE)
        self.create_subscription(Setpoint, topics.SETPOINT, self._on_setpoint, SETPOINT_QOS)
        if self._feedback == 'estimate':
            self.create_subscription(StrainEstimate, topics.STRAIN, self._on_estimate, DATA_QOS)
        elif self._feedback == 'sensor':
            self.create_subscription(BenchTruth, topics.TRUTH, self._on_truth, DATA_QOS)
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
              'max_stamp_step', 'stamp_resync_count')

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

    def _pi_config(self, p: dict) -> PiConfig:
        check_choice('anti_windup', p['anti_windup'], ('back_calculation', 'clamping', 'none'))
        try:
            config = PiConfig(
                kp=p['kp'], ki=p['ki'], output_min=p['output_min'], output_max=p['output_max'],
                rate_limit=p['rate_limit'] if p['rate_limit'] > 0.0 else math.inf,
                anti_windup=p['anti_windup'], kaw=None if p['kaw'] < 0.0 else p['kaw'],
                setpoint_weight=p['setpoint_weight'],
                initial_output=min(max(0.0, p['output_min']), p['output_max']))
        except PiConfigError as err:
            raise NodeParameterError(f'PI parameters: {err}') from None
        reason = closed_loop_error(config) if self._feedback != 'none' else None
        if reason is not None:
            raise NodeParameterError(f'PI parameters: {reason}')
        return config

    @staticmethod
    def _feed_forward(p: dict):
        coefficients = [float(c) for c in p['feed_forward']]
        if not all(math.isfinite(c) for c in coefficients):
            raise NodeParameterError(f'parameter feed_forward must be finite, got {coefficients}')
        if not any(coefficients):
            return None
        return Polynomial(coefficients)

    def _on_set_parameters(self, params) -> SetParametersResult:
        changed = {q.name: q.value for q in params if q.name in _PI_NAMES}
        if not changed:
            return SetParametersResult(successful=True)
        p = {n: self.get_parameter(n).value for n in _PI_NAMES} | changed
        try:
            config = self._pi_config(p)
        except NodeParameterError as err:
            return SetParametersResult(successful=False, reason=str(err))
        output = self._pi.output
        self._pi.config = config
        self._pi.reset(output=output)  # bumpless: continue from the applied output
        self.get_logger().info(f'PI parameters changed: {changed}')
        return SetParametersResult(successful=True)

    # -- input -------------------------------------------------------------------------
    def _on_setpoint(self, msg: Setpoint) -> None:
        reason = self._setpoints.push(msg.quantity, msg.value, stamp_ns(msg.header.stamp))
        if reason is not None:
            self.status.count('setpoint_refused', reason)
            self.get_logger().warning(
                f'setpoint refused ({self._setpoints.rejected} so far): {reason}',
                throttle_duration_sec=1.0)

    def _on_estimate(self, msg: StrainEstimate) -> None:
        y = msg.displacement if self._track == 'displacement' else msg.strain
        self._answer(msg.last_index, stamp_ns(msg.header.stamp), y)

    def _on_truth(self, msg: BenchTruth) -> None:
        y = msg.displacement if self._track == 'displacement' else msg.strain
        self._answer(msg.last_index, stamp_ns(msg.header.stamp), y)

    def _on_block(self, block: SampleBlock) -> None:
        if not block.data or not block.sample_rate > 0.0:
            self.get_logger().warning('voltage: empty block ignored', throttle_duration_sec=1.0)
            return
        stamp = block_end_ns(block)
        self._answer(block.first_index + len(block.data) - 1, stamp, math.nan)

    # -- control -----------------------------------------------------------------------
    def _watchdog(self) -> None:
        # wall time since the last accepted measurement: refused ones (any stamp) do not count
        now = time.monotonic_ns()
        if self._last_arrival is None or self._timed_out:
            return
        if now - self._last_arrival > self._timeout * 1e9:
            self._timed_out = True
            self.status.count('measurement_timeout', f'none for {self._timeout:g} s')
            self.get_logger().error(
                f'no measurement accepted for {self._timeout:g} s: commanding 0 V until they '
                'return')
            self._pi.reset(output=0.0)
            cmd = self._cmd
            cmd.last_index = self._last_index
            cmd.voltage = 0.0
            set_stamp(cmd.header.stamp, self._stamps.last or 0)
            self._output.publish(cmd)

    def _answer(self, last_index: int, stamp: int, measurement: float) -> None:
        verdict = self._stamps.check(stamp)
        if not verdict.accepted:
            # answered (lockstep waits for its last_index) with the held output (0 V after a
            # timeout), stamped with the stream's time; nothing else moves
            self.status.count('stamp_refused', f'index {last_index}: {verdict.reason}')
            self.get_logger().warning(
                f'measurement at index {last_index} refused ({self._stamps.refused} so far): '
                f'{verdict.reason}; output held at {self._pi.output:g} V',
                throttle_duration_sec=1.0)
            self._publish(last_index, self._stamps.last, self._pi.output)
            return
        if verdict.resynced:
            self.status.count('stamp_resync', verdict.reason)
            self.get_logger().warning(f'measurement at index {last_index}: {verdict.reason}')
        self._last_arrival = time.monotonic_ns()
        self._last_index = last_index
        if self._timed_out:
            self._timed_out = False
            self.get_logger().info('measurements are back: control resumes from 0 V')
        target = self._setpoints.at(stamp + self._preview_ns)
        dt = self._sample_time if verdict.step is None else verdict.step * 1e-9
        voltage = self._pi.output
        if target is not None:
            try:
                if self._feedback == 'none':
                    voltage = self._pi.open_loop(target.value, dt)
                else:
                    voltage = self._pi.update(target.value, measurement, dt)
            except PiInputError as err:
                self.held += 1
                self.status.count('output_held', str(err))
                self.get_logger().warning(f'output held at {voltage:g} V: {err}',
                                          throttle_duration_sec=1.0)
        self._publish(last_index, stamp, voltage)

    def _publish(self, last_index: int, stamp: int, voltage: float) -> None:
        cmd = self._cmd
        cmd.last_index = last_index
        cmd.voltage = float(voltage)
        set_stamp(cmd.header.stamp, stamp)
        self._output.publish(cmd)
        self.answered += 1

    def command_safe_output(self, reason: str) -> bool:
        """
        Command 0 V and send nothing more: what this node leaves in force when it stops
        (:mod:`de_node_common.safe_output`). Idempotent.

        :param reason: why it stops, for the log line.
        :returns: whether the bench (every subscriber) acknowledged it within 0.5 s.
        """
        return self._output.command_safe_output(reason, self._stamps.last)


def main(args: list[str] | None = None) -> None:
    sys.exit(run_node(PiControllerNode, args))
