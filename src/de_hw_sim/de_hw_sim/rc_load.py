"""
Series-RC load on an ideal voltage source: the bench frame's reference model.

A capacitor C behind its electrode resistance R (tube Fig. 1 without leakage), against a closed
form: with ``u`` held over a block ``v_c(t) = u + (v_c(t_0) - u) exp(-(t - t_0) / (R C))``, ``i =
(u - v_c) / R``, exact per sample; terminal voltage ``u``, no measurement noise.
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
from de_hw_sim.checks import require_positive


@dataclasses.dataclass(frozen=True)
class RcLoadConfig:
    """Parameters of the series-RC load.
    ``resistance``: series resistance R, ohm, > 0; ``capacitance``: capacitance C, F, > 0;
    ``sample_rate``: sample rate, Hz, > 0; ``initial_voltage``: capacitor voltage at t = 0, V."""

    resistance: float = 1.0e6
    capacitance: float = 1.0e-9
    sample_rate: float = 1024.0
    initial_voltage: float = 0.0

    def __post_init__(self) -> None:
        for name in ('resistance', 'capacitance', 'sample_rate'):
            require_positive('RcLoadConfig', name, getattr(self, name))
        if not math.isfinite(self.initial_voltage):
            msg = f'RcLoadConfig.initial_voltage must be finite, got {self.initial_voltage}'
            raise BenchModelError(msg)

    @property
    def time_constant(self) -> float:
        """R C, s."""
        return self.resistance * self.capacitance


def rc_step_current(
    t: np.ndarray, t_step: float, voltage: float, config: RcLoadConfig
) -> np.ndarray:
    """Current of the series RC after a voltage step from 0 V at ``t_step`` (uncharged C).
    ``t``: times, s; ``t_step``: time of the step, s; ``voltage``: step height, V; returns current,
    A (0 before the step)."""
    t = np.asarray(t, dtype=float)
    after = t >= t_step
    current = np.zeros_like(t)
    current[after] = voltage / config.resistance * np.exp(
        -(t[after] - t_step) / config.time_constant
    )
    return current


class RcLoadBench:
    """An ideal voltage source driving a series-RC load, sampled without noise."""

    def __init__(self, config: RcLoadConfig) -> None:
        self.config = config
        self.sample_rate = config.sample_rate
        # The state is kept as the source voltage of the last block and the capacitor's
        # deficit against it, u - v_c: under a held source the deficit only decays, so the
        # current keeps its relative precision however far the transient has gone.
        self._u = 0.0
        self._deficit = -config.initial_voltage
        self._decay = math.exp(-1.0 / (config.sample_rate * config.time_constant))

    @property
    def capacitor_voltage(self) -> float:
        """Voltage across C at the start of the next block, V."""
        return self._u - self._deficit

    def simulate_block(
        self, command: Command, n_samples: int, load_force: float
    ) -> BlockOutput:
        """Advance ``n_samples`` samples with the source held at ``command.voltage``."""
        if command.mode != MODE_VOLTAGE:
            msg = ('the RC load is driven by an ideal voltage source: '
                   'it takes VOLTAGE commands only')
            raise BenchModelError(msg)
        if n_samples < 1:
            msg = f'n_samples must be >= 1, got {n_samples}'
            raise BenchModelError(msg)
        u = command.voltage
        # v_c at t_0 + k / fs for k = 0 .. n: the exact solution under a held u.
        decay = self._decay ** np.arange(n_samples + 1)
        drive = (u - self._u) + self._deficit  # u - v_c(t_0)
        v_c = u - drive * decay
        current = drive * decay[:-1] / self.config.resistance
        self._u = u
        self._deficit = drive * float(decay[-1])
        voltage = np.full(n_samples, u)
        c = self.config.capacitance
        v_last = float(v_c[-2])
        truth = Truth(
            capacitance=c,
            charge=c * v_last,
            energy=0.5 * c * v_last * v_last,
            voltage_p=v_last,
        )
        return BlockOutput(voltage=voltage, current=current, truth=truth)
