"""
High-voltage amplifier, probing signal and ADC monitors of the tubular-actuator bench.

Paper: 000_5ecb031110125d4a.txt, Sec. II, III.B (5HVA24-BP1-F, DS1104 at 1024 Hz). At the sample
instants: the held command, the probe ``A sin(2 pi f_p t)`` through ``1 / (1 + j f / f_c)`` (with
its quadrature), the slew and current limits (``dv/dt <= I_max / C``) and the output range; the
monitors add white noise, a uniform quantiser and clipping. Choices: docs/TUBE.md, "The
high-voltage amplifier and the monitors".
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
from numpy.typing import NDArray

from de_hw_sim.bench_model import BenchModelError
from de_hw_sim.checks import require_non_negative
from de_hw_sim.checks import require_positive


@dataclasses.dataclass(frozen=True)
class HvaConfig:
    """Parameters of the high-voltage amplifier: ``bandwidth``: -3 dB f_c, Hz; ``voltage_min``,
    ``voltage_max``: output range, V; ``slew_rate``: V/s; ``current_limit``: A."""

    bandwidth: float = 2.0e3
    voltage_min: float = -5.0e3
    voltage_max: float = 5.0e3
    slew_rate: float = 5.0e6
    current_limit: float = 1.0e-3

    def __post_init__(self) -> None:
        for name in ('bandwidth', 'slew_rate', 'current_limit'):
            require_positive('HvaConfig', name, getattr(self, name))
        for name in ('voltage_min', 'voltage_max'):
            value = getattr(self, name)
            if not math.isfinite(value):
                msg = f'HvaConfig.{name} must be finite, got {value}'
                raise BenchModelError(msg)
        if not self.voltage_min < self.voltage_max:
            msg = (
                f'HvaConfig.voltage_min must be < voltage_max, got {self.voltage_min} '
                f'and {self.voltage_max}'
            )
            raise BenchModelError(msg)


def probe_phase(
    first_index: int, n_samples: int, sample_rate: float, frequency: float
) -> NDArray[np.float64]:
    """Phase of the probe at samples ``first_index ..`` (``n_samples`` of them), rad, in [0, 2 pi).
    ``2 pi ((f_p k) mod f_s) / f_s`` from the stream index, never accumulated: continuous across
    blocks of any size, exact for any index below 2**53 / f_p."""
    k = np.arange(first_index, first_index + n_samples, dtype=np.float64)
    return (2.0 * math.pi / sample_rate) * np.mod(frequency * k, sample_rate)


@dataclasses.dataclass(frozen=True)
class HvaOutput:
    """The amplifier output at the sample instants of one block, split for the port model.
    ``voltage``: terminal voltage, V; ``actuation``: the slowly varying part, V; ``probe``: ``|H| A
    sin(phi + arg H)``, V (0 where a limit acts); ``probe_quadrature``: ``|H| A cos(phi + arg H)``,
    V; ``slope``: d(actuation)/dt, V/s; ``limited``: where a limit or the range acts. Without a
    limit ``slope`` and ``limited`` are read-only arrays shared between blocks of that length."""

    voltage: NDArray[np.float64]
    actuation: NDArray[np.float64]
    probe: NDArray[np.float64]
    probe_quadrature: NDArray[np.float64]
    slope: NDArray[np.float64]
    limited: NDArray[np.bool_]


class HighVoltageAmplifier:
    """A voltage amplifier with first-order small-signal response, range, slew and current limits;
    ``sample_rate`` in Hz, ``initial_voltage`` in V."""

    def __init__(
        self, config: HvaConfig, sample_rate: float, initial_voltage: float = 0.0
    ) -> None:
        require_positive('HighVoltageAmplifier', 'sample_rate', sample_rate, 'Hz')
        self.config = config
        self.sample_rate = float(sample_rate)
        self._last = float(initial_voltage)
        # the probe's phase shift arg H and gain |H| at the last probe frequency (drive)
        self._probe_frequency = math.nan
        self._probe_shift = self._probe_gain = 0.0
        self._settled: tuple[NDArray[np.float64], NDArray[np.bool_]] = (
            np.zeros(0), np.zeros(0, dtype=bool))

    @property
    def output_voltage(self) -> float:
        """Output voltage at the last simulated sample, V."""
        return self._last

    def response(self, frequency: float) -> complex:
        """Small-signal response ``H(j 2 pi f) = 1 / (1 + j f / f_c)`` (first order).
        ``frequency``: f, Hz; returns complex gain."""
        return 1.0 / complex(1.0, frequency / self.config.bandwidth)

    def max_step(self, load_capacitance: float) -> float:
        """Largest output change in one sample period, V: slew and current limits.
        ``load_capacitance``: load capacitance, F (the current limit's dv/dt = I / C)."""
        rate = self.config.slew_rate
        if load_capacitance > 0.0:
            rate = min(rate, self.config.current_limit / load_capacitance)
        return rate / self.sample_rate

    def drive(
        self,
        command: float,
        probe_amplitude: float,
        phase: NDArray[np.float64],
        probe_frequency: float,
        load_capacitance: float,
    ) -> HvaOutput:
        """Output voltage for one block: held ``command`` (V) plus the probe (amplitude V at the
        input, ``phase`` per sample from :func:`probe_phase`, ``probe_frequency`` Hz), limited by
        ``load_capacitance`` (F, at the block start)."""
        cfg = self.config
        if probe_frequency != self._probe_frequency:
            h = self.response(probe_frequency)
            self._probe_frequency = probe_frequency
            self._probe_shift, self._probe_gain = math.atan2(h.imag, h.real), abs(h)
        shifted = phase + self._probe_shift
        gain = self._probe_gain * probe_amplitude
        probe = gain * np.sin(shifted)
        quadrature = gain * np.cos(shifted)
        linear = command + probe
        n = linear.shape[0]
        step = self.max_step(load_capacitance)
        if (cfg.voltage_min <= np.minimum.reduce(linear)
                and np.maximum.reduce(linear) <= cfg.voltage_max
                and abs(linear[0] - self._last) <= step
                and (n == 1 or np.maximum.reduce(np.abs(linear[1:] - linear[:-1])) <= step)):
            # Fast path: no limit acts anywhere in the block.
            self._last = float(linear[-1])
            zeros, unlimited = self._settled_arrays(n)
            return HvaOutput(
                voltage=linear, actuation=np.full(n, float(command)), probe=probe,
                probe_quadrature=quadrature, slope=zeros, limited=unlimited,
            )
        voltage, limited = self._limit(linear, step)
        actuation = np.where(limited, voltage, command)
        slope = np.zeros(n)
        slope[0] = (voltage[0] - self._last) * self.sample_rate
        slope[1:] = np.diff(voltage) * self.sample_rate
        slope = np.where(limited, slope, 0.0)
        self._last = float(voltage[-1])
        return HvaOutput(
            voltage=voltage, actuation=actuation, probe=np.where(limited, 0.0, probe),
            probe_quadrature=np.where(limited, 0.0, quadrature), slope=slope,
            limited=limited,
        )

    def _settled_arrays(self, n: int) -> tuple[NDArray[np.float64], NDArray[np.bool_]]:
        """The slope (0 V/s) and the limit flags (none) of a settled block of ``n`` samples,
        read-only and shared by the blocks of that length."""
        zeros, unlimited = self._settled
        if zeros.shape[0] != n:
            zeros, unlimited = np.zeros(n), np.zeros(n, dtype=bool)
            zeros.flags.writeable = unlimited.flags.writeable = False
            self._settled = zeros, unlimited
        return zeros, unlimited

    def _limit(
        self, linear: NDArray[np.float64], step: float
    ) -> tuple[NDArray[np.float64], NDArray[np.bool_]]:
        """Per-sample slew/current limit, then clipping (the slow path)."""
        lo = self.config.voltage_min
        hi = self.config.voltage_max
        out = np.empty_like(linear)
        limited = np.zeros(linear.shape[0], dtype=bool)
        last = self._last
        for k, target in enumerate(linear.tolist()):
            delta = target - last
            if delta > step:
                value, hit = last + step, True
            elif delta < -step:
                value, hit = last - step, True
            else:
                value, hit = target, False
            if value > hi:
                value, hit = hi, True
            elif value < lo:
                value, hit = lo, True
            out[k] = value
            limited[k] = hit
            last = value
        return out, limited


@dataclasses.dataclass(frozen=True)
class MonitorConfig:
    """An analog monitor sampled by an ADC: ``noise_rms`` (white, in the measured unit),
    ``full_scale`` (reads ``[-full_scale, full_scale]``), ``bits`` (0: no quantisation, tests
    only)."""

    noise_rms: float
    full_scale: float
    bits: int = 16

    def __post_init__(self) -> None:
        require_non_negative('MonitorConfig', 'noise_rms', self.noise_rms)
        require_positive('MonitorConfig', 'full_scale', self.full_scale)
        if not (isinstance(self.bits, int) and 0 <= self.bits <= 32):
            msg = f'MonitorConfig.bits must be an integer in 0..32, got {self.bits!r}'
            raise BenchModelError(msg)

    @property
    def lsb(self) -> float:
        """Quantisation step, in the measured unit (0 without quantisation)."""
        if self.bits == 0:
            return 0.0
        return 2.0 * self.full_scale / 2.0 ** self.bits

    @property
    def total_noise_rms(self) -> float:
        """Analog noise and quantisation noise (LSB / sqrt 12) combined, RMS."""
        return math.hypot(self.noise_rms, self.lsb / math.sqrt(12.0))


#: Current monitor default: 5 nA RMS, +-200 uA, 16 bit (see the module docstring).
CURRENT_MONITOR = MonitorConfig(noise_rms=5.0e-9, full_scale=200.0e-6, bits=16)
#: Voltage monitor default: 0.05 V RMS, +-5 kV, 16 bit (see the module docstring).
VOLTAGE_MONITOR = MonitorConfig(noise_rms=0.05, full_scale=5.0e3, bits=16)


class Monitor:
    """A monitor channel: adds noise, clips to full scale and quantises, like the ADC.
    ``config``: the channel's noise, range and resolution."""

    def __init__(self, config: MonitorConfig) -> None:
        self.config = config
        self._lsb = config.lsb

    def measure(
        self, values: NDArray[np.float64], rng: np.random.Generator
    ) -> NDArray[np.float64]:
        """Noisy, clipped, quantised samples of ``values`` (one ``rng`` draw per sample when
        noisy)."""
        cfg = self.config
        out = np.asarray(values, dtype=np.float64)
        if cfg.noise_rms > 0.0:
            out = out + rng.normal(0.0, cfg.noise_rms, out.shape[0])
        # np.clip and np.round without their Python wrappers: the same ufuncs (round half to
        # even: np.round with no decimals is np.rint)
        out = np.minimum(np.maximum(out, -cfg.full_scale), cfg.full_scale)
        lsb = self._lsb
        if lsb > 0.0:
            out = np.rint(out / lsb) * lsb
        return out
