"""
Both cores for scenarios: the wall time of ``de_reproduce --jobs 2`` over ``--jobs 1`` on a
fixed subset of short scenarios (the whole reproduction is too long for the benchmark).
"""

from __future__ import annotations

from pathlib import Path
import subprocess
import sys
import tempfile
import time

from de_bringup.benchmark.report import row
from de_bringup.benchmark.report import Row
from de_bringup.benchmark.session import BenchmarkSession
from de_bringup.graph.runner import RunError

SUBSET = ('stack_fig6', 'stack_fig7', 'stack_fig9_3pc_ekf', 'stack_fig9_3pc_sensor',
          'stack_fig9_2pc4_ekf', 'stack_fig9_2pc4_sensor')
QUICK_SUBSET = SUBSET[:2]


def measure_jobs(session: BenchmarkSession) -> list[Row]:
    """Wall time of the subset with ``--jobs 2`` against ``--jobs 1`` (target <= 0.6)."""
    subset = QUICK_SUBSET if session.quick else SUBSET
    wall = {}
    with tempfile.TemporaryDirectory(prefix='de_benchmark_jobs_') as tmp:
        for jobs in (1, 2):
            out = Path(tmp) / f'jobs{jobs}'
            cmd = [sys.executable, '-m', 'de_bringup.scenarios.reproduce', '--only', *subset,
                   '--jobs', str(jobs), '--out', str(out / 'RESULTS.md'),
                   '--bags', str(out / 'bags')]
            session.log(f'jobs: de_reproduce --jobs {jobs}, {len(subset)} scenarios ...')
            t0 = time.monotonic()
            done = subprocess.run(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                                  text=True, stdin=subprocess.DEVNULL)
            wall[jobs] = time.monotonic() - t0
            # exit 1 with a page written: a scenario's check failed, the timing stands
            if done.returncode not in (0, 1) or not (out / 'RESULTS.md').is_file():
                tail = done.stderr.strip().splitlines()[-1:] or ['no output']
                raise RunError(f'jobs: de_reproduce --jobs {jobs} failed: {tail[0]}')
            session.log(f'jobs: --jobs {jobs}: {wall[jobs]:.1f} s wall')
    return [row('reproduce_jobs_2', wall[2], 's wall', wall[1], 'the same with --jobs 1',
                high=0.6, on='ratio',
                note=f'de_reproduce --only {" ".join(subset)} --out (a temporary directory); '
                     'with --jobs 2 each scenario runs in a process and DDS domain of its own')]
