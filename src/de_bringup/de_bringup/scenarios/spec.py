"""What a named scenario is: its nodes, its duration, how its bag is judged (no rclpy here)."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path
from typing import Callable

from de_bringup.graph.spec import NodeSpec


@dataclasses.dataclass(frozen=True)
class Check:
    """A pass/fail rule on one metric: ``low <= value <= high``."""

    metric: str
    low: float = -math.inf
    high: float = math.inf

    def passes(self, value: float) -> bool:
        return self.low <= value <= self.high

    def describe(self) -> str:
        if self.low == self.high:
            return f'= {self.low:g}'
        if self.low == -math.inf:
            return f'<= {self.high:g}'
        if self.high == math.inf:
            return f'>= {self.low:g}'
        return f'{self.low:g} .. {self.high:g}'


@dataclasses.dataclass(frozen=True)
class Scenario:
    """
    A named run: nodes, ``duration`` (s sim time), ``evaluate`` (bag -> metrics), ``checks``, the
    ``paper``'s numbers, the nodes ``calibrated`` from ``calibration.yaml``.
    """

    name: str
    description: str
    nodes: tuple[NodeSpec, ...]
    duration: float
    evaluate: Callable[[Path], dict[str, float]]
    checks: tuple[Check, ...] = ()
    paper: dict[str, float] = dataclasses.field(default_factory=dict)
    calibrated: tuple[str, ...] = ()
    calibration: str = ''
