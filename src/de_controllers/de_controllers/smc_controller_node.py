"""
The ``smc_controller`` node: sliding-mode energy control with feed-forward, on topics.

Hoffstadt & Maas (2019), Section 4 (``papers/001_ecc4d4a109eb0710.txt``). A thin shell around
:mod:`de_controllers.smc` and :mod:`de_controllers.feedforward`: for every ``strain``
estimate it computes the energy setpoint U* from the active setpoint (ENERGY direct,
VOLTAGE stack Eq. 22, STRAIN / DISPLACEMENT stack Eq. 20 with the estimated load, FORCE
stack Eq. 21), runs one step of the two- or three-point law (stack Eq. 35 / 39) and publishes
one ``command`` (mode POWER, power +1 / 0 / -1, peak current I_m,max) with the estimate's
``last_index`` and stamp.

Setpoints (``setpoint``, transient-local so a late subscriber still gets the first ones)
carry in their stamp the time from which they apply: the controller applies the newest one
whose stamp is not later than the estimate it answers and keeps later ones queued. A setpoint
with a NaN / inf value, an unknown quantity or a value outside the limits below is refused
with one throttled log line; the last valid setpoint stays in force. Before the first
setpoint applies the command is off (power 0).

Where the estimate is incomplete: ``StrainEstimate`` has no Maxwell strain, so eps_E1 = 0
enters stack Eq. 27 (with omega_g, D of stack Eq. 34 its coefficient vanishes at eps = 0
anyway); a NaN strain rate (sensor-based estimator) is taken as 0 and a NaN load force as
0 N. An estimate with a non-finite energy or strain is answered with power 0.

Stamps: the node has no clock of its own (DESIGN.md), so each estimate's stamp is judged
against the stream accepted so far (:class:`de_node_common.stamp_guard.StampGuard`): an
advance of at most ``max_stamp_step`` is accepted; a stamp further ahead, repeated or back is
refused, counted (``stamp_refused``) and answered with power 0 (power -1 once the watchdog has
fired), stamped with the last accepted stamp: the law, its dt, the feed-forward filters and
the setpoint queue do not see it (one estimate stamped 1e5 s ahead would otherwise pull every
queued setpoint forward). ``stamp_resync_count`` refused stamps in a row that are consistent
with each other are a new time base (a restarted bench), accepted and logged once.

Watchdog: no estimate accepted for ``estimate_timeout`` seconds of wall time (steady clock;
refused ones do not count, whatever their stamps say) -> one POWER -1 command (the bench
holds it: the converter discharges C_p to 0), said once; control resumes with the next
accepted estimate.

Stopping: :meth:`SmcControllerNode.command_safe_output` commands 0 V in mode VOLTAGE, not a
POWER command: on the flyback VOLTAGE is the converter's hysteresis voltage control, which
discharges C_p to 0 V and holds it there, as the bench's own watchdog does; then the output
ends (no command after it). ``run_node`` calls it on SIGINT, SIGTERM and an unhandled error, the
runner at the end of a run (:mod:`de_node_common.safe_output`).

Feed-forward inputs (a choice the paper does not discuss): the load and the strain the
feed-forward laws use (stack Eq. 20-22) pass first-order low-passes
(:class:`de_controllers.feedforward.InputLowPass`) of ``feedforward_time`` (5 ms, the load)
and ``feedforward_strain_time`` (2 ms, the strain); both can be changed live (the filtered
values are kept). Setpoint ranges are :class:`de_controllers.feedforward.SetpointLimits`.
Unfiltered, the estimated load of a STRAIN setpoint closes an outer loop around the
three-point law that kept oscillating at ~400 Hz (0.2-0.3 % strain peak-to-peak, stack
Fig. 11-12), and the EKF's strain noise moved the stack Eq. 21 energy of a FORCE setpoint
across the hysteresis band (the three-point law then switched more than the two-point one,
stack Fig. 13). The paper's ~15 ms load compensation (stack Fig. 12) leaves room for a few
ms; the strain's is shorter because a FORCE setpoint must follow a strain step (stack
Fig. 14). The switching function always uses the unfiltered estimate.
"""

from __future__ import annotations

import math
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

from de_controllers.feedforward import EnergyFeedForward
from de_controllers.feedforward import FeedForwardError
from de_controllers.feedforward import InputLowPass
from de_controllers.feedforward import SetpointLimits
from de_controllers.setpoint_queue import SetpointQueue
from de_controllers.setpoint_queue import Target
from de_controllers.smc import SlidingModeController
from de_controllers.smc import SmcConfig
from de_controllers.smc import SmcError
from de_node_common import topics
from de_node_common.node_main import run_node
from de_node_common.params import declare_stamp_guard
from de_node_common.params import float_param
from de_node_common.qos import DATA_QOS
from de_node_common.qos import SETPOINT_QOS
from de_node_common.safe_output import CommandOutput
from de_node_common.stamp_guard import StampGuard
from de_node_common.stamps import stamp_ns
from de_node_common.stamps import set_stamp
from de_node_common.stamps import time_from_ns
from de_node_common.status import NodeStatus
from de_models.stack import StackParameters

LOG_THROTTLE = 2.0  # s between repeated log lines of one kind

# Parameter name -> SmcConfig field (None values of omega_g / damping are given as 0).
CONFIG_PARAMETERS = {
    'law': 'law',
    'peak_current': 'peak_current_max',
    'peak_current_min': 'peak_current_min',
    'adaptive': 'adaptive_current',
    'magnetizing_inductance': 'magnetizing_inductance',
    'hysteresis_increments': 'hysteresis_increments',
    'adapt_low': 'adapt_low',
    'adapt_high': 'adapt_high',
    'energy_max': 'energy_max',
    'omega_g': 'omega_g',
    'damping': 'damping',
    'switching_rate': 'switching_rate',
}
LIMIT_PARAMETERS = ('voltage_max', 'strain_min', 'strain_max', 'force_max')


class SmcControllerNode(Node):
    """
    One POWER command per ``strain`` estimate, from the active setpoint; when it stops
    (SIGINT, SIGTERM, the end of a run) it commands VOLTAGE 0 V, which discharges C_p on the
    flyback, then nothing.
    """

    def __init__(self, **kwargs) -> None:
        super().__init__('smc_controller', **kwargs)
        self._declare_parameters()
        self._params = StackParameters()
        self._feedforward = EnergyFeedForward(self._params)
        values = {n: self.get_parameter(n).value
                  for n in (*CONFIG_PARAMETERS, *LIMIT_PARAMETERS)}
        try:
            config = self._config_from(values)
            self._limits = self._limits_from(values, config)
        except (SmcError, ValueError) as err:
            self.get_logger().fatal(f'bad parameters: {err}')
            raise ValueError(str(err)) from None
        self._smc = SlidingModeController(config, self._params)
        self._setpoints = SetpointQueue(self._limits.ranges(self._params.z0),
                                        self.get_parameter('setpoint_queue').value)
        self.setpoints_received = 0
        self.status = NodeStatus(self)
        # the strain (1) and load (N) the feed-forward uses, low-passed
        self._ff_strain = InputLowPass(self.get_parameter('feedforward_strain_time').value)
        self._ff_load = InputLowPass(self.get_parameter('feedforward_time').value)
        # the estimate stream's time: the last accepted stamp (self._stamps.last), ns
        self._stamps = StampGuard(round(self.get_parameter('max_stamp_step').value * 1e9),
                                  self.get_parameter('stamp_resync_count').value)
        self.commands = 0
        self.energy_setpoint = math.nan  # U* of the last command, J
        self.switching_value = math.nan  # S of the last command, J

        self._timeout = self.get_parameter('estimate_timeout').value
        self._steady = Clock(clock_type=ClockType.STEADY_TIME)
        self._last_arrival: int | None = None  # time.monotonic_ns of the last accepted estimate
        self._last_index = 0  # of the last accepted estimate
        self._timed_out = False
        self._watchdog_timer = None
        self._arm_watchdog()

        self._output = CommandOutput(self)
        self._command = ActuatorCommand(mode=ActuatorCommand.POWER)
        self.create_subscription(StrainEstimate, topics.STRAIN, self._on_estimate, DATA_QOS)
        self.create_subscription(Setpoint, topics.SETPOINT, self._on_setpoint, SETPOINT_QOS)
        self.add_on_set_parameters_callback(self._on_set_parameters)
        self.get_logger().info(
            f'{config.law}, I_m,max {config.peak_current_max:g} A'
            + (f' (adaptive from {config.peak_current_min:g} A)' if config.adaptive_current
               else '')
            + f', omega_g {self._smc.omega_g:.0f} rad/s, D {self._smc.damping:.3g}')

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
        d('setpoint_queue', 1000, ParameterDescriptor(
            description='future setpoints kept (the oldest future one is dropped beyond)',
            read_only=True, integer_range=[IntegerRange(from_value=1, to_value=1_000_000,
                                                        step=1)]))

    @staticmethod
    def _config_from(values: dict) -> SmcConfig:
        fields = {CONFIG_PARAMETERS[n]: values[n] for n in CONFIG_PARAMETERS}
        for name in ('omega_g', 'damping'):
            fields[name] = fields[name] if fields[name] > 0.0 else None  # 0: stack Eq. 34
        return SmcConfig(**fields)

    @staticmethod
    def _limits_from(values: dict, config: SmcConfig) -> SetpointLimits:
        return SetpointLimits(energy_max=config.energy_max, voltage_max=values['voltage_max'],
                              strain_min=values['strain_min'],
                              strain_max=values['strain_max'], force_max=values['force_max'])

    def _on_set_parameters(self, params) -> SetParametersResult:
        names = (*CONFIG_PARAMETERS, *LIMIT_PARAMETERS)
        if any(p.name in names for p in params):
            values = {n: self.get_parameter(n).value for n in names}
            values.update({p.name: p.value for p in params if p.name in names})
            try:
                config = self._config_from(values)
                limits = self._limits_from(values, config)
            except (SmcError, ValueError) as err:
                return SetParametersResult(successful=False, reason=str(err))
            self._smc.reconfigure(config)  # an ongoing charge / discharge goes on (stack Eq. 39)
            self._limits = limits
            self._setpoints.ranges = limits.ranges(self._params.z0)
        for p in params:  # the low-passes keep their filtered value (the range is rclpy's)
            if p.name == 'feedforward_strain_time':
                self._ff_strain.time_constant = p.value
            elif p.name == 'feedforward_time':
                self._ff_load.time_constant = p.value
            elif p.name == 'estimate_timeout':  # the watchdog's timer made anew
                self._timeout = p.value
                self._arm_watchdog()
        return SetParametersResult(successful=True)

    def _arm_watchdog(self) -> None:
        """The watchdog's timer for the present estimate_timeout (none for 0: never)."""
        if self._watchdog_timer is not None:
            self.destroy_timer(self._watchdog_timer)
            self._watchdog_timer = None
        if self._timeout > 0.0:
            self._watchdog_timer = self.create_timer(min(self._timeout / 4.0, 0.25),
                                                     self._watchdog, clock=self._steady)

    # -- setpoints -----------------------------------------------------------------------
    def _on_setpoint(self, msg: Setpoint) -> None:
        self.setpoints_received += 1
        reason = self._setpoints.push(msg.quantity, msg.value, stamp_ns(msg.header.stamp))
        if reason is not None:
            self.status.count('setpoint_refused', reason)
            active = self._setpoints.current
            kept = ('none yet: command off' if active is None else
                    f'keeping quantity {active.quantity} = {active.value:g}')
            self.get_logger().warning(
                f'setpoint (quantity {msg.quantity}, {msg.value!r}) refused: {reason} ({kept})',
                throttle_duration_sec=LOG_THROTTLE)

    @property
    def refused_setpoints(self) -> int:
        """Setpoints refused so far (bad value, quantity, range, or a full queue)."""
        return self._setpoints.rejected

    # -- control -------------------------------------------------------------------------
    def _watchdog(self) -> None:
        """No estimate accepted for estimate_timeout: discharge (POWER -1), once, say so."""
        if self._last_arrival is None or self._timed_out:
            return
        if time.monotonic_ns() - self._last_arrival > self._timeout * 1e9:
            self._timed_out = True
            self.status.count('estimate_timeout', f'none for {self._timeout:g} s')
            self.get_logger().error(f'no estimate accepted for {self._timeout:g} s: '
                                    'discharging until estimates return')
            cmd = ActuatorCommand(last_index=self._last_index, mode=ActuatorCommand.POWER,
                                  power=-1, peak_current=self._smc.config.peak_current_min)
            if self._stamps.last is not None:
                cmd.header.stamp = time_from_ns(self._stamps.last)
            self._output.publish(cmd)

    def _on_estimate(self, est: StrainEstimate) -> None:
        t_ns = stamp_ns(est.header.stamp)
        verdict = self._stamps.check(t_ns)
        cfg = self._smc.config
        if not verdict.accepted:
            # answered (lockstep waits for its last_index): off, or the watchdog's discharge
            # kept; stamped with the stream's time; the law and the setpoints do not see it
            self.status.count('stamp_refused', f'index {est.last_index}: {verdict.reason}')
            power = -1 if self._timed_out else 0
            self.get_logger().warning(
                f'estimate at index {est.last_index} refused ({self._stamps.refused} so far): '
                f'{verdict.reason}; power {power}', throttle_duration_sec=LOG_THROTTLE)
            self._publish(est.last_index, self._stamps.last, power,
                          cfg.peak_current_min if self._timed_out else cfg.peak_current_max)
            return
        if verdict.resynced:
            self.status.count('stamp_resync', verdict.reason)
            self.get_logger().warning(f'estimate at index {est.last_index}: {verdict.reason}')
        self._last_arrival = time.monotonic_ns()  # the steady clock's source, 5 us cheaper
        self._last_index = est.last_index
        if self._timed_out:
            self._timed_out = False
            self.get_logger().info('estimates are back: control resumes')
        setpoint = self._setpoints.at(t_ns)
        power, current = 0, cfg.peak_current_max
        if setpoint is not None:
            # dt from accepted stamps only (1 ms for the first)
            dt = verdict.step * 1e-9 if verdict.step is not None else 1e-3
            result = self._control(est, setpoint, dt)
            if result is not None:
                power, current = result
        self._publish(est.last_index, t_ns, power, current)

    def _publish(self, last_index: int, t_ns: int, power: int, current: float) -> None:
        cmd = self._command  # one message refilled (publish serialises it at once)
        cmd.last_index = last_index
        cmd.power = power
        cmd.peak_current = current
        set_stamp(cmd.header.stamp, t_ns)
        self.commands += 1
        self._output.publish(cmd)

    def command_safe_output(self, reason: str) -> bool:
        """
        Command 0 V (mode VOLTAGE: the flyback's voltage control discharges C_p) and send
        nothing more: what this node leaves in force when it stops
        (:mod:`de_node_common.safe_output`). Idempotent.

        :param reason: why it stops, for the log line.
        :returns: whether the bench (every subscriber) acknowledged it within 0.5 s.
        """
        return self._output.command_safe_output(reason, self._stamps.last)

    def _control(self, est: StrainEstimate, setpoint: Target, dt: float
                 ) -> tuple[int, float] | None:
        if not (math.isfinite(est.energy) and math.isfinite(est.strain) and est.strain < 1.0):
            self.get_logger().warning(
                f'estimate {est.last_index}: energy {est.energy!r} J / strain {est.strain!r} '
                'not usable: command off', throttle_duration_sec=LOG_THROTTLE)
            self.status.count('estimate_unusable', f'index {est.last_index}')
            return None
        strain_rate = est.strain_rate if math.isfinite(est.strain_rate) else 0.0
        load_force = est.load_force if math.isfinite(est.load_force) else 0.0
        try:
            target = self._feedforward.energy_setpoint(
                setpoint.quantity, setpoint.value, strain=self._ff_strain.update(est.strain, dt),
                load_force=self._ff_load.update(load_force, dt))
        except FeedForwardError as err:
            self.status.count('feedforward_refused', str(err))
            self.get_logger().warning(f'feed-forward refused ({err}): command off',
                                      throttle_duration_sec=LOG_THROTTLE)
            return None
        try:
            command = self._smc.update(target, est.energy, dt, strain=est.strain,
                                       strain_rate=strain_rate)
        except SmcError as err:
            self.status.count('controller_refused', str(err))
            self.get_logger().warning(f'controller refused ({err}): command off',
                                      throttle_duration_sec=LOG_THROTTLE)
            return None
        self.energy_setpoint = target
        self.switching_value = self._smc.last_s
        return command.power, command.peak_current


def main(args: list[str] | None = None) -> None:
    sys.exit(run_node(SmcControllerNode, args))
