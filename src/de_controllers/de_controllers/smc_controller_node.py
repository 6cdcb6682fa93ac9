"""
The ``smc_controller`` node: sliding-mode energy control with feed-forward, on topics.

Stack paper Section 4. A shell over :class:`de_controllers.smc_loop.SmcLoop`: one POWER
command (power +1 / 0 / -1, I_m,max) per ``strain`` estimate of the claimed ``estimator``;
refusals on ``/diagnostics``; at stop VOLTAGE 0 V (the flyback discharges C_p), then nothing.
Notes: docs/STACK.md.
"""

from __future__ import annotations

import sys
import time

from de_interfaces.msg import ActuatorCommand
from de_interfaces.msg import Setpoint
from de_interfaces.msg import StrainEstimate
from rcl_interfaces.msg import IntegerRange
from rcl_interfaces.msg import ParameterDescriptor
from rcl_interfaces.msg import SetParametersResult
from rclpy.clock import Clock
from rclpy.clock import ClockType
from rclpy.node import Node

from de_controllers.smc import SmcConfig
from de_controllers.smc import SmcError
from de_controllers.smc_loop import CONFIG_PARAMETERS
from de_controllers.smc_loop import config_from_parameters
from de_controllers.smc_loop import LIMIT_PARAMETERS
from de_controllers.smc_loop import limits_from_parameters
from de_controllers.smc_loop import PowerCommand
from de_controllers.smc_loop import SmcLoop
from de_node_common import topics
from de_node_common.claimed_subscription import ClaimedSubscription
from de_node_common.measurement_gate import MeasurementGate
from de_node_common.node_main import run_node
from de_node_common.params import declare_stamp_guard
from de_node_common.params import float_param
from de_node_common.params import text_param
from de_node_common.qos import DATA_QOS
from de_node_common.qos import SETPOINT_QOS
from de_node_common.safe_output import CommandOutput
from de_node_common.stamps import set_stamp
from de_node_common.stamps import stamp_ns
from de_node_common.status import NodeStatus
from de_models.stack import StackParameters

LOG_THROTTLE = 2.0  # s between repeated log lines of one kind

class SmcControllerNode(Node):
    """One POWER command per claimed ``strain`` estimate; VOLTAGE 0 V, then nothing, at stop."""

    def __init__(self, **kwargs) -> None:
        super().__init__('smc_controller', **kwargs)
        self._declare_parameters()
        params = StackParameters()
        values = {n: self.get_parameter(n).value
                  for n in (*CONFIG_PARAMETERS, *LIMIT_PARAMETERS)}
        try:
            config = config_from_parameters(values)
            limits = limits_from_parameters(values, config)
        except (SmcError, ValueError) as err:
            self.get_logger().fatal(f'bad parameters: {err}')
            raise ValueError(str(err)) from None
        value = self.get_parameter
        gate = MeasurementGate(round(value('max_stamp_step').value * 1e9),
                               value('stamp_resync_count').value,
                               value('estimate_timeout').value)
        self.loop = SmcLoop(config, params, limits, gate,
                            queue_size=value('setpoint_queue').value,
                            feedforward_time=value('feedforward_time').value,
                            feedforward_strain_time=value('feedforward_strain_time').value)
        self.setpoints_received = 0
        self.commands = 0
        self.status = NodeStatus(self)
        self._steady = Clock(clock_type=ClockType.STEADY_TIME)
        self._watchdog_timer = None
        self._arm_watchdog()
        self._output = CommandOutput(self)
        self._command = ActuatorCommand(mode=ActuatorCommand.POWER)
        self._estimates = ClaimedSubscription(
            self, StrainEstimate, topics.STRAIN, self._on_estimate, DATA_QOS,
            claimed=value('estimator').value, parameter='estimator', status=self.status)
        self.create_subscription(Setpoint, topics.SETPOINT, self._on_setpoint, SETPOINT_QOS)
        self.add_on_set_parameters_callback(self._on_set_parameters)
        smc = self.loop.smc
        self.get_logger().info(
            f'{config.law}, I_m,max {config.peak_current_max:g} A'
            + (f' (adaptive from {config.peak_current_min:g} A)' if config.adaptive_current
               else '')
            + f', omega_g {smc.omega_g:.0f} rad/s, D {smc.damping:.3g}')

    @property
    def energy_setpoint(self) -> float:
        """U* of the last law step, J."""
        return self.loop.energy_setpoint

    @property
    def switching_value(self) -> float:
        """S of the last law step, J."""
        return self.loop.switching_value

    # -- parameters --------------------------------------------------------------------
    def _declare_parameters(self) -> None:
        d = self.declare_parameter
        cfg = SmcConfig()
        d('law', cfg.law, ParameterDescriptor(
            description="switching law: 'three_point' (stack Eq. 39, hysteresis) or 'two_point' "
                        '(stack Eq. 35)'))
        d('peak_current', cfg.peak_current_max, float_param(
            'flyback peak magnetizing current I_m,max, A: the fixed one, or the largest when '
            'adaptive (Table 1: 8)', 0.1, 10.0, read_only=False))
        d('peak_current_min', cfg.peak_current_min, float_param(
            'smallest I_m,max when adaptive, A (Table 1: 4)', 0.1, 10.0, read_only=False))
        d('adaptive', cfg.adaptive_current, ParameterDescriptor(
            description='true: I_m,max ramps from peak_current_min to peak_current with |S| '
                        '(Fig. 4); false: always peak_current'))
        d('magnetizing_inductance', cfg.magnetizing_inductance, float_param(
            'flyback L_m, H: Delta U_max = L_m I_m,max^2 / 2 (stack Eq. 5)',
            1e-9, 1e-1, read_only=False))
        d('hysteresis_increments', cfg.hysteresis_increments, float_param(
            'three-point threshold delta_S in units of Delta U_max, 1 (Table 1: 4)',
            0.0, 1e3, read_only=False))
        d('adapt_low', cfg.adapt_low, float_param(
            '|S| at and below which peak_current_min is used, J', 0.0, 1.0, read_only=False))
        d('adapt_high', cfg.adapt_high, float_param(
            '|S| at and above which peak_current is used, J', 1e-9, 1.0, read_only=False))
        d('energy_max', cfg.energy_max, float_param(
            'output limitation U_c,diel,max, J: never charge at or above it (Fig. 4); also the '
            'largest energy setpoint accepted (at most the converter\'s cut-off, 27 mJ)',
            1e-6, 0.027, read_only=False))
        d('omega_g', 0.0, float_param(
            'sliding-mode cut-off frequency omega_g, rad/s (0: stack Eq. 34a, 2463 for Table 1)',
            0.0, 1e7, read_only=False))
        d('damping', 0.0, float_param(
            'sliding-mode damping D, 1 (0: stack Eq. 34b, 3.04 for Table 1)', 0.0, 1e3,
            read_only=False))
        d('switching_rate', cfg.switching_rate, ParameterDescriptor(
            description="sign of dS/dt in stack Eq. 39: 'applied_power' (the power being applied) "
                        "or 'difference' (backward difference of S)"))
        d('voltage_max', 2500.0, float_param(
            'largest VOLTAGE setpoint accepted, V (the converter: 2.5 kV; at most its 3 kV '
            'cut-off)', 0.0, 3000.0, read_only=False))
        d('strain_min', 0.0, float_param('smallest STRAIN setpoint accepted, 1',
                                         -0.5, 0.5, read_only=False))
        d('strain_max', 0.05, float_param('largest STRAIN setpoint accepted, 1',
                                          -0.5, 0.5, read_only=False))
        d('force_max', 10.0, float_param('largest |FORCE| setpoint accepted, N',
                                         0.0, 1e3, read_only=False))
        d('estimate_timeout', 2.0, float_param(
            'wall time without an accepted estimate after which the stack is discharged '
            '(POWER -1), s (0: never)', 0.0, 3600.0, read_only=False))
        declare_stamp_guard(self, 0.1, 'estimate', 'stack: 50 us to 1 ms')
        d('feedforward_time', 5.0e-3, float_param(
            'time constant of the low-pass on the load the feed-forward uses, s '
            '(0: unfiltered)', 0.0, 10.0, read_only=False))
        d('feedforward_strain_time', 2.0e-3, float_param(
            'time constant of the low-pass on the strain the feed-forward uses, s '
            '(0: unfiltered)', 0.0, 10.0, read_only=False))
        d('estimator', '', text_param(
            'node whose strain estimates are taken (relative names in this namespace); '
            "'': the first publisher heard, warned; every other's are ignored and counted"))
        d('setpoint_queue', 1000, ParameterDescriptor(
            description='future setpoints kept (the oldest future one is dropped beyond)',
            read_only=True, integer_range=[IntegerRange(from_value=1, to_value=1_000_000,
                                                        step=1)]))

    def _on_set_parameters(self, params) -> SetParametersResult:
        names = (*CONFIG_PARAMETERS, *LIMIT_PARAMETERS)
        if any(p.name in names for p in params):
            values = {n: self.get_parameter(n).value for n in names}
            values.update({p.name: p.value for p in params if p.name in names})
            try:
                config = config_from_parameters(values)
                limits = limits_from_parameters(values, config)
            except (SmcError, ValueError) as err:
                return SetParametersResult(successful=False, reason=str(err))
            self.loop.reconfigure(config, limits)  # a charge / discharge goes on (Eq. 39)
        for p in params:  # the low-passes keep their filtered value (the range is rclpy's)
            if p.name == 'feedforward_strain_time':
                self.loop.ff_strain.time_constant = p.value
            elif p.name == 'feedforward_time':
                self.loop.ff_load.time_constant = p.value
            elif p.name == 'estimate_timeout':  # the watchdog's timer made anew
                self.loop.gate.timeout = p.value
                self._arm_watchdog()
        return SetParametersResult(successful=True)

    def _arm_watchdog(self) -> None:
        """The watchdog's timer for the present estimate_timeout (none for 0: never)."""
        if self._watchdog_timer is not None:
            self.destroy_timer(self._watchdog_timer)
            self._watchdog_timer = None
        timeout = self.loop.gate.timeout
        if timeout > 0.0:
            self._watchdog_timer = self.create_timer(min(timeout / 4.0, 0.25), self._watchdog,
                                                     clock=self._steady)

    # -- setpoints -----------------------------------------------------------------------
    def _on_setpoint(self, msg: Setpoint) -> None:
        self.setpoints_received += 1
        reason = self.loop.on_setpoint(msg.quantity, msg.value, stamp_ns(msg.header.stamp))
        if reason is not None:
            self.status.count('setpoint_refused', reason)
            active = self.loop.setpoints.current
            kept = ('none yet: command off' if active is None else
                    f'keeping quantity {active.quantity} = {active.value:g}')
            self.get_logger().warning(
                f'setpoint (quantity {msg.quantity}, {msg.value!r}) refused: {reason} ({kept})',
                throttle_duration_sec=LOG_THROTTLE)

    @property
    def refused_setpoints(self) -> int:
        """Setpoints refused so far (bad value, quantity, range, or a full queue)."""
        return self.loop.setpoints.rejected

    # -- control -------------------------------------------------------------------------
    def _watchdog(self) -> None:
        """No estimate accepted for estimate_timeout: discharge (POWER -1), once, say so."""
        command = self.loop.on_timer(time.monotonic_ns())
        if command is not None:
            timeout = self.loop.gate.timeout
            self.status.count('estimate_timeout', f'none for {timeout:g} s')
            self.get_logger().error(f'no estimate accepted for {timeout:g} s: '
                                    'discharging until estimates return')
            self._publish(command, answer=False)

    def _on_estimate(self, est: StrainEstimate) -> None:
        # time.monotonic_ns: the steady clock's source, cheaper than a rclpy Time
        step = self.loop.on_estimate(est.last_index, stamp_ns(est.header.stamp), est.energy,
                                     est.strain, est.strain_rate, est.load_force,
                                     time.monotonic_ns())
        if step.gate.stamp.reason or step.gate.resumed:
            self.loop.gate.report(step.gate, 'estimate', est.last_index,
                                  f'power {step.command.power}', self.status, self.get_logger(),
                                  LOG_THROTTLE)
        if step.off is not None:
            self.status.count(*step.off)
            counter, reason = step.off
            self.get_logger().warning(f'{counter.replace("_", " ")}: {reason}: command off',
                                      throttle_duration_sec=LOG_THROTTLE)
        self._publish(step.command)

    def _publish(self, command: PowerCommand, answer: bool = True) -> None:
        cmd = self._command  # one message refilled (publish serialises it at once)
        cmd.last_index = command.last_index
        cmd.power = command.power
        cmd.peak_current = command.peak_current
        set_stamp(cmd.header.stamp, command.stamp_ns)
        self.commands += answer
        self._output.publish(cmd)

    def command_safe_output(self, reason: str) -> bool:
        """VOLTAGE 0 V (C_p discharged), then nothing; whether every subscriber acked."""
        return self._output.command_safe_output(reason, self.loop.gate.last_stamp)

    def destroy_node(self) -> None:
        self._estimates.close()
        super().destroy_node()


def main(args: list[str] | None = None) -> None:
    sys.exit(run_node(SmcControllerNode, args))
