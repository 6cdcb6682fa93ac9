"""
Running a list of scenarios for ``de_reproduce``: one after another in this process, or with
``--jobs N`` on the Dask engine of the sweeps (:mod:`de_bringup.sweep.engine`), each run a
process on a DDS domain of its own, calibrations first and then the longest first.
"""

from __future__ import annotations

from pathlib import Path
import re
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


def _task(name: str, bags: Path, calibration: Path | None) -> dict:
    """
    The engine's task of one run: its bag ``<bags>/<name>``, its output ``<name>.log``, in its
    worker's warm runner (the runs need no isolation from each other, as in the serial page).
    """
    return {'key': name, 'scenario': name, 'directory': str(bags.resolve()),
            'bag': str((bags / name).resolve()), 'log': str((bags / f'{name}.log').resolve()),
            'overrides': {}, 'seed': None, 'keep_bag': True, 'warm': True,
            'calibration': str(calibration.resolve()) if calibration else None}


def run_all(names: list[str], bags: Path, jobs: int, calibrations: dict[str, Path]):
    """
    Yield (name, result, wall s) of each run as it ends, calibrations first (``calibrations`` gets
    their files); ``jobs`` > 1: on a local Dask cluster of that many workers
    (:mod:`de_bringup.sweep.engine`), each run a process on its worker's DDS domain, at most
    ``jobs`` at once in :func:`start_order`. A run that fails does not stop the others (nor
    does a worker lost mid-run: Dask reruns its run); the runs that need a failed calibration
    are not started; at the end a :class:`RunError` names every failed run.
    """
    failed: dict[str, str] = {}

    def record(name: str) -> None:
        if (bags / name / 'calibration.yaml').is_file():
            calibrations[name] = bags / name / 'calibration.yaml'

    def blocked(name: str) -> str:
        scenario = get_scenario(name)
        if scenario.calibrated and scenario.calibration in failed:
            return f'not run: its calibration {scenario.calibration} failed'
        return ''

    if jobs == 1:
        for name in names:
            if blocked(name):
                failed[name] = blocked(name)
                continue
            print(f'{name}: {get_scenario(name).duration:g} s sim ...', file=sys.stderr,
                  flush=True)
            try:
                document, wall = _run_in_process(name, bags / name,
                                                 _calibration_for(name, calibrations))
            except RunError as err:
                failed[name] = str(err)
                continue
            record(name)
            yield name, document, wall
        _raise_failed(failed, bags, logs=False)
        return
    from distributed import wait

    from de_bringup.sweep.engine import dask_client
    from de_bringup.sweep.engine import row_of
    from de_bringup.sweep.engine import submit

    pending = start_order(names, expected_walls(PAGE))
    running: dict[object, str] = {}

    def ready(name: str) -> bool:
        scenario = get_scenario(name)
        return not scenario.calibrated or (scenario.calibration not in pending
                                           and scenario.calibration not in running.values())

    with dask_client(None, jobs) as client:
        print(f'de_reproduce: {len(names)} runs on Dask, {jobs} workers; dashboard: '
              f'{getattr(client, "dashboard_link", "") or "none"}', file=sys.stderr, flush=True)
        try:
            while pending or running:
                while len(running) < jobs and any(map(ready, pending)):
                    name = next(filter(ready, pending))
                    pending.remove(name)
                    if blocked(name):
                        failed[name] = blocked(name)
                        continue
                    spec = _task(name, bags, _calibration_for(name, calibrations))
                    running[submit(client, spec, prefix='de-reproduce')] = name
                if not running:
                    continue
                finished = wait(list(running), return_when='FIRST_COMPLETED').done
                for future in finished:
                    name = running.pop(future)
                    row = row_of(future, {'key': name})
                    if row['status'] != 'ok':
                        failed[name] = row['reason'] or 'failed'
                        continue
                    record(name)
                    yield name, row['document'], row['seconds']
        except BaseException:
            client.cancel(list(running))
            raise
    _raise_failed(failed, bags, logs=True)


def _raise_failed(failed: dict[str, str], bags: Path, *, logs: bool) -> None:
    """A :class:`RunError` naming each failed run and why (and its log), if one failed."""
    if failed:
        raise RunError(f'{len(failed)} run(s) failed: ' + '; '.join(
            f'{name}: {reason}' + (f' (log: {bags / name}.log)' if logs else '')
            for name, reason in failed.items()))
