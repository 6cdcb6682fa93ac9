"""
``de_scenario``: run a named scenario, record its bag, evaluate it, print its table.

Writes ``bags/<scenario>_<date>_<time>/`` (or ``--bag``): the bag and ``result.json`` =
``{"scenario", "metrics", "paper", "checks"}`` (real time: also ``"realtime_health"``).
``--realtime`` paces the bench by the wall clock, only where its block is at least
:data:`REALTIME_MIN_BLOCK` long. Exit 0 when every check passes, 1 otherwise, 3 when a real-time
loop fell back to the safe command (unless ``--tolerate-fallbacks``). docs/SCENARIOS.md, "Running a
scenario".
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

from de_rosbag.typestore import BagError
from de_bringup.graph.health import EXIT_FALLBACK
from de_bringup.graph.parameters import load_params_file
from de_bringup.graph.spec import NodeSpec
from de_bringup.graph.runner import run
from de_bringup.graph.spec import RunError
from de_bringup.graph.spec import RunResult
from de_bringup.graph.spec import RunSpec
from de_bringup.scenarios import cross as scenarios_cross
from de_bringup.scenarios import smoke as scenarios_smoke
from de_bringup.scenarios import stack as scenarios_stack
from de_bringup.scenarios import tube as scenarios_tube
from de_bringup.scenarios.spec import Notes
from de_bringup.scenarios.spec import number_order
from de_bringup.scenarios.spec import Scenario
from de_bringup.scenarios.spec import unit_of
from de_node_common.scheduling import POLICIES

# s: the shortest block a scenario runs with in real time (the envelope, docs/RUNNING.md: the
# stack loop held 2 ms blocks with 0 watchdog trips on a 2-core host, not 1 ms)
REALTIME_MIN_BLOCK = 0.002


# Name -> builder, from every scenario module (each name is defined once).
SCENARIOS: dict[str, Callable[[], Scenario]] = {}
for _module in (scenarios_smoke, scenarios_tube, scenarios_stack, scenarios_cross):
    _clash = set(SCENARIOS) & set(_module.SCENARIOS)
    if _clash:
        raise RuntimeError(f'scenario names defined twice: {sorted(_clash)}')
    SCENARIOS.update(_module.SCENARIOS)
# Named groups run one after the other. The main job: each paper's flagship closed loop;
# the tube's closed loop on tube Eq. 12 twice, by the paper's method and by the improved chain.
SUITES: dict[str, tuple[str, ...]] = {
    'main': ('tube_closed_eq12', 'tube_improved_eq12', *scenarios_stack.FLAGSHIP),
}


def get_scenario(name: str) -> Scenario:
    if name not in SCENARIOS:
        known = ', '.join(sorted([*SCENARIOS, *SUITES]))
        raise RunError(f'unknown scenario {name!r} (known: {known})')
    return SCENARIOS[name]()


def with_seed(scenario: Scenario, seed: int) -> Scenario:
    """The scenario with its bench's noise seed replaced (its calibration is not touched)."""
    if seed < 0:
        raise RunError(f'--seed must be >= 0, got {seed}')
    nodes = tuple(NodeSpec(n.executable, {**n.parameters, 'seed': seed})
                  if n.executable == 'bench' else n for n in scenario.nodes)
    return dataclasses.replace(scenario, nodes=nodes)


def calibrated_nodes(scenario: Scenario, calibration: Path) -> tuple[NodeSpec, ...]:
    """The scenario's nodes with the calibration's parameters merged into those it names."""
    nodes = []
    for node in scenario.nodes:
        params = dict(node.parameters)
        if node.executable in scenario.calibrated:
            params.update(load_params_file(calibration, node.executable))
        nodes.append(NodeSpec(node.executable, params))
    return tuple(nodes)


def bench_block_period(scenario: Scenario) -> float:
    """The block period of the scenario's bench, s (the bench's defaults where not given)."""
    bench = next(n for n in scenario.nodes if n.executable == 'bench')
    return (bench.parameters.get('block_size', 32)
            / bench.parameters.get('sample_rate', 1024.0))


def realtime_problem(scenario: Scenario) -> str:
    """Why the scenario cannot run in real time on this host's envelope ('' if it can)."""
    period = bench_block_period(scenario)
    if period < REALTIME_MIN_BLOCK:
        return (f'its bench runs {period * 1e3:.3g} ms blocks, below the '
                f'{REALTIME_MIN_BLOCK * 1e3:g} ms a real-time run holds on this host '
                '(docs/RUNNING.md, the real-time envelope); run it in lockstep')
    return ''


def run_scenario(scenario: Scenario, *, bag: Path, storage: str = 'mcap',
                 separate_processes: bool = False, calibration: Path | None = None,
                 log: Callable[[str], None] = print, realtime: bool = False,
                 external_bench: bool = False, namespace: str = '',
                 scheduling: str = 'none') -> tuple[RunResult, dict]:
    """
    Run, evaluate and write ``result.json``; returns (run, result document). ``calibration``: a
    parameter file (None: run the calibration into ``<bag>_calibration``); ``external_bench``: the
    bench running in ``namespace``.
    """
    if realtime:
        problem = realtime_problem(scenario)
        if problem:
            raise RunError(f'{scenario.name} cannot run in real time: {problem}')
    modes = {'realtime': realtime, 'external_bench': external_bench, 'namespace': namespace,
             'scheduling': scheduling}
    nodes = scenario.nodes
    if scenario.calibrated:
        if calibration is None:
            cal_bag = Path(f'{bag}_calibration')
            log(f'{scenario.name}: calibrating first ({scenario.calibration} into {cal_bag})')
            cal_result, cal_document = run_scenario(
                get_scenario(scenario.calibration), bag=cal_bag, storage=storage,
                separate_processes=separate_processes, log=log, **modes)
            if cal_result.interrupted:
                return cal_result, cal_document  # (its partial bag kept, not judged)
            calibration = cal_bag / 'calibration.yaml'
        if not calibration.is_file():
            raise RunError(f'calibration file {calibration} does not exist')
        nodes = calibrated_nodes(scenario, calibration)
    if external_bench:
        bench = next(n for n in nodes if n.executable == 'bench')
        settings = ', '.join(f'{k}={v}' for k, v in sorted(bench.parameters.items()))
        log(f'{scenario.name}: on the external bench in {namespace or "/"}; the scenario\'s '
            f'own bench would have: {settings or "the defaults"}')
        nodes = tuple(n for n in nodes if n.executable != 'bench')
    result = run(RunSpec(nodes=nodes, duration=scenario.duration, bag=bag,
                         storage=storage, separate_processes=separate_processes,
                         realtime=realtime, external_bench=external_bench,
                         namespace=namespace, scheduling=scheduling), log=log)
    if result.interrupted:
        # A partial run (Ctrl-C) is kept, not judged: the paper's numbers are for the whole
        # run, and the evaluations assume one (a stack run cut at 1.6 s has too few samples).
        document = {'scenario': scenario.name, 'metrics': {}, 'paper': scenario.paper,
                    'checks': {}, 'interrupted': True, 'sim_time': result.sim_time}
        (bag / 'result.json').write_text(json.dumps(document, indent=2) + '\n')
        return result, document
    try:
        metrics = scenario.evaluate(bag)
    except (BagError, ValueError) as err:  # a bag the analysis cannot judge: one line
        raise RunError(f'evaluating {bag} failed: {err}') from None
    metrics['real_time_factor'] = result.real_time_factor
    checks = {c.metric: c.passes(metrics.get(c.metric, math.nan)) for c in scenario.checks}
    document = {'scenario': scenario.name, 'metrics': metrics, 'paper': scenario.paper,
                'checks': checks, 'interrupted': result.interrupted}
    if result.health is not None:  # a real-time run: what its loop did
        document['realtime_health'] = result.health.as_dict()
    # metrics in the order the scenario gives them (the tables print them so), not sorted
    (bag / 'result.json').write_text(json.dumps(document, indent=2) + '\n')
    return result, document


def format_table(scenario: Scenario, document: dict) -> str:
    """
    The scenario's table: per metric its unit, ours, the paper's ('-': none), the check and
    whether it passed; a loose check (:meth:`Check.note`) marked and its reason under the table.
    """
    rules = {c.metric: c for c in scenario.checks}
    names = list(document['metrics'])
    width = max(len(n) for n in [*names, 'metric']) + 2
    unit_width = max(len(unit_of(n)) for n in [*names, 'unit']) + 2
    notes = Notes()
    lines = [f'{scenario.name}: {scenario.description}',
             f'{"metric":<{width}}{"unit":<{unit_width}}{"ours":>12}  {"paper":>10}  '
             f'{"check":<16}ok']
    for name in names:
        value = document['metrics'][name]
        paper = document['paper'].get(name)
        rule = rules.get(name)
        ok = '' if rule is None else ('yes' if document['checks'][name] else 'NO')
        mark = '' if rule is None else notes.mark(rule.note(paper))
        lines.append(f'{name:<{width}}{unit_of(name):<{unit_width}}{value:>12.6g}  '
                     f'{"-" if paper is None else f"{paper:.4g}":>10}  '
                     f'{"" if rule is None else rule.describe():<16}{ok}{mark}'.rstrip())
    lines += notes.lines()
    if scenario.paper_note:
        lines.append(f'paper: {scenario.paper_note}')
    return '\n'.join(lines)


def checks_line(documents: list[dict], name_failed: bool = True) -> str:
    """``N of M checks passed`` over the documents, the failed ones named (``name_failed``)."""
    results = [(d['scenario'], metric, ok) for d in documents
               for metric, ok in d['checks'].items()]
    failed = [f'{name} {metric}' for name, metric, ok in results if not ok]
    return (f'{len(results) - len(failed)} of {len(results)} checks passed'
            + (f'; failed: {", ".join(failed)}' if failed and name_failed else ''))


def list_lines() -> list[str]:
    """``--list``: a name column and a description column (figures in number order), suites last."""
    rows = [('scenario', 'what it runs')]
    rows += [(name, SCENARIOS[name]().description) for name in sorted(SCENARIOS,
                                                                     key=number_order)]
    rows += [(suite, 'suite: ' + ' + '.join(names)) for suite, names in sorted(SUITES.items())]
    width = max(len(name) for name, _ in rows) + 2
    return [f'{name:<{width}}{text}' for name, text in rows]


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
    parser.add_argument('--seed', type=int,
                        help='noise seed of the bench for the scenario\'s own run (a '
                             'calibration run first keeps its seed 0), to check that a result '
                             'is robust to the noise; default: the scenario\'s')
    parser.add_argument('--realtime', action='store_true',
                        help='the bench paced by the wall clock, as real hardware (scenarios '
                             'whose bench blocks are at least '
                             f'{REALTIME_MIN_BLOCK * 1e3:g} ms: the tube\'s; module docstring)')
    parser.add_argument('--external-bench', action='store_true',
                        help='with --realtime: run on the bench already running in '
                             '--namespace (a lab\'s driver) instead of the scenario\'s own')
    parser.add_argument('--namespace', default='', help='namespace of the rig (default: none)')
    parser.add_argument('--scheduling', choices=POLICIES, default='fifo',
                        help='in real time: the process\'s scheduling (as de_run; default fifo)')
    parser.add_argument('--tolerate-fallbacks', action='store_true',
                        help=f'in real time: exit 0 even when the loop fell back to the safe '
                             f'command (else exit {EXIT_FALLBACK})')
    parser.add_argument('--calibration', type=Path,
                        help='parameter file of a calibration (de_calibrate) for calibrated '
                             'scenarios; default: run the calibration scenario first')
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_arg_parser()
    args = parser.parse_args(argv)
    if args.list:
        print('\n'.join(list_lines()))
        return 0
    if not args.name:
        parser.error('a scenario name is needed (or --list)')
    if args.external_bench and not args.realtime:
        parser.error('--external-bench runs in real time: give --realtime as well')
    names = SUITES.get(args.name, (args.name,))
    if args.bag is not None and len(names) > 1:
        parser.error(f'--bag names one bag; {args.name} runs {len(names)} scenarios')
    stamp = datetime.datetime.now().strftime('%Y%m%d_%H%M%S')
    status = 0
    documents = []
    for name in names:
        try:
            scenario = get_scenario(name)
            if args.seed is not None:
                scenario = with_seed(scenario, args.seed)
            bag = args.bag or Path('bags') / f'{scenario.name}_{stamp}'
            result, document = run_scenario(scenario, bag=bag, storage=args.storage,
                                            separate_processes=args.separate_processes,
                                            calibration=args.calibration,
                                            realtime=args.realtime,
                                            external_bench=args.external_bench,
                                            namespace=args.namespace,
                                            scheduling=args.scheduling)
        except RunError as err:
            print(f'de_scenario: error: {name}: {err}', file=sys.stderr)
            return 1
        if result.interrupted:
            print(f'de_scenario: {document["scenario"]}: interrupted at {result.sim_time:g} s '
                  'sim: its partial bag is kept, not evaluated', file=sys.stderr)
            return 130
        print(format_table(scenario, document))
        print(f'bag, result.json and plots: {bag}')
        documents.append(document)
        if not all(document['checks'].values()):
            status = 1
        elif (result.health is not None and result.health.fell_back
              and not args.tolerate_fallbacks):
            print(f'de_scenario: {scenario.name}: the loop fell back to the safe command '
                  f'(exit {EXIT_FALLBACK}; --tolerate-fallbacks accepts it)', file=sys.stderr)
            status = EXIT_FALLBACK
    print(checks_line(documents))
    return status

if __name__ == '__main__':
    sys.exit(main())
