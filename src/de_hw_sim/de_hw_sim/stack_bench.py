"""
The stack bench: DE stack transducer on the bidirectional flyback converter, with sensors.

Hoffstadt & Maas (2019), Section 5.1 and Table 1; a :class:`de_hw_sim.bench_model.BenchModel`. Per
sample the converter moves a charge ``dq``, then the stack advances one sample with ``i = dq / T``
held (:mod:`de_hw_sim.stack_kernel`). ``mechanics``: ``free`` (the ``load`` input acts, -1000 ..
+50 N), ``blocked`` or ``position`` (the drive holds the strain; ``truth.force`` is the load
cell's). Measured: ``v_DE = v_p + R_s i_DE`` (stack Eq. 12) and ``i_DE``, sample averages plus
noise; truth at the block's last sample. Details: docs/STACK.md, "The stack bench: sensors,
mechanics, rates and load".
"""

from __future__ import annotations

import dataclasses
import math

from de_models.stack import capacitance as stack_capacitance
from de_models.stack import StackParameters
from de_models.stack import static_strain_at_voltage
from de_node_common import jit
from de_node_common.codes import MODE_POWER
from de_node_common.codes import MODE_VOLTAGE
import numpy as np
from numpy.typing import NDArray

from de_hw_sim import stack_kernel
from de_hw_sim.bench_model import BenchModelError
from de_hw_sim.bench_model import BlockOutput
from de_hw_sim.bench_model import Command
from de_hw_sim.checks import check_block_inputs
from de_hw_sim.checks import require_count
from de_hw_sim.checks import require_non_negative
from de_hw_sim.checks import require_positive
from de_hw_sim.checks import require_type
from de_hw_sim.flyback import FlybackConfig
from de_hw_sim.flyback import FlybackError
from de_hw_sim.stack import DriveConfig
from de_hw_sim.stack import StackModelError
from de_hw_sim.stack import STRAIN_MAX
from de_hw_sim.stack import STRAIN_MIN

MECHANICS = ('free', 'blocked', 'position')
# The external load the free stack takes, N (tension positive; module doc).
LOAD_RANGE = (-1000.0, 50.0)


@dataclasses.dataclass(frozen=True)
class StackFlybackBenchConfig:
    """Parameters of the stack bench.
    ``sample_rate``: Hz (f_DSP = 20 kHz, Section 5.1); ``substeps``: RK4 steps per sample, >= 1,
    more where ``max_step`` (s) asks for them; ``voltage_noise`` (V), ``current_noise`` (A),
    ``displacement_noise`` (m), ``force_noise`` (N): RMS sensor noise; ``seed``: int >= 0;
    ``initial_voltage``: v_p at t = 0, V, the stack at rest at its static strain (free) or at the
    drive's first strain (held); ``mechanics``: ``free``, ``blocked`` (``drive`` has exactly one
    step) or ``position``."""

    stack: StackParameters = dataclasses.field(default_factory=StackParameters)
    flyback: FlybackConfig = dataclasses.field(default_factory=FlybackConfig)
    sample_rate: float = 20000.0
    substeps: int = 2
    max_step: float = 25.0e-6
    voltage_noise: float = 2.0
    current_noise: float = 2.0e-6
    displacement_noise: float = 0.5e-6
    force_noise: float = 5.0e-3
    seed: int = 0
    initial_voltage: float = 0.0
    mechanics: str = 'free'
    drive: DriveConfig = dataclasses.field(default_factory=DriveConfig)

    def __post_init__(self) -> None:
        owner = 'StackFlybackBenchConfig'
        for name, kind in (('stack', StackParameters), ('flyback', FlybackConfig),
                           ('drive', DriveConfig)):
            require_type(owner, name, getattr(self, name), kind)
        require_positive(owner, 'sample_rate', self.sample_rate, 'Hz')
        require_count(owner, 'substeps', self.substeps, 1)
        require_positive(owner, 'max_step', self.max_step, 's')
        for name, unit in (('voltage_noise', 'V'), ('current_noise', 'A'),
                           ('displacement_noise', 'm'), ('force_noise', 'N'),
                           ('initial_voltage', 'V')):
            require_non_negative(owner, name, getattr(self, name), unit)
        require_count(owner, 'seed', self.seed, 0)
        if self.mechanics not in MECHANICS:
            msg = (f'StackFlybackBenchConfig.mechanics must be one of {", ".join(MECHANICS)}, '
                   f'got {self.mechanics!r}')
            raise BenchModelError(msg)
        if self.mechanics == 'blocked' and len(self.drive.step_times) != 1:
            msg = ('StackFlybackBenchConfig: mechanics blocked holds one strain, but the drive '
                   f'has {len(self.drive.step_times)} steps (use mechanics position)')
            raise BenchModelError(msg)
        u0 = 0.5 * self.stack.c_p0 * self.initial_voltage ** 2
        if u0 > self.flyback.max_energy:
            msg = (f'StackFlybackBenchConfig.initial_voltage {self.initial_voltage} V puts '
                   f'{u0} J above the cut-off max_energy {self.flyback.max_energy} J')
            raise BenchModelError(msg)
        if self.initial_voltage > self.flyback.max_voltage:
            msg = (f'StackFlybackBenchConfig.initial_voltage {self.initial_voltage} V is above '
                   f'the cut-off max_voltage {self.flyback.max_voltage} V')
            raise BenchModelError(msg)


class StackFlybackBench:
    """DE stack transducer + bidirectional flyback converter + sensors, block by block.
    The per-sample loop is :func:`de_hw_sim.stack_kernel.run_block`; ``compiled``: numba (True),
    its Python original (False), numba where installed (None); :attr:`kernel` says which runs."""

    def __init__(
        self, config: StackFlybackBenchConfig | None = None, *, compiled: bool | None = None,
    ) -> None:
        self.config = StackFlybackBenchConfig() if config is None else config
        cfg = self.config
        if compiled is None:
            compiled = jit.AVAILABLE
        elif compiled and not jit.AVAILABLE:
            msg = f'the compiled stack bench kernel needs numba: {jit.IMPORT_ERROR}'
            raise BenchModelError(msg)
        self.kernel = 'compiled (numba)' if compiled else 'pure Python'
        self.sample_rate = cfg.sample_rate
        self._dt = 1.0 / cfg.sample_rate
        # no RK4 step longer than max_step (module doc); the 1e-9 keeps 20 kHz at 2 exactly
        self.substeps = max(cfg.substeps, math.ceil(self._dt / cfg.max_step - 1e-9))
        self.held = cfg.mechanics != 'free'
        self._load_range = (-math.inf, math.inf) if self.held else LOAD_RANGE
        if self.held:
            eps0 = cfg.drive.reference(0.0)
        else:
            eps0 = 0.0
            if cfg.initial_voltage > 0.0:
                eps0 = static_strain_at_voltage(cfg.initial_voltage, 0.0, cfg.stack)
        q0 = float(stack_capacitance(eps0, cfg.stack)) * cfg.initial_voltage
        w = stack_kernel.workspace(
            cfg.stack, cfg.flyback, cfg.drive, sample_time=self._dt, substeps=self.substeps,
            held=self.held, load_range=self._load_range, voltage_noise=cfg.voltage_noise,
            current_noise=cfg.current_noise, displacement_noise=cfg.displacement_noise,
            force_noise=cfg.force_noise, eps=eps0, charge=q0)
        if compiled:
            self._w = np.array(w)
            self._buffer = np.ravel
            # every call passes these types: Command holds its fields as int / float, the
            # block size is an int, the load a float, and every array is 1-D float64 in C
            # order (the workspace, the noise buffer from np.ravel / np.concatenate, and the
            # outputs from np.empty)
            self._run = jit.typed_entry(stack_kernel.run_block, 1, 0, 0, 0.0, 0.0, 0.0,
                                        self._w, self._w, self._w, self._w)
        else:
            self._run = stack_kernel.run_block.py_func
            self._w = w
            self._buffer = _as_list
        signal_seed, sensor_seed = np.random.SeedSequence(cfg.seed).spawn(2)
        self._signal_rng = np.random.default_rng(signal_seed)
        self._sensor_rng = np.random.default_rng(sensor_seed)
        # Standard normals of both generators drawn ahead in chunks into one buffer, consumed
        # in stream order from the cursors in the workspace: the same numbers as drawing each
        # block's own (a generator does not depend on how it is split). Empty at first: the
        # first block tops it up.
        self._normals = self._buffer(np.empty(0))

    def simulate_block(
        self, command: Command, n_samples: int, load_force: float
    ) -> BlockOutput:
        """Advance ``n_samples`` samples under ``command`` with ``load_force`` (N, tension +) held
        (checked, without effect in the held mechanics); returns measured ``v_DE`` (V), ``i_DE``
        (A) per sample and the truth at the last sample."""
        if n_samples.__class__ is not int or n_samples < 1:
            check_block_inputs('stack', n_samples, load_force, self._load_range)
            n_samples = int(n_samples)  # an integer type of numpy's
        v_out = _empty(n_samples)
        i_out = _empty(n_samples)
        status, truth = self._run(n_samples, command.mode, command.power, command.voltage,
                                  command.peak_current, float(load_force), self._w,
                                  self._normals, v_out, i_out)
        while status != _OK:  # the noise to top up (rare: every 1024 samples), or an error
            self._recover(status, truth, command, n_samples, load_force)
            status, truth = self._run(n_samples, command.mode, command.power, command.voltage,
                                      command.peak_current, float(load_force), self._w,
                                      self._normals, v_out, i_out)
        return BlockOutput(v_out, i_out, truth)

    def _recover(self, status: int, values: tuple[float, ...], command: Command,
                 n_samples: int, load_force: float) -> None:
        """Top up the noise stream the kernel asks for, or raise the error of its status."""
        if status == stack_kernel.NOISE_SHORT:
            self._top_up(signal=n_samples)
        elif status == stack_kernel.SENSOR_SHORT:
            self._top_up(sensor=1)
        elif status == stack_kernel.BAD_BLOCK:
            check_block_inputs('stack', n_samples, load_force, self._load_range)
        else:
            raise self._error(status, values, command, load_force)

    def _top_up(self, *, signal: int = 0, sensor: int = 0) -> None:
        """Keep each stream's pairs from its cursor on, and draw at least ``signal`` (``sensor``)
        fresh pairs of the signal (sensor) generator after them; the cursors follow."""
        w = self._w
        streams = []
        for at, rng, pairs in ((stack_kernel.C_NOISE_AT, self._signal_rng, signal),
                               (stack_kernel.C_SENSOR_AT, self._sensor_rng, sensor)):
            kept = self._normals[2 * int(w[at]):2 * int(w[at + 1])]
            if pairs:
                fresh = self._buffer(rng.standard_normal((max(pairs, _CHUNK), 2)))
                kept = (np.concatenate((kept, fresh)) if isinstance(fresh, np.ndarray)
                        else kept + fresh)
            streams.append(kept)
        signal_pairs = len(streams[0]) // 2
        w[stack_kernel.C_NOISE_AT] = 0.0
        w[stack_kernel.C_NOISE_END] = w[stack_kernel.C_SENSOR_AT] = float(signal_pairs)
        w[stack_kernel.C_SENSOR_END] = float(signal_pairs + len(streams[1]) // 2)
        self._normals = (np.concatenate(streams) if isinstance(streams[0], np.ndarray)
                         else streams[0] + streams[1])

    def _error(self, status: int, values: tuple[float, ...], command: Command,
               load_force: float) -> BenchModelError:
        """The error of a failed block, worded as the readable models word it."""
        if status == stack_kernel.STRAIN_OUT_OF_RANGE:
            msg = (f'stack strain left the model range ({STRAIN_MIN}, {STRAIN_MAX}): '
                   f'eps = {values[0]} (load force {load_force} N, charge {values[1]} C)')
            return StackModelError(msg)
        if status == stack_kernel.HELD_NOT_FINITE:
            return StackModelError(f'held stack state is not finite: {tuple(values[:4])!r}')
        if status == stack_kernel.BAD_MODE:
            msg = (f'mode must be {MODE_VOLTAGE} (VOLTAGE) or {MODE_POWER} (POWER), '
                   f'got {command.mode}')
            return FlybackError(msg)
        msg = (f'peak_current {values[0]} A exceeds FlybackConfig.max_peak_current '
               f'{self.config.flyback.max_peak_current} A')
        return FlybackError(msg)

    @property
    def load_range(self) -> tuple[float, float]:
        """The external load forces taken, N: LOAD_RANGE free, any finite force held."""
        return self._load_range

    @property
    def state(self) -> NDArray[np.float64]:
        """Stack state at the next sample: [eps (1), eps_dot (1/s), eps_1 (1), q_p (C)]."""
        w = self._w
        return np.array([w[stack_kernel.S_EPS], w[stack_kernel.S_EPS_DOT],
                         w[stack_kernel.S_EPS_1], w[stack_kernel.S_Q]], dtype=float)

    @property
    def sample_index(self) -> int:
        """Stream index of the next sample."""
        return int(self._w[stack_kernel.S_SAMPLE_INDEX])

    @property
    def packets(self) -> int:
        """Energy packets the converter completed so far."""
        return int(self._w[stack_kernel.S_PACKETS])

    @property
    def protection_events(self) -> int:
        """Over-voltage protection trips of the power stage so far (module doc)."""
        return int(self._w[stack_kernel.S_PROTECTION_EVENTS])

    @property
    def protection_energy(self) -> float:
        """Energy the over-voltage protection took out of C_p so far, J."""
        return float(self._w[stack_kernel.S_PROTECTION_ENERGY])

    @property
    def energy(self) -> float:
        """Field energy U_c,diel at the next sample, J (stack Eq. 11)."""
        w = self._w
        stack = self.config.stack
        c_p = stack_capacitance(float(w[stack_kernel.S_EPS]), stack)
        return float(0.5 * w[stack_kernel.S_Q] ** 2 / c_p)



_CHUNK = 1024  # noise pairs drawn per refill (16 kB per generator)
_OK = stack_kernel.OK
_empty = np.empty  # one global lookup per block output, not two (1-sample blocks: 20 kHz)


def _as_list(values: NDArray[np.float64]) -> list[float]:
    """The values flattened into a list of floats (the pure-Python kernel's buffers)."""
    return np.ravel(values).tolist()
