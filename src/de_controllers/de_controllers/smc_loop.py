"""
The SMC loop's per-estimate step, shared by ``smc_controller`` and the stack replica (no rclpy).

Stack paper Section 4: through the estimate gate, U* of the setpoint in force (Eq. 20-22 on
low-passed inputs), then one law step (Eq. 35 / 39), dt from the accepted stamps (1 ms
first). Invariants: a refused stamp is answered with power 0 (-1 after a timeout); no
setpoint, an unusable estimate or a refused step is off; a timeout is one POWER -1.
"""

from __future__ import annotations

import dataclasses
import math

from de_controllers.feedforward import EnergyFeedForward
from de_controllers.feedforward import FeedForwardError
from de_controllers.feedforward import InputLowPass
from de_controllers.feedforward import SetpointLimits
from de_controllers.setpoint_queue import SetpointQueue
from de_controllers.smc import SlidingModeController
from de_controllers.smc import SmcConfig
from de_controllers.smc import SmcError
from de_node_common.measurement_gate import GateVerdict
from de_node_common.measurement_gate import MeasurementGate

FIRST_DT = 1.0e-3  # s: dt of the first law step (no stamp before it)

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


def config_from_parameters(values: dict) -> SmcConfig:
    """The SmcConfig of the node's parameter values; raises SmcError with the reason."""
    fields = {CONFIG_PARAMETERS[n]: values[n] for n in CONFIG_PARAMETERS}
    for name in ('omega_g', 'damping'):
        fields[name] = fields[name] if fields[name] > 0.0 else None  # 0: stack Eq. 34
    return SmcConfig(**fields)


def limits_from_parameters(values: dict, config: SmcConfig) -> SetpointLimits:
    """The setpoint ranges of the node's parameter values (energy: the law's energy_max)."""
    return SetpointLimits(energy_max=config.energy_max, voltage_max=values['voltage_max'],
                          strain_min=values['strain_min'], strain_max=values['strain_max'],
                          force_max=values['force_max'])


@dataclasses.dataclass(frozen=True)
class PowerCommand:
    """A POWER command: answers ``last_index``, stamped ``stamp_ns`` (ns); power +1/0/-1, A."""

    last_index: int
    stamp_ns: int | None
    power: int
    peak_current: float


@dataclasses.dataclass(frozen=True)
class SmcStep:
    """What one estimate gave: the command, the gate's verdict, why the command is off."""

    command: PowerCommand
    gate: GateVerdict
    off: tuple[str, str] | None = None  # (status counter, reason), or None


class SmcLoop:
    """One SMC loop: law, feed-forward, its low-passes (s), setpoints, the estimate gate."""

    def __init__(self, config: SmcConfig, params, limits: SetpointLimits,
                 gate: MeasurementGate, *, queue_size: int = 1000,
                 feedforward_time: float = 5.0e-3,
                 feedforward_strain_time: float = 2.0e-3) -> None:
        self.params = params
        self.smc = SlidingModeController(config, params)
        self.feedforward = EnergyFeedForward(params)
        self.limits = limits
        self.setpoints = SetpointQueue(limits.ranges(params.z0), queue_size)
        self.gate = gate
        self.ff_strain = InputLowPass(feedforward_strain_time)  # strain, 1
        self.ff_load = InputLowPass(feedforward_time)  # load, N
        self.energy_setpoint = math.nan  # U* of the last law step, J
        self.switching_value = math.nan  # S of the last law step, J

    def reconfigure(self, config: SmcConfig, limits: SetpointLimits) -> None:
        """New law settings and ranges; an ongoing charge / discharge goes on (Eq. 39)."""
        self.smc.reconfigure(config)
        self.limits = limits
        self.setpoints.ranges = limits.ranges(self.params.z0)

    def on_setpoint(self, quantity: int, value: float, stamp_ns: int) -> str | None:
        """Offer a setpoint; None when accepted, else why it was refused."""
        return self.setpoints.push(quantity, value, stamp_ns)

    def on_estimate(self, last_index: int, stamp_ns: int, energy: float, strain: float,
                    strain_rate: float, load_force: float, now_ns: int = 0) -> SmcStep:
        """Answer one estimate (J, 1, 1/s, N) stamped ``stamp_ns``, arriving at ``now_ns``."""
        verdict = self.gate.admit(stamp_ns, last_index, now_ns)
        cfg = self.smc.config
        if not verdict.accepted:
            timed_out = self.gate.timed_out
            return SmcStep(PowerCommand(
                last_index, self.gate.last_stamp, -1 if timed_out else 0,
                cfg.peak_current_min if timed_out else cfg.peak_current_max), verdict)
        step = verdict.stamp.step
        setpoint = self.setpoints.at(stamp_ns)
        power, current, off = 0, cfg.peak_current_max, None
        if setpoint is not None:
            dt = step * 1e-9 if step is not None else FIRST_DT
            if not (math.isfinite(energy) and math.isfinite(strain) and strain < 1.0):
                off = ('estimate_unusable', f'index {last_index}: energy {energy!r} J / strain '
                       f'{strain!r} not usable')
            else:
                power, current, off = self._law(setpoint, energy, strain, strain_rate,
                                                load_force, dt)
        return SmcStep(PowerCommand(last_index, stamp_ns, power, current), verdict, off)

    def _law(self, setpoint, energy, strain, strain_rate, load_force, dt):
        """(power, peak current, off) of one feed-forward and law step."""
        off_current = self.smc.config.peak_current_max
        strain_rate = strain_rate if math.isfinite(strain_rate) else 0.0
        load_force = load_force if math.isfinite(load_force) else 0.0
        try:
            target = self.feedforward.energy_setpoint(
                setpoint.quantity, setpoint.value, strain=self.ff_strain.update(strain, dt),
                load_force=self.ff_load.update(load_force, dt))
        except FeedForwardError as err:
            return 0, off_current, ('feedforward_refused', str(err))
        try:
            command = self.smc.update(target, energy, dt, strain=strain,
                                      strain_rate=strain_rate)
        except SmcError as err:
            return 0, off_current, ('controller_refused', str(err))
        self.energy_setpoint = target
        self.switching_value = self.smc.last_s
        return command.power, command.peak_current, None

    def on_timer(self, now_ns: int) -> PowerCommand | None:
        """The watchdog: POWER -1 at the smallest peak current once the gate expires."""
        if not self.gate.expire(now_ns):
            return None
        return PowerCommand(self.gate.last_index, self.gate.last_stamp, -1,
                            self.smc.config.peak_current_min)
