"""
One task of a sweep, run in isolation: a child process (``python -m de_bringup.sweep.task``)
that runs the scenario with the task's parameter values and seed into its own bag directory,
on a DDS domain that its Dask worker holds for itself (:func:`worker_domain`), and whose
``result.json`` gives the task's metrics. :func:`run_task` is what a worker executes.
"""

from __future__ import annotations

import argparse
import dataclasses
import fcntl
import json
import os
from pathlib import Path
import shutil
import signal
import socket
import subprocess
import sys
import time

DOMAINS = range(120, 230)  # DDS domains a sweep's workers take, one each per host
TASK_TIMEOUT = 3600.0  # s of wall time one task may take
_held: dict[str, object] = {}  # the domain lock this process holds, kept open for its life


def worker_domain() -> int:
    """A DDS domain no other worker on this host holds: a lock file held while this lives."""
    if 'domain' in _held:
        return _held['domain']
    for domain in DOMAINS:
        handle = open(f'/tmp/de_sweep_domain_{domain}.lock', 'w')
        try:
            fcntl.flock(handle, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            handle.close()
            continue
        _held.update(domain=domain, handle=handle)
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
    cmd = [sys.executable, '-m', 'de_bringup.sweep.task', '--scenario', spec['scenario'],
           '--bag', str(bag), '--overrides', json.dumps(spec['overrides']),
           '--seconds', str(timing)]
    if spec['seed'] is not None:
        cmd += ['--seed', str(spec['seed'])]
    if spec.get('calibration'):
        cmd += ['--calibration', str(spec['calibration'])]
    env = {**os.environ, 'ROS_DOMAIN_ID': str(worker_domain())}
    started = time.monotonic()
    row = {'key': spec['key'], 'attempts': attempts, 'worker': f'{socket.gethostname()}:'
           f'{os.getpid()}', 'metrics': {}, 'checks': {}, 'status': 'failed', 'reason': ''}
    with open(log_path, 'w') as log:
        try:
            done = subprocess.run(cmd, stdout=log, stderr=subprocess.STDOUT, env=env,
                                  timeout=TASK_TIMEOUT, preexec_fn=parent_death_preexec())
        except subprocess.TimeoutExpired:
            row['reason'] = f'no result within {TASK_TIMEOUT:g} s'
            return row
    row['seconds'] = (float(timing.read_text()) if timing.is_file()
                      else time.monotonic() - started)
    result = bag / 'result.json'
    if done.returncode != 0 or not result.is_file():
        lines = log_path.read_text(errors='replace').strip().splitlines()
        errors = [line for line in lines if 'error' in line.lower()]
        row['reason'] = (errors or lines or [f'exit {done.returncode}'])[-1].strip()[:300]
        return row
    document = json.loads(result.read_text())
    row.update(status='ok', metrics=document['metrics'], checks=document['checks'],
               document=document)
    (task_dir / 'row.json').write_text(json.dumps(row))
    if not spec.get('keep_bag'):
        shutil.rmtree(bag, ignore_errors=True)
    return row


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
    sys.exit(main())
