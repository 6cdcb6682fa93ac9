"""
The interface between the bench node and the models it simulates (no ROS here).

A bench model is one transducer driven by one power stage and seen through the lab's
sensors. The bench node calls :meth:`BenchModel.simulate_block` once per block with the
command that holds for that block (zero-order hold) and publishes what comes back.

Sampling convention, shared by every model: sample ``i`` of the stream is taken at
``t_i = i / sample_rate``. A block of ``n`` samples starting at index ``k`` covers the
interval ``[t_k, t_{k+n})``; the command is applied at ``t_k`` and the sample at ``t_k``
already sees it (the DAC is updated at the start of the sample period and the ADC samples
right after). The model's state is advanced to ``t_{k+n}``; ``truth`` is the state seen at
the last sample of the block, ``t_{k+n-1}``.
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
    """
    The power stage input that holds for one block (ActuatorCommand without the header).

    :param mode: ``MODE_VOLTAGE`` or ``MODE_POWER``.
    :param voltage: commanded voltage, V (mode VOLTAGE).
    :param power: +1 charge, 0 off, -1 discharge (mode POWER).
    :param peak_current: flyback magnetizing peak current I_m,max, A (mode POWER).
    """

    mode: int = MODE_VOLTAGE
    voltage: float = 0.0
    power: int = 0
    peak_current: float = 0.0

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
    """
    What the lab's external sensors and the model's true state say at a block's end.

    Not frozen, on purpose: one is built per block (at 20 kHz and 1-sample blocks, 20000 a
    second) and a frozen dataclass's ``__init__`` costs twice as much; nothing mutates it.
    """

    displacement: float = math.nan  # m, laser sensor (with its noise)
    strain: float = math.nan  # 1
    force: float = math.nan  # N, load cell (with its noise)
    capacitance: float = math.nan  # F, true
    charge: float = math.nan  # C, true
    energy: float = math.nan  # J, true
    voltage_p: float = math.nan  # V, true voltage across C_p


class BlockOutput:
    """
    One simulated block: the measured terminal signals and the truth at its end.

    :param voltage: measured terminal voltage samples, V, shape (n,).
    :param current: measured terminal current samples, A, shape (n,).
    :param truth: the external sensors and true values at the block's last sample: a
        :class:`Truth`, or its seven values in field order, made a :class:`Truth` when
        first read (a compiled model returns them as a tuple: at 1-sample blocks a
        ``Truth`` built per block that nobody reads is a tenth of the model's time).
    """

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
        """
        Advance the model by ``n_samples`` samples under ``command``.

        :param command: the power stage input, held over the whole block.
        :param n_samples: block length, >= 1.
        :param load_force: external load force on the transducer, N (tension positive).
        :returns: the measured samples of the block and the truth at its end.
        """
        ...
