"""
Setpoint waveforms as pure, vectorised functions of time (no state, no clock).

``value(t)``: a float (math) or an array (numpy, bit-equal). Tube paper Sec. IV: Table III's
shapes (0.2-0.6 mm, 0.05 Hz, at their minimum at phase 0) and tube Eq. 12 (the defaults of
:class:`MultiSine`); sweeps and step lists. SI units. Conventions: docs/TUBE.md.
"""

from __future__ import annotations

import bisect
import dataclasses
import math
from typing import Literal, Protocol

import numpy as np
from numpy.typing import ArrayLike
from numpy.typing import NDArray


class WaveformError(ValueError):
    """A waveform was configured with a value it cannot take."""


class Waveform(Protocol):
    """Anything with a vectorised ``value(t)``."""

    def value(self, t: ArrayLike) -> NDArray[np.float64] | float:
        """Setpoint at times ``t`` (s)."""
        ...


def _finite(name: str, value: float) -> None:
    if not math.isfinite(value):
        msg = f'{name} must be finite, got {value}'
        raise WaveformError(msg)


def _positive(name: str, value: float) -> None:
    if not (math.isfinite(value) and value > 0.0):
        msg = f'{name} must be finite and > 0, got {value}'
        raise WaveformError(msg)


def _out(values: NDArray[np.float64]) -> NDArray[np.float64] | float:
    return float(values) if np.ndim(values) == 0 else values


@dataclasses.dataclass(frozen=True)
class PeriodicWaveform:
    """Sine, sawtooth, square or triangle between ``minimum`` and ``maximum``."""

    # 'sine', 'sawtooth', 'square' or 'triangle'.
    shape: Literal['sine', 'sawtooth', 'square', 'triangle'] = 'sine'
    minimum: float = 0.2e-3  # lowest value; 0.2e-3 m (paper).
    maximum: float = 0.6e-3  # highest value; 0.6e-3 m (paper).
    frequency: float = 0.05  # Hz, > 0; 0.05 Hz (paper).
    # shift in periods, [0, 1); at phase 0 every shape is at its minimum at t = 0.
    phase: float = 0.0

    def __post_init__(self) -> None:
        if self.shape not in ('sine', 'sawtooth', 'square', 'triangle'):
            msg = ("PeriodicWaveform.shape must be 'sine', 'sawtooth', 'square' or "
                   f"'triangle', got {self.shape!r}")
            raise WaveformError(msg)
        _finite('PeriodicWaveform.minimum', self.minimum)
        _finite('PeriodicWaveform.maximum', self.maximum)
        if self.maximum < self.minimum:
            msg = f'PeriodicWaveform.maximum must be >= minimum ({self.minimum}), got ' \
                  f'{self.maximum}'
            raise WaveformError(msg)
        _positive('PeriodicWaveform.frequency', self.frequency)
        if not 0.0 <= self.phase < 1.0:
            msg = f'PeriodicWaveform.phase must be in [0, 1) periods, got {self.phase}'
            raise WaveformError(msg)

    @property
    def period(self) -> float:
        """s."""
        return 1.0 / self.frequency

    def value(self, t: ArrayLike) -> NDArray[np.float64] | float:
        """Setpoint at times ``t`` (s)."""
        one = isinstance(t, float)
        cycles = (t if one else np.asarray(t, dtype=float)) * self.frequency + self.phase
        frac = cycles % 1.0  # position in the period, [0, 1) (np.mod for an array)
        if self.shape == 'sine':
            unit = 0.5 - 0.5 * (math.cos if one else np.cos)(2.0 * math.pi * frac)
        elif self.shape == 'sawtooth':
            unit = frac
        elif self.shape == 'square':
            unit = float(frac >= 0.5) if one else (frac >= 0.5).astype(float)
        else:
            unit = 1.0 - abs(2.0 * frac - 1.0)
        value = self.minimum + (self.maximum - self.minimum) * unit
        return value if one else _out(value)


@dataclasses.dataclass(frozen=True)
class MultiSine:
    """r(t) = offset + sum_k a_k sin(2 pi f_k t + phi_k); defaults: tube Eq. 12, m."""

    amplitudes: tuple[float, ...] = (0.05e-3, 0.05e-3)  # a_k; (0.05e-3, 0.05e-3) m.
    # f_k, Hz; (0.05, 0.01) (0.1 pi and 0.02 pi rad/s).
    frequencies: tuple[float, ...] = (0.05, 0.01)
    phases: tuple[float, ...] = (0.0, math.pi)  # phi_k, rad; (0, pi).
    offset: float = 0.3e-3  # 0.3e-3 m.

    def __post_init__(self) -> None:
        for name in ('amplitudes', 'frequencies', 'phases'):
            object.__setattr__(self, name, tuple(float(x) for x in getattr(self, name)))
        n = len(self.amplitudes)
        if n == 0 or len(self.frequencies) != n or len(self.phases) != n:
            msg = (f'MultiSine amplitudes, frequencies and phases must be non-empty and of '
                   f'equal length, got {len(self.amplitudes)}, {len(self.frequencies)}, '
                   f'{len(self.phases)}')
            raise WaveformError(msg)
        for a, f, p in zip(self.amplitudes, self.frequencies, self.phases):
            _finite('MultiSine.amplitudes', a)
            _positive('MultiSine.frequencies', f)
            _finite('MultiSine.phases', p)
        _finite('MultiSine.offset', self.offset)

    def value(self, t: ArrayLike) -> NDArray[np.float64] | float:
        """Setpoint at times ``t`` (s), tube Eq. 12 by default."""
        one = isinstance(t, float)  # one setpoint (the node's, per block): float math
        t = t if one else np.asarray(t, dtype=float)
        out = self.offset if one else np.full(t.shape, self.offset)
        sin = math.sin if one else np.sin
        for a, f, p in zip(self.amplitudes, self.frequencies, self.phases):
            out = out + a * sin(2.0 * math.pi * f * t + p)
        return out if one else _out(out)


@dataclasses.dataclass(frozen=True)
class Sweep:
    """Frequency sweep (chirp) around an offset."""

    start_frequency: float = 0.02  # Hz at t = 0, > 0.
    end_frequency: float = 2.0  # Hz at t = duration, > 0.
    duration: float = 200.0  # s, > 0.
    offset: float = 0.4e-3  # value around which it oscillates (and holds outside [0, duration]).
    amplitude: float = 0.2e-3  # >= 0.
    # 'linear' or 'logarithmic' (geometric) frequency progression.
    method: Literal['linear', 'logarithmic'] = 'logarithmic'

    def __post_init__(self) -> None:
        _positive('Sweep.start_frequency', self.start_frequency)
        _positive('Sweep.end_frequency', self.end_frequency)
        _positive('Sweep.duration', self.duration)
        _finite('Sweep.offset', self.offset)
        if not (math.isfinite(self.amplitude) and self.amplitude >= 0.0):
            msg = f'Sweep.amplitude must be finite and >= 0, got {self.amplitude}'
            raise WaveformError(msg)
        if self.method not in ('linear', 'logarithmic'):
            msg = f"Sweep.method must be 'linear' or 'logarithmic', got {self.method!r}"
            raise WaveformError(msg)

    def frequency(self, t: ArrayLike) -> NDArray[np.float64] | float:
        """Instantaneous frequency at ``t`` (clamped to [0, duration]), Hz."""
        tau = np.clip(np.asarray(t, dtype=float), 0.0, self.duration) / self.duration
        f0, f1 = self.start_frequency, self.end_frequency
        if self.method == 'linear':
            return _out(f0 + (f1 - f0) * tau)
        return _out(f0 * (f1 / f0) ** tau)

    def _cycles(self, t: NDArray[np.float64]) -> NDArray[np.float64]:
        """Phase in cycles: the integral of the instantaneous frequency from 0 to t."""
        f0, f1, big_t = self.start_frequency, self.end_frequency, self.duration
        if self.method == 'linear':
            return f0 * t + 0.5 * (f1 - f0) / big_t * t * t
        if math.isclose(f0, f1):
            return f0 * t
        k = math.log(f1 / f0) / big_t
        return f0 * np.expm1(k * t) / k

    def value(self, t: ArrayLike) -> NDArray[np.float64] | float:
        """Setpoint at times ``t`` (s)."""
        t = np.asarray(t, dtype=float)
        inside = (t >= 0.0) & (t <= self.duration)
        tc = np.clip(t, 0.0, self.duration)
        wave = self.amplitude * np.sin(2.0 * np.pi * self._cycles(tc))
        return _out(self.offset + np.where(inside, wave, 0.0))


@dataclasses.dataclass(frozen=True)
class StepList:
    """Piecewise-constant setpoint: ((t_0, v_0), (t_1, v_1), ...), each value from its time on."""

    # (time s, value) pairs with strictly increasing times, non-empty.
    steps: tuple[tuple[float, float], ...] = ((0.0, 0.2e-3),)
    initial: float = 0.0  # value before the first step.

    def __post_init__(self) -> None:
        steps = tuple((float(t), float(v)) for t, v in self.steps)
        object.__setattr__(self, 'steps', steps)
        if not steps:
            msg = 'StepList.steps must hold at least one (time, value) pair'
            raise WaveformError(msg)
        times = [t for t, _ in steps]
        for t, v in steps:
            _finite('StepList step time', t)
            _finite('StepList step value', v)
        if any(b <= a for a, b in zip(times, times[1:])):
            msg = f'StepList step times must increase strictly, got {times}'
            raise WaveformError(msg)
        _finite('StepList.initial', self.initial)
        # the step times and the value after each (initial first), once: value() runs per block
        object.__setattr__(self, '_times', times)
        object.__setattr__(self, '_values', [float(self.initial)] + [v for _, v in steps])

    def value(self, t: ArrayLike) -> NDArray[np.float64] | float:
        """Setpoint at times ``t`` (s)."""
        if isinstance(t, float):  # one time: the value from the last step at or before it
            return self._values[bisect.bisect_right(self._times, t)]
        return _out(np.array(self._values)[np.searchsorted(
            self._times, np.asarray(t, dtype=float), side='right')])


@dataclasses.dataclass(frozen=True)
class Constant:
    """A setpoint that never changes."""

    level: float = 0.0

    def __post_init__(self) -> None:
        _finite('Constant.level', self.level)

    def value(self, t: ArrayLike) -> NDArray[np.float64] | float:
        """Setpoint at times ``t`` (s)."""
        return _out(np.full(np.shape(t), self.level))


SHAPES = ('sine', 'sawtooth', 'square', 'triangle', 'multisine', 'sweep', 'steps', 'constant')


def make_waveform(shape: str, s: dict) -> Waveform:
    """The waveform ``shape`` (:data:`SHAPES`) from the node's parameters ``s``."""
    if shape in ('sine', 'sawtooth', 'square', 'triangle'):
        return PeriodicWaveform(shape=shape, minimum=s['minimum'], maximum=s['maximum'],
                                frequency=s['frequency'], phase=s['phase'])
    if shape == 'multisine':
        return MultiSine(amplitudes=tuple(s['amplitudes']), frequencies=tuple(s['frequencies']),
                         phases=tuple(s['phases']), offset=s['offset'])
    if shape == 'sweep':
        return Sweep(start_frequency=s['sweep_start'], end_frequency=s['sweep_end'],
                     duration=s['sweep_duration'], offset=s['offset'],
                     amplitude=s['amplitude'], method=s['sweep_method'])
    if shape == 'steps':
        times, values = list(s['step_times']), list(s['step_values'])
        if len(times) != len(values):
            msg = (f'step_times and step_values must have the same length, got {len(times)} '
                   f'and {len(values)}')
            raise WaveformError(msg)
        return StepList(steps=tuple(zip(times, values)), initial=s['initial'])
    if shape == 'constant':
        return Constant(level=s['value'])
    msg = f'shape must be one of {", ".join(SHAPES)}, got {shape!r}'
    raise WaveformError(msg)
