"""
The PI loop's per-measurement step, shared by ``pi_controller`` and the tube replica (no rclpy).

Tube paper Sec. IV: one VOLTAGE command per measurement, through the measurement gate; the
setpoint in force at the stamp plus ``preview``; closed loop :meth:`PiController.update`,
open loop :meth:`PiController.open_loop`, dt from the accepted stamps. Invariants: a refused
stamp, a missing setpoint or a non-finite input hold the output; after a timeout 0 V.
"""

from __future__ import annotations

import dataclasses
import math

from numpy.polynomial import Polynomial

from de_controllers.pi import closed_loop_error
from de_controllers.pi import PiConfig
from de_controllers.pi import PiConfigError
from de_controllers.pi import PiController
from de_controllers.pi import PiInputError
from de_controllers.setpoint_queue import SetpointQueue
from de_node_common.measurement_gate import GateVerdict
from de_node_common.measurement_gate import MeasurementGate


@dataclasses.dataclass(frozen=True)
class VoltageCommand:
    """A VOLTAGE command to publish: answers ``last_index``, stamped ``stamp_ns`` (ns), V."""

    last_index: int
    stamp_ns: int | None
    voltage: float


@dataclasses.dataclass(frozen=True)
class PiStep:
    """What one measurement gave: the command, the gate's verdict, why the output was held."""

    command: VoltageCommand
    gate: GateVerdict
    held: str = ''  # the PI refused its input ('' else)


class PiLoop:
    """
    One PI loop: controller, setpoints, gate; ``feed_forward`` u_ff(r) (V) or None; times in s.
    """

    def __init__(self, config: PiConfig, setpoints: SetpointQueue, gate: MeasurementGate, *,
                 open_loop: bool = False, feed_forward=None, preview: float = 0.0,
                 sample_time: float = 1.0 / 32.0) -> None:
        self.pi = PiController(config, feed_forward=feed_forward)
        self.setpoints = setpoints
        self.gate = gate
        self.open_loop = open_loop
        self.preview_ns = round(preview * 1e9)
        self.sample_time = sample_time

    def reconfigure(self, config: PiConfig) -> None:
        """New gains and limits, bumpless: the PI continues from the applied output."""
        output = self.pi.output
        self.pi.config = config
        self.pi.reset(output=output)

    def on_setpoint(self, quantity: int, value: float, stamp_ns: int) -> str | None:
        """Offer a setpoint; None when accepted, else why it was refused."""
        return self.setpoints.push(quantity, value, stamp_ns)

    def on_measurement(self, last_index: int, stamp_ns: int, measurement: float,
                       now_ns: int = 0) -> PiStep:
        """
        Answer y (m or 1; NaN open loop) of ``last_index`` at ``stamp_ns``, heard at ``now_ns``.
        """
        verdict = self.gate.admit(stamp_ns, last_index, now_ns)
        if not verdict.accepted:
            return PiStep(VoltageCommand(last_index, self.gate.last_stamp, self.pi.output),
                          verdict)
        step = verdict.stamp.step
        target = self.setpoints.at(stamp_ns + self.preview_ns)
        dt = self.sample_time if step is None else step * 1e-9
        voltage, held = self.pi.output, ''
        if target is not None:
            try:
                if self.open_loop:
                    voltage = self.pi.open_loop(target.value, dt)
                else:
                    voltage = self.pi.update(target.value, measurement, dt)
            except PiInputError as err:
                held = str(err)
        return PiStep(VoltageCommand(last_index, stamp_ns, float(voltage)), verdict, held)

    def on_timer(self, now_ns: int) -> VoltageCommand | None:
        """The watchdog: 0 V (the PI restarts from it) once the gate expires, else None."""
        if not self.gate.expire(now_ns):
            return None
        self.pi.reset(output=0.0)
        return VoltageCommand(self.gate.last_index, self.gate.last_stamp or 0, 0.0)


def config_from_parameters(p: dict, closed_loop: bool) -> PiConfig:
    """The PiConfig of the node's parameters (rate_limit 0: none; kaw < 0: ki / kp)."""
    config = PiConfig(
        kp=p['kp'], ki=p['ki'], output_min=p['output_min'], output_max=p['output_max'],
        rate_limit=p['rate_limit'] if p['rate_limit'] > 0.0 else math.inf,
        anti_windup=p['anti_windup'], kaw=None if p['kaw'] < 0.0 else p['kaw'],
        setpoint_weight=p['setpoint_weight'],
        initial_output=min(max(0.0, p['output_min']), p['output_max']))
    reason = closed_loop_error(config) if closed_loop else None
    if reason is not None:
        raise PiConfigError(reason)
    return config


def feed_forward_from(coefficients) -> Polynomial | None:
    """u_ff(r) = sum c_k r^k, V (ascending powers), or None when every c_k is 0."""
    values = [float(c) for c in coefficients]
    if not all(math.isfinite(c) for c in values):
        msg = f'parameter feed_forward must be finite, got {values}'
        raise PiConfigError(msg)
    return Polynomial(values) if any(values) else None
