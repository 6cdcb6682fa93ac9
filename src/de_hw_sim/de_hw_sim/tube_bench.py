"""
The tubular-actuator bench: HVA + probe + tube + monitors + laser sensor (a BenchModel).

Paper: 000_5ecb031110125d4a.txt, Sec. III. Per block: the probe phase from the stream index, the
HVA's terminal voltage (:mod:`de_hw_sim.hva`), the tube driven by the DC divider of tube Eq. (1),
the port current and ``v_p = v - 2 R_e i``, the monitors and the laser. Truth at the last sample
(force NaN: no load cell). Load range ``(-m g, max_load_force)``. Details: docs/TUBE.md, "The tube
bench".
"""

from __future__ import annotations

import dataclasses
import math

from de_node_common.codes import MODE_VOLTAGE
import numpy as np

from de_hw_sim.bench_model import BenchModelError
from de_hw_sim.bench_model import BlockOutput
from de_hw_sim.bench_model import Command
from de_hw_sim.bench_model import Truth
from de_hw_sim.checks import check_block_inputs
from de_hw_sim.checks import require_count
from de_hw_sim.checks import require_non_negative
from de_hw_sim.checks import require_positive
from de_hw_sim.checks import require_type
from de_hw_sim.hva import CURRENT_MONITOR
from de_hw_sim.hva import HighVoltageAmplifier
from de_hw_sim.hva import HvaConfig
from de_hw_sim.hva import Monitor
from de_hw_sim.hva import MonitorConfig
from de_hw_sim.hva import probe_phase
from de_hw_sim.hva import VOLTAGE_MONITOR
from de_hw_sim.tube import TubeConfig
from de_hw_sim.tube import TubeModel
from de_hw_sim.tube import TubePort


@dataclasses.dataclass(frozen=True)
class TubeHvaBenchConfig:
    """Parameters of the tube bench.
    ``sample_rate``: f_s, Hz (paper: 1024); ``probe_frequency``: f_p < f_s / 2, Hz (paper: 32);
    ``probe_amplitude``: at the HVA input, V, >= 0 (paper: 100); ``laser_noise``: m RMS, >= 0;
    ``noise``: False switches every noise source and quantiser off (tests only);
    ``current_sampling``: ``instantaneous`` or ``mean`` (charge-conserving); ``rated_voltage``: the
    terminal's bound, V, the probe included (paper: 0-2 kV actuation + the 100 V probe; the bench
    clips commands at ``rated_voltage - probe_amplitude``); ``max_load_force``: N, tension."""

    sample_rate: float = 1024.0
    probe_frequency: float = 32.0
    probe_amplitude: float = 100.0
    seed: int = 0
    tube: TubeConfig = dataclasses.field(default_factory=TubeConfig)
    hva: HvaConfig = dataclasses.field(default_factory=HvaConfig)
    voltage_monitor: MonitorConfig = VOLTAGE_MONITOR
    current_monitor: MonitorConfig = CURRENT_MONITOR
    laser_noise: float = 1.0e-6
    noise: bool = True
    current_sampling: str = 'instantaneous'
    rated_voltage: float = 2100.0
    max_load_force: float = 1.0

    def __post_init__(self) -> None:
        owner = 'TubeHvaBenchConfig'
        require_positive(owner, 'sample_rate', self.sample_rate, 'Hz')
        if not (
            math.isfinite(self.probe_frequency)
            and 0.0 < self.probe_frequency < 0.5 * self.sample_rate
        ):
            msg = (
                'TubeHvaBenchConfig.probe_frequency must be in (0, sample_rate / 2) = '
                f'(0, {0.5 * self.sample_rate}) Hz, got {self.probe_frequency}'
            )
            raise BenchModelError(msg)
        require_non_negative(owner, 'probe_amplitude', self.probe_amplitude, 'V')
        require_count(owner, 'seed', self.seed, 0)
        require_non_negative(owner, 'laser_noise', self.laser_noise, 'm')
        for name, kind in (
            ('tube', TubeConfig), ('hva', HvaConfig),
            ('voltage_monitor', MonitorConfig), ('current_monitor', MonitorConfig),
            ('noise', bool),
        ):
            require_type(owner, name, getattr(self, name), kind)
        require_positive(owner, 'rated_voltage', self.rated_voltage, 'V')
        require_positive(owner, 'max_load_force', self.max_load_force, 'N')
        if self.current_sampling not in ('instantaneous', 'mean'):
            msg = ("TubeHvaBenchConfig.current_sampling must be 'instantaneous' or 'mean', "
                   f'got {self.current_sampling!r}')
            raise BenchModelError(msg)


_NOISE_OFF = MonitorConfig(noise_rms=0.0, full_scale=1.0e300, bits=0)


class TubeHvaBench:
    """The paper's tube bench as a :class:`de_hw_sim.bench_model.BenchModel` (VOLTAGE only).
    ``compiled``: :func:`de_hw_sim.tube_kernel.bench_block` (True), the readable models (False),
    numba where installed (None)."""

    def __init__(self, config: TubeHvaBenchConfig | None = None,
                 compiled: bool | None = None) -> None:
        self.config = config if config is not None else TubeHvaBenchConfig()
        cfg = self.config
        self.sample_rate = cfg.sample_rate
        self.tube = TubeModel(cfg.tube, cfg.sample_rate, compiled=compiled)
        #: Which per-sample loop runs (:attr:`de_hw_sim.tube.TubeModel.kernel`).
        self.kernel = self.tube.kernel
        self.port = TubePort(cfg.tube)
        self._block = None  # (bench_block, k, e) when compiled
        if self.tube.kernel_constants is not None:
            from de_hw_sim import tube_kernel

            self._block = (tube_kernel.bench_block, self.tube.kernel_constants,
                           tube_kernel.bench_constants(self.tube, self.port,
                                                       cfg.probe_frequency, cfg.sample_rate))
        self.hva = HighVoltageAmplifier(cfg.hva, cfg.sample_rate)
        self.voltage_monitor = Monitor(cfg.voltage_monitor if cfg.noise else _NOISE_OFF)
        self.current_monitor = Monitor(cfg.current_monitor if cfg.noise else _NOISE_OFF)
        self._laser_noise = cfg.laser_noise if cfg.noise else 0.0
        self._rng = np.random.default_rng(cfg.seed)
        self._index = 0
        self._divider = self.port.divider()
        self._last_actuation = 0.0  # actuation voltage at the previous sample, V
        #: True terminal current of the last block, A (before the monitor).
        self.last_current = np.zeros(0)
        #: True terminal voltage of the last block, V (before the monitor).
        self.last_voltage = np.zeros(0)
        #: True elongation of the last block, m, at each sample.
        self.last_displacement = np.zeros(0)
        #: True capacitance of the last block, F, at each sample.
        self.last_capacitance = np.zeros(0)

    @property
    def load_range(self) -> tuple[float, float]:
        """The external load forces the model takes, N: (-m g, max_load_force)."""
        return -self.config.tube.weight, self.config.max_load_force

    @property
    def next_index(self) -> int:
        """Stream index of the next block's first sample."""
        return self._index

    def simulate_block(
        self, command: Command, n_samples: int, load_force: float
    ) -> BlockOutput:
        """Advance ``n_samples`` (>= 1) with ``command.voltage`` held (plus the probe);
        ``load_force``: N on top of the weight, tension +. Raises BenchModelError for a POWER
        command."""
        if command.mode != MODE_VOLTAGE:
            msg = (
                'the tube bench is driven by a high-voltage amplifier: '
                'it takes VOLTAGE commands only'
            )
            raise BenchModelError(msg)
        check_block_inputs('tube', n_samples, load_force, self.load_range)
        cfg = self.config
        phase = probe_phase(self._index, int(n_samples), cfg.sample_rate, cfg.probe_frequency)
        out = self.hva.drive(
            command.voltage, cfg.probe_amplitude, phase, cfg.probe_frequency,
            self.tube.current_capacitance,
        )
        if self._block is not None:
            capacitance, displacement, current = self._after_amplifier_compiled(out, load_force)
        else:
            trace = self.tube.advance(out.voltage * self._divider, load_force)
            capacitance, displacement = trace.capacitance, trace.displacement
            current = self.port.current(
                out.actuation, out.slope, out.probe, out.probe_quadrature, cfg.probe_frequency,
                capacitance, trace.capacitance_rate,
            )
            if cfg.current_sampling == 'mean':
                # the charge of each settled actuation step, C dv_p, into the sample after it
                # (ramps where a limit acts are in the current already, as C dv/dt)
                previous = np.concatenate([[self._last_actuation], out.actuation[:-1]])
                step = np.where(out.limited, 0.0, out.actuation - previous)
                current = current + capacitance * step * self._divider * cfg.sample_rate
        self._last_actuation = float(out.actuation[-1])
        self._index += int(n_samples)
        self.last_current = current
        self.last_voltage = out.voltage
        self.last_displacement = displacement
        self.last_capacitance = capacitance
        v_meas = self.voltage_monitor.measure(out.voltage, self._rng)
        i_meas = self.current_monitor.measure(current, self._rng)
        z = float(displacement[-1])
        if self._laser_noise > 0.0:
            z += float(self._rng.normal(0.0, self._laser_noise))
        cap = float(capacitance[-1])
        v_p = float(out.voltage[-1] - cfg.tube.series_resistance * current[-1])
        truth = Truth(
            displacement=z,
            strain=z / cfg.tube.tube_length,
            force=math.nan,
            capacitance=cap,
            charge=cap * v_p,
            energy=0.5 * cap * v_p * v_p,
            voltage_p=v_p,
        )
        return BlockOutput(voltage=v_meas, current=i_meas, truth=truth)

    def _after_amplifier_compiled(self, out, load_force: float):
        """(C, z, the true current) of the block from the kernel, the tube's state advanced."""
        block, k, e = self._block
        s_ext = self.tube.axial_stress(load_force)
        capacitance, displacement, current = np.empty((3, out.voltage.shape[0]))
        state = np.array(self.tube.state, dtype=np.float64)
        block(out.voltage, out.actuation, out.slope, out.probe, out.probe_quadrature,
              out.limited, k, e, s_ext, state, self._last_actuation,
              self.config.current_sampling == 'mean', capacitance, displacement, current)
        self.tube.state = state
        return capacitance, displacement, current
