"""
Running a list of scenarios for ``de_reproduce``: one after another in this process, or in
``--jobs N`` worker processes, each on a DDS domain of its own, calibrations first and then the
longest first.
"""

from __future__ import annotations

import contextlib
import os
from pathlib import Path
import re
import signal
import sys
import time

from de_bringup.graph.spec import RunError
from de_bringup.scenarios.results_page import PAGE
from de_bringup.scenarios.run import get_scenario
from de_bringup.scenarios.run import run_scenario

class Interrupted(Exception):
    """A run was interrupted (Ctrl-C)."""


def expected_walls(page: Path) -> dict[str, float]:
    """Wall s of each scenario on a results page (its ``Run: X s wall`` lines); {} without one."""
    if not page.is_file():
        return {}
    walls, name = {}, None
    for line in page.read_text().splitlines():
        heading = re.fullmatch(r'### `([^`]+)`', line)
        if heading:
            name = heading.group(1)
        found = re.match(r'Run: ([0-9.]+) s wall', line)
        if found and name is not None:
            walls[name] = float(found.group(1))
    return walls


def start_order(names: list[str], walls: dict[str, float]) -> list[str]:
    """``--jobs N``'s start order: calibrations, unknown wall times, then longest first."""
    calibrations = {get_scenario(n).calibration for n in names if get_scenario(n).calibrated}
    return sorted(names, key=lambda n: (n not in calibrations, n in walls,
                                        -walls.get(n, get_scenario(n).duration)))


def _calibration_for(name: str, calibrations: dict[str, Path]) -> Path | None:
    scenario = get_scenario(name)
    return calibrations.get(scenario.calibration) if scenario.calibrated else None


def _run_in_process(name: str, bag: Path, calibration: Path | None) -> tuple[dict, float]:
    t0 = time.monotonic()
    result, document = run_scenario(get_scenario(name), bag=bag, calibration=calibration,
                                    log=lambda _: None)
    if result.interrupted:
        raise Interrupted(name)
    return document, time.monotonic() - t0


def _worker_start(domains) -> None:
    """A ``--jobs`` worker: its own DDS domain from ``domains``; Ctrl-C is the parent's."""
    os.environ['ROS_DOMAIN_ID'] = str(domains.get())
    signal.signal(signal.SIGINT, signal.SIG_IGN)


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


def _run_in_worker(name: str, bag: Path, calibration: Path | None) -> tuple[dict, float]:
    """One run in a worker process, its output into ``<bags>/<name>.log``."""
    with _output_to(bag.parent / f'{name}.log'):
        return _run_in_process(name, bag, calibration)


def _domains(jobs: int) -> list[int]:
    """One DDS domain per worker, none equal to this process's."""
    base = int(os.environ.get('ROS_DOMAIN_ID', '0') or 0)
    free = [d for d in range(1, 101) if d != base]
    return [free[(base + k) % len(free)] for k in range(jobs)]


def run_all(names: list[str], bags: Path, jobs: int, calibrations: dict[str, Path]):
    """
    Yield (name, result, wall s) of each run as it ends, calibrations first (``calibrations`` gets
    their files); ``jobs`` > 1: worker processes on their own DDS domains, in :func:`start_order`.
    """
    def record(name: str) -> None:
        if (bags / name / 'calibration.yaml').is_file():
            calibrations[name] = bags / name / 'calibration.yaml'

    if jobs == 1:
        for name in names:
            print(f'{name}: {get_scenario(name).duration:g} s sim ...', file=sys.stderr,
                  flush=True)
            document, wall = _run_in_process(name, bags / name,
                                             _calibration_for(name, calibrations))
            record(name)
            yield name, document, wall
        return
    import concurrent.futures
    import multiprocessing

    pending = start_order(names, expected_walls(PAGE))

    def ready(name: str) -> bool:
        scenario = get_scenario(name)
        return not scenario.calibrated or (scenario.calibration not in pending
                                           and scenario.calibration not in running.values())

    context = multiprocessing.get_context('spawn')  # no forked rclpy or DDS state
    domains = context.SimpleQueue()
    for domain in _domains(jobs):
        domains.put(domain)
    running: dict[concurrent.futures.Future, str] = {}
    with concurrent.futures.ProcessPoolExecutor(jobs, mp_context=context,
                                                initializer=_worker_start,
                                                initargs=(domains,)) as pool:
        try:
            while pending or running:
                while len(running) < jobs and any(map(ready, pending)):
                    name = next(filter(ready, pending))
                    pending.remove(name)
                    running[pool.submit(_run_in_worker, name, bags / name,
                                        _calibration_for(name, calibrations))] = name
                finished, _ = concurrent.futures.wait(
                    running, return_when=concurrent.futures.FIRST_COMPLETED)
                for future in finished:
                    name = running.pop(future)
                    try:
                        document, wall = future.result()
                    except concurrent.futures.process.BrokenProcessPool:
                        raise RunError(f'{name}: its worker process died (log: '
                                       f'{bags / name}.log)') from None
                    record(name)
                    yield name, document, wall
        finally:
            pool.shutdown(wait=False, cancel_futures=True)
