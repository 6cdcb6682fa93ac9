"""
One task of a sweep, run in isolation: a child process (``python -m de_bringup.sweep.task``)
that runs the scenario with the task's parameter values and seed into its own bag directory,
on a DDS domain that its Dask worker holds for itself (:func:`worker_domain`), and whose
``result.json`` gives the task's metrics. :func:`run_task` is what a worker executes. A task
marked ``warm`` runs in its worker's one long-lived child instead (``--serve``: one run after
another, as ``de_reproduce``'s runs need no isolation from each other), which saves a start
and the first run's imports per task.
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import fcntl
import json
import os
from pathlib import Path
import select
import shutil
import signal
import socket
import subprocess
import sys
import threading
import time

DOMAINS = range(120, 230)  # DDS domains a sweep's worker threads take, one each per host
TASK_TIMEOUT = 3600.0  # s of wall time one task may take
# per thread running tasks: the domain lock it holds (kept open for its life), its warm runner
_held: dict[int, dict] = {}


def worker_domain() -> int:
    """
    A DDS domain no other worker thread on this host holds (a worker may run a task per
    thread): a lock file held while this thread lives.
    """
    held = _held.setdefault(threading.get_ident(), {})
    if 'domain' in held:
        return held['domain']
    for domain in DOMAINS:
        handle = open(f'/tmp/de_sweep_domain_{domain}.lock', 'w')
        try:
            fcntl.flock(handle, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            handle.close()
            continue
        held.update(domain=domain, handle=handle)
        return domain
    raise RuntimeError(f'every DDS domain {DOMAINS.start}-{DOMAINS.stop - 1} is held')


def run_task(spec: dict) -> dict:
    """
    One task's row on a Dask worker (``key``, ``status``, ``reason``, ``metrics``, ``checks``,
    ``attempts``, ``worker``, ``seconds`` of the run itself, the whole ``document``) from
    ``spec``; its bag and log are ``spec['bag']`` and ``spec['log']`` where given, else in
    ``<directory>/tasks/<key>/``.
    """
    from de_bringup.graph.children import parent_death_preexec

    task_dir = Path(spec['directory']) / 'tasks' / spec['key']
    task_dir.mkdir(parents=True, exist_ok=True)
    with open(task_dir / 'attempts', 'a') as f:
        f.write(f'{socket.gethostname()} {os.getpid()} {time.time():.3f}\n')
    attempts = len((task_dir / 'attempts').read_text().splitlines())
    bag = Path(spec.get('bag') or task_dir / 'bag')
    log_path = Path(spec.get('log') or task_dir / 'run.log')
    timing = task_dir / 'seconds'
    timing.unlink(missing_ok=True)  # an earlier attempt's
    if bag.exists():
        shutil.rmtree(bag)  # an earlier attempt's, cut short
    args = ['--scenario', spec['scenario'], '--bag', str(bag), '--overrides',
            json.dumps(spec['overrides']), '--seconds', str(timing)]
    if spec['seed'] is not None:
        args += ['--seed', str(spec['seed'])]
    if spec.get('calibration'):
        args += ['--calibration', str(spec['calibration'])]
    env = {**os.environ, 'ROS_DOMAIN_ID': str(worker_domain())}
    started = time.monotonic()
    row = {'key': spec['key'], 'attempts': attempts, 'worker': f'{socket.gethostname()}:'
           f'{os.getpid()}', 'metrics': {}, 'checks': {}, 'status': 'failed', 'reason': ''}
    if spec.get('warm'):
        log_path.write_text('')  # (one that cannot be written fails here, as below)
        returncode = _run_warm(args, log_path, env)
    else:
        with open(log_path, 'w') as log:
            try:
                returncode = subprocess.run(
                    [sys.executable, '-m', 'de_bringup.sweep.task', *args], stdout=log,
                    stderr=subprocess.STDOUT, env=env, timeout=TASK_TIMEOUT,
                    preexec_fn=parent_death_preexec()).returncode
            except subprocess.TimeoutExpired:
                returncode = None
    if returncode is None:
        row['reason'] = f'no result within {TASK_TIMEOUT:g} s'
        return row
    row['seconds'] = (float(timing.read_text()) if timing.is_file()
                      else time.monotonic() - started)
    result = bag / 'result.json'
    if returncode != 0 or not result.is_file():
        lines = log_path.read_text(errors='replace').strip().splitlines()
        errors = [line for line in lines if 'error' in line.lower()]
        row['reason'] = (errors or lines or [f'exit {returncode}'])[-1].strip()[:300]
        return row
    document = json.loads(result.read_text())
    row.update(status='ok', metrics=document['metrics'], checks=document['checks'],
               document=document)
    (task_dir / 'row.json').write_text(json.dumps(row))
    if not spec.get('keep_bag'):
        shutil.rmtree(bag, ignore_errors=True)
    return row


def _run_warm(args: list[str], log: Path, env: dict) -> int | None:
    """One run in this worker's warm runner (started on first use, again if it died)."""
    from de_bringup.graph.children import parent_death_preexec

    held = _held.setdefault(threading.get_ident(), {})
    runner = held.get('runner')
    if runner is None or runner.poll() is not None:
        runner = held['runner'] = subprocess.Popen(
            [sys.executable, '-m', 'de_bringup.sweep.task', '--serve'], stdin=subprocess.PIPE,
            stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True, env=env,
            preexec_fn=parent_death_preexec())
    try:
        runner.stdin.write(json.dumps({'args': args, 'log': str(log)}) + '\n')
        runner.stdin.flush()
    except BrokenPipeError:
        return runner.wait()
    if not select.select([runner.stdout], [], [], TASK_TIMEOUT)[0]:
        runner.kill()
        return None
    line = runner.stdout.readline()
    if not line:  # the runner died mid-run: its exit status is the run's
        with open(log, 'a') as f:
            f.write(f'error: the runner process ended mid-run (exit {runner.wait()})\n')
        return runner.returncode
    return json.loads(line)['returncode']


@contextlib.contextmanager
def _output_to(log: Path):
    """This process's file descriptors 1 and 2 (the nodes' rcutils logging too) into ``log``."""
    sys.stdout.flush()
    sys.stderr.flush()
    saved = (os.dup(1), os.dup(2))
    try:
        with log.open('w') as out:
            os.dup2(out.fileno(), 1)
            os.dup2(out.fileno(), 2)
            try:
                yield
            finally:
                sys.stdout.flush()
                sys.stderr.flush()
                os.dup2(saved[0], 1)
                os.dup2(saved[1], 2)
    finally:
        for fd in saved:
            os.close(fd)


def serve() -> int:
    """The warm runner: one JSON request a line on stdin, its exit status a line on stdout."""
    import traceback

    replies = os.fdopen(os.dup(1), 'w')
    for line in sys.stdin:
        request = json.loads(line)
        try:
            with _output_to(Path(request['log'])):
                try:
                    returncode = main(request['args'])
                except BaseException:  # noqa: BLE001 - the run's failure, not the runner's
                    traceback.print_exc()
                    returncode = 1
        except OSError:  # its log cannot be written (run_task says so)
            returncode = 1
        replies.write(json.dumps({'returncode': returncode}) + '\n')
        replies.flush()
    return 0


def _with_overrides(scenario, overrides: dict):
    """The scenario with each named node's parameters updated; a node it lacks is an error."""
    from de_bringup.graph.spec import NodeSpec
    from de_bringup.graph.spec import RunError

    names = [n.executable for n in scenario.nodes]
    unknown = sorted(set(overrides) - set(names))
    if unknown:
        raise RunError(f'{scenario.name} has no node {", ".join(unknown)} (its nodes: '
                       f'{", ".join(names)})')
    nodes = tuple(NodeSpec(n.executable, {**n.parameters, **overrides.get(n.executable, {})})
                  for n in scenario.nodes)
    return dataclasses.replace(scenario, nodes=nodes)


def main(argv: list[str] | None = None) -> int:
    """The task's child process: one scenario run with overrides (module docstring)."""
    from de_bringup.graph.spec import RunError
    from de_bringup.scenarios.run import get_scenario
    from de_bringup.scenarios.run import run_scenario
    from de_bringup.scenarios.run import with_seed

    parser = argparse.ArgumentParser(prog='de_sweep task', description=main.__doc__)
    parser.add_argument('--scenario', required=True)
    parser.add_argument('--bag', type=Path, required=True)
    parser.add_argument('--overrides', default='{}', help='JSON: node -> {parameter: value}')
    parser.add_argument('--seed', type=int)
    parser.add_argument('--calibration', type=Path)
    parser.add_argument('--seconds', type=Path, help='write the run\'s wall time, s, here')
    args = parser.parse_args(argv)
    # Ctrl-C stops the run as in de_scenario, although the worker that started it ignores it
    signal.signal(signal.SIGINT, signal.default_int_handler)
    try:
        scenario = get_scenario(args.scenario)
        if args.seed is not None:
            scenario = with_seed(scenario, args.seed)
        scenario = _with_overrides(scenario, json.loads(args.overrides))
        started = time.monotonic()
        result, _ = run_scenario(scenario, bag=args.bag, calibration=args.calibration)
        if args.seconds is not None:
            args.seconds.write_text(f'{time.monotonic() - started!r}\n')
    except RunError as err:
        print(f'error: {err}', file=sys.stderr)
        return 1
    return 130 if result.interrupted else 0


if __name__ == '__main__':
    sys.exit(serve() if sys.argv[1:] == ['--serve'] else main())
