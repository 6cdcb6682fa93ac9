"""
A second host joins a sweep by the scheduler's address alone: a ``dask scheduler`` and one
worker on host 0, ``dask worker tcp://SCHEDULER`` on host 1 (two network namespaces joined by
a veth pair, ``support.netns``), ``de_sweep --scheduler`` on host 0. Both hosts run tasks (each
task's DDS domain on its own host's loopback) and the table equals the same tasks run
serially. The project is "installed" on both (one machine); ``--out`` is a folder both hosts
see, as a shared filesystem would give. Marked ``slow``: CI runs it.
"""

import csv
import json
import os
from pathlib import Path
import subprocess
import sys
import time

import pytest

from support.netns import address
from support.netns import hosts  # noqa: F401 - the fixture
from support.processes import executable

pytestmark = [pytest.mark.ros, pytest.mark.slow]

SWEEP = ('smoke', '--set', 'constant_command:voltage=40,60,80,100', '--seeds', '0')
WALL_CLOCK = {'real_time_factor', 'attempts'}  # what depends on the machine's speed and luck


def _dask(*args: str) -> list[str]:
    return [os.path.join(os.path.dirname(sys.executable), 'dask'), *args]


def _wait_for_text(path: Path, text: str, proc: subprocess.Popen, timeout: float) -> str:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        found = path.read_text() if path.exists() else ''
        if text in found:
            return found
        assert proc.poll() is None, f'{path.name}: exited {proc.returncode}:\n{found[-2000:]}'
        time.sleep(0.1)
    pytest.fail(f'{path.name}: no {text!r} within {timeout:g} s')


def _table(out: Path) -> list[dict]:
    with open(out / 'sweep.csv') as f:
        return [{k: v for k, v in row.items() if k not in WALL_CLOCK} for row in csv.DictReader(f)]


def test_a_worker_on_a_second_host_joins_by_the_schedulers_address(hosts, tmp_path):
    env = {**os.environ}  # each task on its own host's loopback: no DDS traffic over the link
    scheduler_log, here_log, there_log = (tmp_path / f'{n}.log' for n in
                                          ('scheduler', 'worker_here', 'worker_there'))
    port = 8786 + os.getpid() % 1000
    url = f'tcp://{address(0)}:{port}'
    with open(scheduler_log, 'w') as log:
        scheduler = hosts.exec(0, _dask('scheduler', '--host', address(0), '--port', str(port),
                                        '--no-dashboard'), log, env)
    _wait_for_text(scheduler_log, 'Scheduler at:', scheduler, 60.0)
    workers = {}
    for host, name, path in ((0, 'here', here_log), (1, 'there', there_log)):
        with open(path, 'w') as log:
            workers[name] = hosts.exec(host, _dask('worker', url, '--nthreads', '1', '--no-nanny',
                                                   '--no-dashboard', '--name', name), log, env)
    for name, path in (('here', here_log), ('there', there_log)):
        _wait_for_text(path, 'Registered to', workers[name], 120.0)
    out = tmp_path / 'two_hosts'
    sweep = subprocess.run(['ip', 'netns', 'exec', hosts.ns[0],
                            executable('de_bringup', 'de_sweep'), *SWEEP, '--scheduler', url,
                            '--out', str(out)], capture_output=True, text=True, timeout=600,
                           env=env)
    assert sweep.returncode == 0, sweep.stdout + sweep.stderr
    assert f'4 task(s) on Dask {url}' in sweep.stdout, sweep.stdout
    # every task ran on one of the two workers, and each host ran at least one
    pids = {json.loads(p.read_text())['worker'].split(':')[-1]
            for p in out.glob('tasks/*/row.json')}
    assert pids <= {str(w.pid) for w in workers.values()}, pids
    assert pids == {str(w.pid) for w in workers.values()}, (pids, sweep.stdout)
    assert url in there_log.read_text()  # it reached the scheduler over the link
    serial = subprocess.run([executable('de_bringup', 'de_sweep'), *SWEEP, '--serial', '--out',
                             str(tmp_path / 'serial')], capture_output=True, text=True,
                            timeout=600, env=env)
    assert serial.returncode == 0, serial.stdout + serial.stderr
    assert _table(out) == _table(tmp_path / 'serial')
    assert all(row['status'] == 'ok' for row in _table(out))
