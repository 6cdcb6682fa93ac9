"""
What a conformance run saw, and the terminal levels read from it (no ROS).

An :class:`Observation`: the blocks with their receive times, ``truth``, the commands sent, the
phases, the graph's types and QoS. A block's level is its mean, or with a probing sine the mean
over whole probe periods to its last sample; a phase's settled blocks start :data:`SETTLE_BLOCKS`
blocks plus :data:`SETTLE_S` after its first reachable block.
"""

from __future__ import annotations

from collections.abc import Sequence
import dataclasses
import math

import numpy as np


# The script's command levels, fractions of the rated voltage (or of DEFAULT_SCALE without one).
BASELINE_LEVEL = 0.2
STEP_LEVEL = 0.5
CLIP_LEVEL = 1.5
COMMANDER_LEVEL = 0.35  # conform's command while the intruder publishes
INTRUDER_LEVEL = 0.1  # the intruder's
SHUTDOWN_LEVEL = 0.3  # held while the stop command runs
DEFAULT_SCALE = 1000.0  # V: the levels' scale for a bench that states no rated voltage

SETTLE_BLOCKS = 2
SETTLE_S = 0.02  # s of samples for the stage's slew and lag
DEFAULT_WATCHDOG_LIMIT_S = 0.1  # s, real time, a bench that does not state its timeout

TRUTH_FIELDS = ('displacement', 'strain', 'force', 'capacitance', 'charge', 'energy',
                'voltage_p')


@dataclasses.dataclass(frozen=True)
class Block:
    """One received ``SampleBlock``: ``stamp_ns`` of ``data[0]``, ``received`` s (monotonic)."""

    first_index: int
    stamp_ns: int
    sample_rate: float
    data: np.ndarray
    received: float

    @property
    def last_index(self) -> int:
        return self.first_index + len(self.data) - 1


@dataclasses.dataclass(frozen=True)
class Truth:
    """One received ``BenchTruth``: its fields by name (``TRUTH_FIELDS``)."""

    last_index: int
    received: float
    fields: dict


@dataclasses.dataclass(frozen=True)
class Sent:
    """A command the probe sent: when (s, its monotonic clock), the voltage, its last_index."""

    time: float
    voltage: float
    last_index: int


@dataclasses.dataclass(frozen=True)
class ProbeSine:
    """The probing sine expected in ``voltage``: frequency, Hz, and amplitude, V."""

    frequency: float
    amplitude: float


@dataclasses.dataclass
class Phase:
    """One script phase: ``voltage`` (V), its first reachable index, ``start``/``end`` (s)."""

    name: str
    voltage: float
    first_index: int
    start: float
    end: float = math.inf


@dataclasses.dataclass(frozen=True)
class Shutdown:
    """The stop command: when it started (s), its exit status, and whether the bench's
    ``voltage`` publishers were gone by the end of the wait."""

    command: str
    started: float
    returncode: int | None
    publishers_left: bool


@dataclasses.dataclass
class Observation:
    """Everything a conformance run saw (the probe fills it; tests build it by hand)."""

    voltage: list[Block] = dataclasses.field(default_factory=list)
    current: list[Block] = dataclasses.field(default_factory=list)
    truth: list[Truth] = dataclasses.field(default_factory=list)
    sent: list[Sent] = dataclasses.field(default_factory=list)
    phases: dict[str, Phase] = dataclasses.field(default_factory=dict)
    lockstep: bool = False
    topic_types: dict[str, list[str]] = dataclasses.field(default_factory=dict)
    command_subscribed: list[str] = dataclasses.field(default_factory=list)
    reliable: dict[str, list[bool]] = dataclasses.field(default_factory=dict)
    rated_voltage: float | None = None
    rated_voltage_source: str = ''
    rated_energy: float | None = None
    probe: ProbeSine | None = None
    watchdog_limit: float = DEFAULT_WATCHDOG_LIMIT_S
    watchdog_limit_source: str = ''
    shutdown: Shutdown | None = None

    @property
    def scale(self) -> float:
        """The voltage the script's levels are fractions of, V."""
        return self.rated_voltage or DEFAULT_SCALE


def block_length(blocks: Sequence[Block]) -> int:
    """The streams' block size: the median length (1 for no blocks)."""
    return int(np.median([len(b.data) for b in blocks])) if blocks else 1


def level_window(sample_rate: float, length: int, probe: ProbeSine | None) -> int:
    """Samples a level is the mean of: the block, or the whole probe periods that cover it."""
    if probe is None or probe.frequency <= 0.0 or probe.amplitude <= 0.0:
        return length
    period = sample_rate / probe.frequency
    return max(length, round(math.ceil(length / period - 1e-9) * period))


def levels(blocks: Sequence[Block], probe: ProbeSine | None) -> list[float]:
    """Each block's mean, or with a probe the mean over whole probe periods to its end."""
    out = []
    tail = np.empty(0)
    expected = None
    for block in blocks:
        data = np.asarray(block.data, dtype=float)
        if expected != block.first_index:
            tail = np.empty(0)
        window = level_window(block.sample_rate, len(data), probe)
        tail = np.concatenate((tail, data))[-window:]
        out.append(float(np.mean(tail if len(tail) == window else data)) if len(data) else
                   math.nan)
        expected = block.last_index + 1
    return out


def settled(blocks: Sequence[Block], phase: Phase, probe: ProbeSine | None
            ) -> list[tuple[Block, float]]:
    """The phase's settled blocks with their levels (module docstring)."""
    if not blocks:
        return []
    n = block_length(blocks)
    fs = blocks[0].sample_rate
    start = phase.first_index + SETTLE_BLOCKS * n + math.ceil(SETTLE_S * fs)
    window = level_window(fs, n, probe)
    return [(b, lv) for b, lv in zip(blocks, levels(blocks, probe))
            if phase.start <= b.received <= phase.end and b.last_index - window + 1 >= start]
