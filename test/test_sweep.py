"""
``de_sweep`` on a real Dask cluster: a ``dask scheduler`` and two ``dask worker`` processes on
loopback, started here as a user would. A sweep's table equals the same tasks run serially; a
task with a bad value is its row with the reason and the sweep goes on; a worker killed
mid-task loses no row (its task reruns elsewhere: ``attempts`` 2); ``--resume`` runs nothing
twice.
"""

import csv
import json
import os
from pathlib import Path
import signal
import subprocess
import sys
import time

import pytest

from support.processes import executable

pytestmark = pytest.mark.ros

SWEEP = ('smoke', '--set', 'constant_command:voltage=50,100', '--seeds', '0')
WALL_CLOCK = {'real_time_factor'}  # the only metric that depends on the machine's speed



def dask_cli(*args, log):
    return subprocess.Popen([os.path.join(os.path.dirname(sys.executable), 'dask'), *args],
                            stdout=log, stderr=subprocess.STDOUT, env=os.environ.copy())


@pytest.fixture
def cluster(tmp_path):
    """tcp://... of a scheduler with two single-threaded workers, and the worker processes."""
    file = tmp_path / 'scheduler.json'
    log = open(tmp_path / 'dask.log', 'w')
    scheduler = dask_cli('scheduler', '--host', '127.0.0.1', '--port', '0', '--no-dashboard',
                         '--scheduler-file', str(file), log=log)
    deadline = time.monotonic() + 60
    while not file.exists() and time.monotonic() < deadline:
        time.sleep(0.1)
    assert file.exists(), (tmp_path / 'dask.log').read_text()
    workers = [dask_cli('worker', '--scheduler-file', str(file), '--nthreads', '1',
                        '--no-dashboard', '--name', f'w{k}', log=log) for k in range(2)]
    address = json.loads(file.read_text())['address']
    from distributed import Client
    with Client(address, timeout=60) as client:
        client.wait_for_workers(2, timeout=120)
    yield address, workers
    for proc in (*workers, scheduler):
        proc.send_signal(signal.SIGINT)
    for proc in (*workers, scheduler):
        try:
            proc.wait(timeout=30)
        except subprocess.TimeoutExpired:
            proc.kill()
    log.close()


def de_sweep(*args, timeout=600):
    return subprocess.run([executable('de_bringup', 'de_sweep'), *args], capture_output=True,
                          text=True, timeout=timeout, env=os.environ.copy())


def table(out):
    with open(out / 'sweep.csv') as f:
        return list(csv.DictReader(f))


def comparable(rows):
    return [{k: v for k, v in row.items() if k not in WALL_CLOCK | {'attempts'}} for row in rows]


def test_a_sweep_on_the_cluster_equals_the_same_runs_done_serially(cluster, tmp_path):
    address, _ = cluster
    on_dask = de_sweep(*SWEEP, '--scheduler', address, '--out', str(tmp_path / 'dask'))
    assert on_dask.returncode == 0, on_dask.stdout + on_dask.stderr
    assert '2 task(s) on Dask ' + address in on_dask.stdout
    serial = de_sweep(*SWEEP, '--serial', '--out', str(tmp_path / 'serial'))
    assert serial.returncode == 0, serial.stdout + serial.stderr
    rows = table(tmp_path / 'dask')
    assert [r['constant_command:voltage'] for r in rows] == ['50', '100']
    assert all(r['status'] == 'ok' for r in rows)
    assert comparable(rows) == comparable(table(tmp_path / 'serial'))
    assert float(rows[1]['max_rel_current_error']) < 1e-9  # the smoke check's own 100 V case
    assert (tmp_path / 'dask' / 'sweep.png').stat().st_size > 0
    again = de_sweep(*SWEEP, '--scheduler', address, '--out', str(tmp_path / 'dask'),
                     '--resume')
    assert 'resuming: 2 of 2 task(s) already done' in again.stdout, again.stdout


def test_a_bad_value_is_its_row_and_the_sweep_goes_on(cluster, tmp_path):
    address, _ = cluster
    done = de_sweep('smoke', '--set', 'constant_command:voltage=100,-1e9', '--scheduler',
                    address, '--out', str(tmp_path / 'bad'))
    assert done.returncode == 1, done.stdout + done.stderr
    rows = {r['constant_command:voltage']: r for r in table(tmp_path / 'bad')}
    assert rows['100']['status'] == 'ok'
    assert rows['-1000000000.0']['status'] == 'failed'
    assert 'voltage' in rows['-1000000000.0']['reason'], rows
    assert '1 failed' in done.stdout


@pytest.mark.slow
def test_a_worker_killed_mid_task_loses_no_row(cluster, tmp_path):
    address, _ = cluster
    out = tmp_path / 'killed'
    sweep = subprocess.Popen(
        [executable('de_bringup', 'de_sweep'), 'smoke', '--set',
         'constant_command:voltage=60,70,80,90', '--scheduler', address, '--out', str(out)],
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, env=os.environ.copy())
    deadline, victim = time.monotonic() + 120, None
    while victim is None and time.monotonic() < deadline:
        started = list(out.glob('tasks/*/attempts'))
        if started:
            victim = int(started[0].read_text().split()[1])  # the worker process running it
        time.sleep(0.05)
    assert victim is not None, 'no task started'
    os.kill(victim, signal.SIGKILL)
    text, _ = sweep.communicate(timeout=600)
    assert sweep.returncode == 0, text
    rows = table(out)
    assert [r['status'] for r in rows] == ['ok'] * 4, text
    assert max(int(r['attempts']) for r in rows) == 2, rows
    assert 'rerun after a lost worker' in text
