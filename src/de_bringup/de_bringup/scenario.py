"""
``de_scenario``: run a named scenario, record its bag, evaluate it, print its table.

Each run writes ``bags/<scenario>_<date>_<time>/`` (or ``--bag``): the rosbag2 files and,
beside them, ``result.json`` = ``{"scenario", "metrics", "paper", "checks"}`` (DESIGN.md).
The exit status is 0 when every check of the scenario passes, 1 otherwise.
"""

from __future__ import annotations

import argparse
import dataclasses
import datetime
import json
import math
from pathlib import Path
import sys
from typing import Callable

from de_bringup.run_graph import NodeSpec
from de_bringup.run_graph import run
from de_bringup.run_graph import RunError
from de_bringup.run_graph import RunResult
from de_bringup.run_graph import RunSpec
from de_bringup.smoke_check import CURRENT_TOLERANCE
from de_bringup.smoke_check import evaluate_smoke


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
    A named run: the nodes, how long, and how to judge the bag.

    :param evaluate: bag path -> metrics.
    :param paper: the paper's numbers under the same metric names (empty for frame tests).
    """

    name: str
    description: str
    nodes: tuple[NodeSpec, ...]
    duration: float
    evaluate: Callable[[Path], dict[str, float]]
    checks: tuple[Check, ...] = ()
    paper: dict[str, float] = dataclasses.field(default_factory=dict)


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
        description='lockstep frame: series-RC load, constant 100 V command, 2 s; every block '
                    'once and in order, current = analytic RC response to 1e-9',
        nodes=(NodeSpec('bench', bench), NodeSpec('constant_command', {'voltage': voltage})),
        duration=duration, evaluate=evaluate, checks=tuple(checks))


SCENARIOS: dict[str, Callable[[], Scenario]] = {'smoke': _smoke}
# The main job: the flagship run (the lockstep smoke run until the papers' paths land).
ALIASES = {'main': 'smoke'}


def get_scenario(name: str) -> Scenario:
    name = ALIASES.get(name, name)
    if name not in SCENARIOS:
        known = ', '.join(sorted([*SCENARIOS, *ALIASES]))
        raise RunError(f'unknown scenario {name!r} (known: {known})')
    return SCENARIOS[name]()


def run_scenario(scenario: Scenario, *, bag: Path, storage: str = 'mcap',
                 separate_processes: bool = False,
                 log: Callable[[str], None] = print) -> tuple[RunResult, dict]:
    """Run, evaluate and write ``result.json``; returns the run and the result document."""
    result = run(RunSpec(nodes=scenario.nodes, duration=scenario.duration, bag=bag,
                         storage=storage, separate_processes=separate_processes), log=log)
    metrics = scenario.evaluate(bag)
    metrics['real_time_factor'] = result.real_time_factor
    checks = {c.metric: c.passes(metrics.get(c.metric, math.nan)) for c in scenario.checks}
    document = {'scenario': scenario.name, 'metrics': metrics, 'paper': scenario.paper,
                'checks': checks, 'interrupted': result.interrupted}
    (bag / 'result.json').write_text(json.dumps(document, indent=2, sort_keys=True) + '\n')
    return result, document


def format_table(scenario: Scenario, document: dict) -> str:
    rules = {c.metric: c for c in scenario.checks}
    names = list(document['metrics'])
    width = max(len(n) for n in names) + 2
    lines = [f'{scenario.name}: {scenario.description}',
             f'{"metric":<{width}}{"ours":>14}  {"paper":>10}  {"check":<16}ok']
    for name in names:
        value = document['metrics'][name]
        paper = document['paper'].get(name)
        rule = rules.get(name)
        ok = '' if rule is None else ('yes' if document['checks'][name] else 'NO')
        lines.append(f'{name:<{width}}{value:>14.6g}  '
                     f'{"" if paper is None else f"{paper:.4g}":>10}  '
                     f'{"" if rule is None else rule.describe():<16}{ok}')
    return '\n'.join(lines)


def build_arg_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog='de_scenario', description='Run a named scenario, record its bag into bags/, '
                                        'evaluate it and print its table.')
    parser.add_argument('name', nargs='?', help='scenario name (--list shows them)')
    parser.add_argument('--list', action='store_true', help='list the scenarios and exit')
    parser.add_argument('--bag', type=Path, help='bag directory (default: bags/NAME_DATE_TIME)')
    parser.add_argument('--storage', choices=['mcap', 'sqlite3'], default='mcap')
    parser.add_argument('--separate-processes', action='store_true',
                        help='one process per node instead of one for all')
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_arg_parser()
    args = parser.parse_args(argv)
    if args.list:
        for name in sorted(SCENARIOS):
            print(f'{name:<16}{SCENARIOS[name]().description}')
        for alias, target in sorted(ALIASES.items()):
            print(f'{alias:<16}= {target}')
        return 0
    if not args.name:
        parser.error('a scenario name is needed (or --list)')
    try:
        scenario = get_scenario(args.name)
        stamp = datetime.datetime.now().strftime('%Y%m%d_%H%M%S')
        bag = args.bag or Path('bags') / f'{scenario.name}_{stamp}'
        result, document = run_scenario(scenario, bag=bag, storage=args.storage,
                                        separate_processes=args.separate_processes)
    except RunError as err:
        print(f'de_scenario: error: {err}', file=sys.stderr)
        return 1
    print(format_table(scenario, document))
    print(f'bag and result.json: {bag}')
    if result.interrupted:
        return 130
    return 0 if all(document['checks'].values()) else 1


if __name__ == '__main__':
    sys.exit(main())
