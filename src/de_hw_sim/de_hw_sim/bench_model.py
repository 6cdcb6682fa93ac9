"""
The interface between the bench node and the models it simulates (no ROS here).

One block per call under the command that holds for it (zero-order hold). Sample ``i`` is at ``t_i
= i / sample_rate``; a block of ``n`` samples from index ``k`` covers ``[t_k, t_{k+n})``, its
command seen from the sample at ``t_k``; the state advances to ``t_{k+n}``; ``truth`` is at
``t_{k+n-1}``.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Protocol

import numpy as np
from numpy.typing import NDArray

from de_node_common.codes import MODE_POWER
from de_node_common.codes import MODE_VOLTAGE


class BenchModelError(ValueError):
    """A bench model was configured or driven with a value it cannot take."""


@dataclasses.dataclass(frozen=True)
class Command:
    """The power stage input that holds for one block (ActuatorCommand without the header)."""

    mode: int = MODE_VOLTAGE  # MODE_VOLTAGE or MODE_POWER
    voltage: float = 0.0  # V (mode VOLTAGE)
    power: int = 0  # +1 charge, 0 off, -1 discharge (mode POWER)
    peak_current: float = 0.0  # A, the flyback's magnetizing peak current I_m,max (mode POWER)

    def __post_init__(self) -> None:
        if self.mode not in (MODE_VOLTAGE, MODE_POWER):
            msg = (f'Command.mode must be {MODE_VOLTAGE} (VOLTAGE) or {MODE_POWER} (POWER), '
                   f'got {self.mode}')
            raise BenchModelError(msg)
        if not math.isfinite(self.voltage):
            msg = f'Command.voltage must be finite, got {self.voltage}'
            raise BenchModelError(msg)
        if self.power not in (-1, 0, 1):
            msg = f'Command.power must be -1, 0 or +1, got {self.power}'
            raise BenchModelError(msg)
        if not math.isfinite(self.peak_current) or self.peak_current < 0.0:
            msg = f'Command.peak_current must be finite and >= 0 A, got {self.peak_current}'
            raise BenchModelError(msg)
        # Held as exactly these types: a compiled kernel takes them as they are, without a
        # conversion per block (numba compiles one machine code per argument type).
        for name, kind in (('mode', int), ('voltage', float), ('power', int),
                           ('peak_current', float)):
            object.__setattr__(self, name, kind(getattr(self, name)))


@dataclasses.dataclass(slots=True)
class Truth:
    """What the lab's external sensors and the model's true state say at a block's end."""

    displacement: float = math.nan  # m, laser sensor (with its noise)
    strain: float = math.nan  # 1
    force: float = math.nan  # N, load cell (with its noise)
    capacitance: float = math.nan  # F, true
    charge: float = math.nan  # C, true
    energy: float = math.nan  # J, true
    voltage_p: float = math.nan  # V, true voltage across C_p


class BlockOutput:
    """One block: measured ``voltage`` (V), ``current`` (A), shape (n,); ``truth`` at its end."""

    __slots__ = ('voltage', 'current', '_truth')

    def __init__(self, voltage: NDArray[np.float64], current: NDArray[np.float64],
                 truth: Truth | tuple[float, ...]) -> None:
        self.voltage = voltage
        self.current = current
        self._truth = truth

    @property
    def truth(self) -> Truth:
        """The external sensors and true values at the block's last sample."""
        truth = self._truth
        if truth.__class__ is not Truth:
            truth = self._truth = Truth(*truth)
        return truth


class BenchModel(Protocol):
    """A transducer, its power stage and its sensors, simulated block by block."""

    sample_rate: float  # Hz

    def simulate_block(
        self, command: Command, n_samples: int, load_force: float
    ) -> BlockOutput:
        """``n_samples`` samples under ``command`` and ``load_force`` (N, tension positive)."""
        ...
