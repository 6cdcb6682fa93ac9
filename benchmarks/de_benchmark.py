"""
``de_benchmark``: how fast the graph and its cores run, each number beside a same-run baseline.

Each measurement is a module of this folder (``graph_rtf`` with ``deliveries``, ``cores``,
``startup``, ``scaling``, ``jobs``, ``realtime``, ``recorder``, ``live``, ``soak``; the table:
``report``); ``--only`` takes their names. What each measures, its baseline and target, and
how to read the table: docs/BENCHMARK.md. Exit status: 0 when the measurements ran (whether
or not the targets are met), 1 when a run failed, 2 on bad arguments.
"""

from __future__ import annotations

import argparse
import dataclasses
import datetime
from pathlib import Path
import sys
import time
from typing import Callable

from benchmarks.cores import measure_cores
from benchmarks.graph_rtf import measure_stack_rtf
from benchmarks.graph_rtf import measure_tube_rtf
from benchmarks.jobs import measure_jobs
from benchmarks.live import measure_live
from benchmarks.realtime import measure_realtime
from benchmarks.recorder import measure_recorder
from benchmarks.report import format_table
from benchmarks.report import machine
from benchmarks.report import Row
from benchmarks.scaling import measure_rig_processes
from benchmarks.scaling import measure_scale
from benchmarks.session import BenchmarkSession
from benchmarks.soak import measure_soak
from benchmarks.startup import measure_startup
from de_bringup.graph.spec import RunError
from de_bringup.tools.cli import check_writable
from de_bringup.tools.cli import command_line
from de_bringup.tools.cli import fail
from de_bringup.tools.cli import write_json

MEASUREMENTS: dict[str, Callable[[BenchmarkSession], list[Row]]] = {
    'tube_rtf': measure_tube_rtf,
    'stack_rtf': measure_stack_rtf,
    'cores': measure_cores,
    'startup': measure_startup,
    'rig_processes': measure_rig_processes,
    'jobs': measure_jobs,
    'realtime': measure_realtime,
    'recorder': measure_recorder,
    'live': measure_live,
    'scale': measure_scale,
    'soak': measure_soak,
}


def build_arg_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog='de_benchmark',
        description='Measure real-time factors, core throughput, real-time latency, the '
                    'recorder, start-up and multi-rig and multi-job scaling, each beside a '
                    'baseline measured in the same run, and print the table (targets: '
                    'docs/BENCHMARK.md).',
        epilog=f'measurements: {", ".join(MEASUREMENTS)}. Set ROS_DOMAIN_ID so that other '
               'runs on the host do not cross-talk.')
    parser.add_argument('--quick', action='store_true',
                        help='short runs (seconds of sim time): checks that it works, the '
                             'numbers are rougher')
    parser.add_argument('--only', nargs='+', choices=list(MEASUREMENTS), metavar='NAME',
                        help='run only these measurements (default: all)')
    parser.add_argument('--json', type=Path, metavar='FILE',
                        help='also write the rows, the machine and the command as JSON')
    parser.add_argument('--calibration', type=Path, metavar='FILE',
                        help='sensing-model parameter file (de_calibrate / tube_calibration); '
                             'default: run tube_calibration once when a tube loop needs it')
    parser.add_argument('--verbose', action='store_true',
                        help="show the nodes' INFO log lines (default: warnings and errors)")
    parser.add_argument('--profile', type=Path, metavar='DIR',
                        help='run each in-process graph under cProfile and write DIR/NAME.prof')
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_arg_parser().parse_args(argv)
    from rclpy.logging import get_logger_level
    from rclpy.logging import LoggingSeverity
    from rclpy.logging import set_logger_level
    level = get_logger_level('')
    if not args.verbose:
        # The nodes' INFO lines (in-process runs) would bury the progress lines.
        set_logger_level('', LoggingSeverity.WARN)
    try:
        return _main(args, argv)
    finally:
        set_logger_level('', level)  # a caller in this process (a test) keeps its logging


def _main(args: argparse.Namespace, argv: list[str] | None) -> int:
    names = args.only or list(MEASUREMENTS)
    try:
        check_writable(args.json)  # before minutes of measuring, not after
    except OSError as err:
        return fail('de_benchmark', f'--json {err}')

    def log(text: str) -> None:
        print(f'[de_benchmark] {text}', flush=True)

    session = BenchmarkSession(args.quick, args.calibration, args.profile, log)
    rows: list[Row] = []
    t0 = time.monotonic()
    try:
        for k, name in enumerate(names):
            log(f'({k + 1}/{len(names)}) {name}')
            rows.extend(MEASUREMENTS[name](session))
    except RunError as err:
        return fail('de_benchmark', err)
    finally:
        session.close()
    print(format_table(rows))
    missed = [r.name for r in rows if r.ok is False]
    print(f'{len(rows)} rows in {time.monotonic() - t0:.0f} s; '
          + (f'targets missed: {", ".join(missed)}' if missed else 'every target met'))
    if args.json is not None:
        document = {
            'date': datetime.datetime.now().isoformat(timespec='seconds'),
            'command': command_line('de_benchmark', argv),
            'quick': args.quick, 'machine': machine(),
            'rows': [dataclasses.asdict(r) for r in rows],
        }
        try:
            write_json(args.json, document)
        except OSError as err:
            return fail('de_benchmark', f'--json {args.json}: {err.strerror or err}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
