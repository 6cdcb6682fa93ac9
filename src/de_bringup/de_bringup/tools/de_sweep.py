"""
``de_sweep``: a scenario over a grid of parameter values and noise seeds, on Dask.

    de_sweep tube_improved_eq12 --set fft_estimator:probe_frequency=16,32,64 --seeds 0-9

Each task runs the scenario in a process of its own, on its worker's own DDS domain, into its
own bag directory, and returns its metrics; the sweep writes ``sweep.csv``, ``sweep.md`` and
``sweep.png`` into ``--out``. A local cluster (one worker per core) unless ``--scheduler``
names one; a worker lost mid-task has its tasks rerun elsewhere (the table's ``attempts``);
a failed task is its row with the reason; Ctrl-C writes what finished, marked incomplete;
``--resume`` skips the tasks a previous run of the same ``--out`` finished. Exit 0 when every
task ran, 1 when one failed, 130 on Ctrl-C.
"""

from __future__ import annotations

import argparse
import datetime
import json
from pathlib import Path
import sys
import time

from de_bringup.sweep.engine import dask_client
from de_bringup.sweep.engine import run_on_dask
from de_bringup.sweep.engine import run_serially
from de_bringup.sweep.grid import GridError
from de_bringup.sweep.grid import parse_seeds
from de_bringup.sweep.grid import parse_set
from de_bringup.sweep.grid import tasks as make_tasks
from de_bringup.sweep.table import plot
from de_bringup.sweep.table import write_tables

PROG = 'de_sweep'


def build_arg_parser() -> argparse.ArgumentParser:
    lines = __doc__.strip().splitlines()
    parser = argparse.ArgumentParser(prog=PROG, description=lines[0],
                                     formatter_class=argparse.RawDescriptionHelpFormatter,
                                     epilog='\n'.join(lines[2:]))
    parser.add_argument('scenario', help='scenario name (de_scenario --list)')
    parser.add_argument('--set', dest='sets', action='append', default=[],
                        metavar='NODE:PARAM=V1,V2', help='a swept parameter (repeatable)')
    parser.add_argument('--seeds', help='bench noise seeds: 0-9 or 0,3,7 (default: the '
                                        "scenario's own)")
    parser.add_argument('--out', type=Path, help='sweep directory (default: '
                                                 'bags/sweep_SCENARIO_DATE_TIME)')
    parser.add_argument('--scheduler', metavar='tcp://HOST:PORT',
                        help='an existing Dask scheduler (default: a local cluster)')
    parser.add_argument('--workers', type=int, help='local cluster: worker processes '
                                                    '(default: one per core)')
    parser.add_argument('--serial', action='store_true',
                        help='no Dask: the tasks one after the other here (a baseline)')
    parser.add_argument('--calibration', type=Path,
                        help='calibration file for a calibrated scenario (default: run its '
                             'calibration once first)')
    parser.add_argument('--keep-bags', action='store_true', help='keep each task\'s bag')
    parser.add_argument('--resume', action='store_true',
                        help='skip the tasks --out already holds a result of')
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_arg_parser()
    args = parser.parse_args(argv)
    from de_bringup.graph.spec import RunError
    from de_bringup.scenarios.run import get_scenario
    try:
        scenario = get_scenario(args.scenario)
        swept = [parse_set(text) for text in args.sets]
        tasks = make_tasks(swept, parse_seeds(args.seeds))
    except (RunError, GridError) as err:
        parser.error(str(err))
    if args.workers is not None and args.workers < 1:
        parser.error(f'--workers {args.workers}: at least 1')
    if args.serial and args.scheduler:
        parser.error('--serial runs here: it takes no --scheduler')
    stamp = datetime.datetime.now().strftime('%Y%m%d_%H%M%S')
    out = args.out or Path('bags') / f'sweep_{scenario.name}_{stamp}'
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        print(f'{PROG}: error: cannot write {out}: {err.strerror}', file=sys.stderr)
        return 1
    title = f'{PROG} {scenario.name}: ' + (', '.join(s.label for s in swept) or 'no parameter')
    rows: dict[str, dict] = {}
    if args.resume:
        for task in tasks:
            done = out / 'tasks' / task.key / 'row.json'
            if done.is_file():
                rows[task.key] = json.loads(done.read_text())
        print(f'{PROG}: resuming: {len(rows)} of {len(tasks)} task(s) already done')
    base = {'scenario': scenario.name, 'directory': str(out.resolve()),
            'keep_bag': args.keep_bags,
            'calibration': str(args.calibration.resolve()) if args.calibration else None}
    specs = [{**base, 'key': t.key, 'overrides': t.overrides(), 'seed': t.seed}
             for t in tasks if t.key not in rows]
    started, total = time.monotonic(), len(tasks)

    def on_row(row: dict) -> None:
        rows[row['key']] = row
        finished = len(rows)
        rate = (time.monotonic() - started) / max(1, finished - (total - len(specs)))
        failed = sum(r['status'] != 'ok' for r in rows.values())
        retried = f', rerun after a lost worker x{row["attempts"] - 1}' \
            if row.get('attempts', 1) > 1 else ''
        print(f'{PROG}: {finished}/{total} done ({failed} failed), ETA '
              f'{rate * (total - finished):.0f} s: {row["key"]} {row["status"]}'
              f'{" (" + row["reason"] + ")" if row["reason"] else ""}{retried}', flush=True)

    interrupted = False
    try:
        if scenario.calibrated and args.calibration is None and specs:
            calibration = _calibrate(scenario, out, base, args)
            for spec in specs:
                spec['calibration'] = calibration
        if args.serial:
            run_serially(specs, on_row)
        elif specs:
            with dask_client(args.scheduler, args.workers) as client:
                link = getattr(client, 'dashboard_link', '')
                print(f'{PROG}: {len(specs)} task(s) on Dask {client.scheduler.address} '
                      f'({len(client.scheduler_info()["workers"])} worker(s)); dashboard: '
                      f'{link or "none"}', flush=True)
                run_on_dask(client, specs, on_row)
    except KeyboardInterrupt:
        interrupted = True
    except RuntimeError as err:
        print(f'{PROG}: error: {err}', file=sys.stderr)
        return 1
    write_tables(out, tasks, rows, title + (' (incomplete: interrupted)' if interrupted else ''))
    figure = plot(out, swept, tasks, rows, title)
    failed = [k for k, r in rows.items() if r['status'] != 'ok']
    print(f'{PROG}: {len(rows)} of {total} task(s) in {out}/sweep.md, sweep.csv'
          f'{", sweep.png" if figure else ""}; {len(failed)} failed'
          f'{"; INCOMPLETE (interrupted)" if interrupted else ""}')
    return 130 if interrupted else (1 if failed else 0)


def _calibrate(scenario, out: Path, base: dict, args) -> str:
    """Run the scenario's calibration once; the path of its calibration file."""
    from de_bringup.sweep.task import run_task
    print(f'{PROG}: calibrating first ({scenario.calibration})', flush=True)
    row = run_task({**base, 'scenario': scenario.calibration, 'key': 'calibration',
                    'overrides': {}, 'seed': None, 'keep_bag': True})
    path = out / 'tasks' / 'calibration' / 'bag' / 'calibration.yaml'
    if row['status'] != 'ok' or not path.is_file():
        raise RuntimeError(f'the calibration {scenario.calibration} failed: {row["reason"]}')
    return str(path)


if __name__ == '__main__':
    sys.exit(main())
