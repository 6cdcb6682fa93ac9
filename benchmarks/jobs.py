"""
Both cores for scenarios: the wall time of ``de_reproduce --jobs 2`` over ``--jobs 1`` on a
fixed subset that looks like the whole reproduction (too long for the benchmark): tube and
stack runs, short and long, the calibrations they need included.
"""

from __future__ import annotations

from pathlib import Path
import subprocess
import sys
import tempfile
import time

from benchmarks.report import row
from benchmarks.report import Row
from benchmarks.session import BenchmarkSession
from de_bringup.graph.spec import RunError
from de_bringup.scenarios.batch import expected_walls
from de_bringup.scenarios.results_page import PAGE
from de_bringup.scenarios.reproduce import select
from de_bringup.scenarios.results_page import PAGE

# Tube runs (with both calibrations, which de_reproduce adds) and stack runs in about equal
# parts, as in the whole reproduction; the longest stack run (Fig. 10, 1.5 s sim at 20 kHz)
# among short ones, so that the schedule matters.
SUBSET = ('tube_closed_eq12', 'tube_open_sine_0.05', 'tube_improved_eq12',
          'stack_fig10_3pc_ekf', 'stack_fig9_2pc4_ekf', 'stack_fig8_3pc_ekf', 'stack_fig7')
QUICK_SUBSET = ('stack_fig7', 'stack_fig8_3pc_ekf')


def share_of_reproduction(names: list[str], walls: dict[str, float]) -> float | None:
    """The part of the whole reproduction's wall time (``walls``, the results page's) that
    ``names`` took, or None when the page does not know one of them."""
    if not walls or any(n not in walls for n in names):
        return None
    return sum(walls[n] for n in names) / sum(walls.values())


def measure_jobs(session: BenchmarkSession) -> list[Row]:
    """Wall time of the subset with ``--jobs 2`` against ``--jobs 1`` (target <= 0.6)."""
    subset = QUICK_SUBSET if session.quick else SUBSET
    names = select([], list(subset))  # what de_reproduce runs: the calibrations added
    share = share_of_reproduction(names, expected_walls(PAGE))
    wall = {}
    with tempfile.TemporaryDirectory(prefix='de_benchmark_jobs_') as tmp:
        for jobs in (1, 2):
            out = Path(tmp) / f'jobs{jobs}'
            cmd = [sys.executable, '-m', 'de_bringup.scenarios.reproduce', '--only', *subset,
                   '--jobs', str(jobs), '--out', str(out / 'RESULTS.md'),
                   '--bags', str(out / 'bags')]
            session.log(f'jobs: de_reproduce --jobs {jobs}, {len(names)} scenarios ...')
            t0 = time.monotonic()
            done = subprocess.run(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                                  text=True, stdin=subprocess.DEVNULL)
            wall[jobs] = time.monotonic() - t0
            # exit 1 with a page written: a scenario's check failed, the timing stands
            if done.returncode not in (0, 1) or not (out / 'RESULTS.md').is_file():
                tail = done.stderr.strip().splitlines()[-1:] or ['no output']
                raise RunError(f'jobs: de_reproduce --jobs {jobs} failed: {tail[0]}')
            session.log(f'jobs: --jobs {jobs}: {wall[jobs]:.1f} s wall')
    part = ('' if share is None else
            f'; these runs took {share:.0%} of the whole reproduction\'s wall time on {PAGE}')
    return [row('reproduce_jobs_2', wall[2], 's wall', wall[1], 'the same with --jobs 1',
                high=0.6, on='ratio',
                note=f'de_reproduce --only {" ".join(subset)} --out (a temporary directory), '
                     f'{len(names)} scenarios with the calibrations{part}; with --jobs 2 two '
                     'worker processes, each on a DDS domain of its own, run the scenarios '
                     'one after another, longest first')]
