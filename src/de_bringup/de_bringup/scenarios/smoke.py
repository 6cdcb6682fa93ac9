"""The smoke run (no paper): the lockstep graph on the bench's series-RC load."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Callable

from de_bringup.analysis.smoke import CURRENT_TOLERANCE
from de_bringup.analysis.smoke import evaluate_smoke
from de_bringup.graph.spec import NodeSpec
from de_bringup.scenarios.spec import Check
from de_bringup.scenarios.spec import Scenario


def _smoke() -> Scenario:
    block_size, sample_rate, duration = 32, 1024.0, 2.0
    voltage, resistance, capacitance = 100.0, 10.0e6, 100.0e-9  # R C = 1 s
    bench = {'transducer': 'rc', 'power_stage': 'ideal', 'block_size': block_size,
             'sample_rate': sample_rate, 'rc_resistance': resistance,
             'rc_capacitance': capacitance}
    n_blocks = float(math.ceil(duration * sample_rate / block_size))

    def evaluate(bag: Path) -> dict[str, float]:
        return evaluate_smoke(bag, block_size=block_size, sample_rate=sample_rate,
                              duration=duration, voltage=voltage, resistance=resistance,
                              capacitance=capacitance)

    checks = [Check('max_rel_current_error', high=CURRENT_TOLERANCE)]
    for topic in ('voltage', 'current', 'truth', 'command'):
        checks += [Check(f'{topic}_blocks', n_blocks, n_blocks), Check(f'{topic}_faults', 0, 0)]
    return Scenario(
        name='smoke',
        description='smoke run: lockstep, series-RC load, constant 100 V command, 2 s; every '
                    'block once and in order, current = analytic RC response to 1e-9',
        nodes=(NodeSpec('bench', bench), NodeSpec('constant_command', {'voltage': voltage})),
        duration=duration, evaluate=evaluate, checks=tuple(checks))


SCENARIOS: dict[str, Callable[[], Scenario]] = {'smoke': _smoke}
