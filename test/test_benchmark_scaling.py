"""
The cores one rig process keeps busy (``rig_process_cores``), read from /proc, the bound
they put on the aggregate of several rig processes, and the machine's own ceiling (busy
loops); the ``jobs`` subset's share of the whole reproduction. Never a wall-clock threshold.
"""

import json
import os
from pathlib import Path
import time

import pytest

from benchmarks.jobs import share_of_reproduction
from benchmarks.scaling import cpu_seconds
from benchmarks.scaling import PROCESS_RIGS
from benchmarks import de_benchmark as benchmark


def test_cpu_seconds_are_the_cpu_time_the_process_spent():
    stat = Path('/proc/self/stat')
    before, clock = cpu_seconds(stat), time.process_time()
    while time.process_time() - clock < 0.3:  # busy: 0.3 s of CPU, however long it takes
        pass
    spent = time.process_time() - clock
    # /proc counts in clock ticks (10 ms here), process_time to the nanosecond
    assert cpu_seconds(stat) - before == pytest.approx(spent, abs=0.03)


def test_the_share_of_the_reproduction_is_the_subset_walls_over_all():
    walls = {'a': 30.0, 'b': 10.0, 'c': 60.0}
    assert share_of_reproduction(['a', 'b'], walls) == pytest.approx(0.4)
    assert share_of_reproduction(['a', 'd'], walls) is None  # not on the page: no share
    assert share_of_reproduction(['a'], {}) is None


@pytest.mark.ros
def test_rig_process_rows_bound_the_aggregate_by_one_rigs_cores(tmp_path, tube_calibration_file):
    out = tmp_path / 'bench.json'
    # the sensing model given (--calibration), from the session's one calibration run
    assert benchmark.main(['--quick', '--only', 'rig_processes', '--calibration',
                           str(tube_calibration_file), '--json', str(out)]) == 0
    rows = {r['name']: r for r in json.loads(out.read_text())['rows']}
    nproc = os.cpu_count()
    for label in ('tube', 'stack'):
        cores = rows[f'rig_process_cores_{label}']
        # one process of a few threads: busy, and on no more cores than the machine has
        assert 0.0 < cores['value'] <= nproc, cores
        assert cores['target'] == f'<= {nproc / 1.6:g}'
    busy = rows[f'cpu_processes_{PROCESS_RIGS}']  # the machine's own ceiling, same run
    assert busy['value'] > 0.0 and busy['baseline'] > 0.0
    bound = rows[f'rig_processes_{PROCESS_RIGS}_bound']
    assert bound['baseline'] == pytest.approx(
        min(PROCESS_RIGS, nproc / rows['rig_process_cores_tube']['value']))
    assert bound['value'] == pytest.approx(rows[f'rig_processes_{PROCESS_RIGS}']['ratio'])
