"""
PI displacement (or strain) controller with limits, rate limit, anti-windup and feed-forward.

Tube paper Sec. IV, tube Fig. 8 (gains not printed; the actuator takes 0-2 kV). Per update::

    u_c = u_ff(r) + kp (b r - y) + I           # b: setpoint weight
    u   = rate_limit(clip(u_c, min, max))      # the applied output, V
    I  += ki (r - y) dt + kaw (u - u_c) dt     # back-calculation (or clamping, or none)

Invariants: u within the limits and the slew; a non-finite input or dt <= 0 changes nothing
(:class:`PiInputError`). Choices: docs/TUBE.md.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Callable, Literal

AntiWindup = Literal['back_calculation', 'clamping', 'none']


class PiConfigError(ValueError):
    """The PI controller was configured with a value it cannot take."""


class PiInputError(ValueError):
    """The PI controller was called with a non-finite input or a non-positive dt."""


@dataclasses.dataclass(frozen=True)
class PiConfig:
    """PI settings (units for displacement control; scale the gains for strain)."""

    kp: float = 3.0e6  # proportional gain, V/m, >= 0.
    ki: float = 2.0e7  # integral gain, V/(m s), >= 0.
    output_min: float = 0.0  # lowest command, V; 0 V.
    output_max: float = 2000.0  # highest command, V; 2000 V (the paper's 0-2 kV).
    rate_limit: float = math.inf  # largest output slew, V/s, > 0; inf disables.
    # 'back_calculation' (default), 'clamping' or 'none'.
    anti_windup: AntiWindup = 'back_calculation'
    # back-calculation gain, 1/s, >= 0; None means ki / kp (or 1/s when kp = 0).
    kaw: float | None = None
    setpoint_weight: float = 1.0  # b in kp (b r - y), in [0, 1]; 0 makes setpoint steps bumpless.
    # output before the first update and after reset, V, in the limits.
    initial_output: float = 0.0

    def __post_init__(self) -> None:
        for name in ('kp', 'ki'):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0.0):
                msg = f'PiConfig.{name} must be finite and >= 0, got {value}'
                raise PiConfigError(msg)
        for name in ('output_min', 'output_max', 'initial_output'):
            value = getattr(self, name)
            if not math.isfinite(value):
                msg = f'PiConfig.{name} must be finite, got {value}'
                raise PiConfigError(msg)
        if self.output_min >= self.output_max:
            msg = (f'PiConfig.output_min must be < output_max ({self.output_max}), got '
                   f'{self.output_min}')
            raise PiConfigError(msg)
        if not self.output_min <= self.initial_output <= self.output_max:
            msg = f'PiConfig.initial_output must be within the output limits, got ' \
                  f'{self.initial_output}'
            raise PiConfigError(msg)
        if math.isnan(self.rate_limit) or self.rate_limit <= 0.0:
            msg = f'PiConfig.rate_limit must be > 0 V/s (inf disables), got {self.rate_limit}'
            raise PiConfigError(msg)
        if self.anti_windup not in ('back_calculation', 'clamping', 'none'):
            msg = ("PiConfig.anti_windup must be 'back_calculation', 'clamping' or 'none', "
                   f'got {self.anti_windup!r}')
            raise PiConfigError(msg)
        if self.kaw is not None and not (math.isfinite(self.kaw) and self.kaw >= 0.0):
            msg = f'PiConfig.kaw must be finite and >= 0 1/s (or None), got {self.kaw}'
            raise PiConfigError(msg)
        if not 0.0 <= self.setpoint_weight <= 1.0:
            msg = f'PiConfig.setpoint_weight must be in [0, 1], got {self.setpoint_weight}'
            raise PiConfigError(msg)

    @property
    def back_calculation_gain(self) -> float:
        """kaw in use, 1/s."""
        if self.kaw is not None:
            return self.kaw
        return self.ki / self.kp if self.kp > 0.0 else 1.0


def closed_loop_error(config: PiConfig) -> str | None:
    """
    Why ``config`` cannot close a loop around a DEA (it deforms with V^2: a range below 0 V
    reverses the loop; kp = ki = 0 feeds nothing back), or None.
    """
    if config.output_min < 0.0:
        return (f'output_min must be >= 0 V in closed loop, got {config.output_min:g}: a DEA '
                'deforms with V^2, so a negative command reverses the loop\'s sign')
    if config.kp == 0.0 and config.ki == 0.0:
        return 'kp and ki are both 0: nothing is fed back (feedback none runs open loop)'
    return None


class PiController:
    """Discrete PI controller, one :meth:`update` per estimate; ``feed_forward``: u_ff(r) -> V."""

    def __init__(
        self,
        config: PiConfig | None = None,
        *,
        feed_forward: Callable[[float], float] | None = None,
    ) -> None:
        self.config = PiConfig() if config is None else config
        self._feed_forward = feed_forward
        self.reset()

    @property
    def integral(self) -> float:
        """Integrator state, V."""
        return self._integral

    @property
    def output(self) -> float:
        """The last applied output, V."""
        return self._output

    def reset(
        self,
        *,
        output: float | None = None,
        setpoint: float | None = None,
        measurement: float | None = None,
    ) -> None:
        """Clear the state, or continue from ``output``, V (bumpless)."""
        cfg = self.config
        if output is None:
            self._integral = 0.0
            self._output = cfg.initial_output
            return
        _check_finite('output', output)
        out = min(max(float(output), cfg.output_min), cfg.output_max)
        integral = out
        if setpoint is not None and measurement is not None:
            _check_finite('setpoint', setpoint)
            _check_finite('measurement', measurement)
            integral -= self._feed(setpoint) + cfg.kp * (
                cfg.setpoint_weight * setpoint - measurement)
        self._integral = integral
        self._output = out

    def _feed(self, setpoint: float) -> float:
        if self._feed_forward is None:
            return 0.0
        value = float(self._feed_forward(setpoint))
        if not math.isfinite(value):
            msg = f'feed-forward returned {value} V for setpoint {setpoint}'
            raise PiInputError(msg)
        return value

    def update(self, setpoint: float, measurement: float, dt: float) -> float:
        """One step: r and y in the gains' unit, dt > 0 s -> V (PiInputError: nothing changes)."""
        if not (math.isfinite(setpoint) and math.isfinite(measurement) and 0.0 < dt < math.inf):
            _check_step(dt, setpoint=setpoint, measurement=measurement)  # raises, says which
        cfg = self.config
        error = setpoint - measurement
        candidate = (self._feed(setpoint) + cfg.kp * (cfg.setpoint_weight * setpoint
                                                       - measurement) + self._integral)
        limited = min(max(candidate, cfg.output_min), cfg.output_max)
        step = cfg.rate_limit * dt
        applied = min(max(limited, self._output - step), self._output + step)
        self._integrate(error, candidate, applied, dt)
        self._output = applied
        return applied

    def open_loop(self, command: float, dt: float) -> float:
        """One open-loop step: ``command`` (V) clipped, rate limited, kept."""
        _check_step(dt, command=command)
        cfg = self.config
        target = min(max(command, cfg.output_min), cfg.output_max)
        step = cfg.rate_limit * dt
        applied = min(max(target, self._output - step), self._output + step)
        self.reset(output=applied)
        return applied

    def _integrate(self, error: float, candidate: float, applied: float, dt: float) -> None:
        """Advance the integrator with the configured anti-windup."""
        cfg = self.config
        increment = cfg.ki * error * dt
        if cfg.anti_windup == 'back_calculation':
            increment += cfg.back_calculation_gain * (applied - candidate) * dt
        elif cfg.anti_windup == 'clamping':
            held_high = applied < candidate and increment > 0.0
            held_low = applied > candidate and increment < 0.0
            if held_high or held_low:
                increment = 0.0
        self._integral += increment


def _check_finite(name: str, value: float) -> None:
    """Raise :class:`PiInputError` unless ``value`` is a finite number."""
    if not math.isfinite(value):
        msg = f'{name} must be finite, got {value}'
        raise PiInputError(msg)


def _check_step(dt: float, **inputs: float) -> None:
    """Raise :class:`PiInputError` unless every input is finite and dt > 0 s."""
    for name, value in inputs.items():
        _check_finite(name, value)
    _check_finite('dt', dt)
    if dt <= 0.0:
        msg = f'dt must be > 0 s, got {dt}'
        raise PiInputError(msg)
