"""
Soak: the tube closed loop for an hour of sim time (recorded); resident memory and the
real-time factor of its last fifth against its start.
"""

from __future__ import annotations

import os
from pathlib import Path

from benchmarks.report import row
from benchmarks.report import Row
from benchmarks.session import BenchmarkSession
from de_bringup.graph.spec import NodeSpec
from de_bringup.graph.runner import run
from de_bringup.graph.spec import RunError
from de_bringup.graph.spec import RunResult
from de_bringup.graph.spec import RunSpec


def rss_mib() -> float:
    """Resident memory of this process, MiB (Linux /proc)."""
    with open('/proc/self/statm') as f:
        pages = int(f.read().split()[1])
    return pages * os.sysconf('SC_PAGE_SIZE') / 2**20


def soak(nodes: tuple[NodeSpec, ...], duration: float, bag: Path | None,
         every: float = 1.0) -> tuple[RunResult, list[tuple[float, float, float]]]:
    """Run ``nodes`` for ``duration``; samples (sim s, wall s, RSS MiB) every ``every`` s."""
    samples: list[tuple[float, float, float]] = []
    result = run(RunSpec(nodes=nodes, duration=duration, bag=bag), log=lambda _: None,
                 progress_every=every,
                 on_progress=lambda sim, wall: samples.append((sim, wall, rss_mib())))
    return result, samples


def soak_summary(samples: list[tuple[float, float, float]]) -> tuple[float, float, float, float]:
    """
    RSS at 20 % of the run and at its end (MiB), and the real-time factor of the first and last
    fifth of the run (the start-up fifth is left out of the memory baseline: allocations
    settle there).
    """
    n = len(samples)
    if n < 5:
        raise RunError(f'soak: {n} memory samples, at least 5 needed (run longer)')
    k = n // 5
    sim = [s[0] for s in samples]
    wall = [s[1] for s in samples]
    rss = [s[2] for s in samples]
    early = (sim[k] - sim[0]) / (wall[k] - wall[0])
    late = (sim[-1] - sim[-1 - k]) / (wall[-1] - wall[-1 - k])
    return rss[k], rss[-1], early, late


def measure_soak(session: BenchmarkSession) -> list[Row]:
    """Memory growth and late real-time factor of an hour (``--quick``: 300 s) of the tube loop."""
    duration = 300.0 if session.quick else 3600.0
    session.log(f'soak: tube closed loop, {duration:g} s sim, recorded ...')
    result, samples = soak(session.tube_loop(), duration, session.bag('soak'))
    rss0, rss1, early, late = soak_summary(samples)
    note = (f'{duration:g} s sim in {result.wall_time:.0f} s wall, {len(samples)} samples, '
            'one process, recorded')
    return [row('soak_rss', rss1, 'MiB', rss0, 'RSS at 20 % of the run', high=1.10, on='ratio',
                note=note),
            row('soak_rtf_late', late, 'x real time', early, 'the first fifth of the run',
                low=0.8, on='ratio', note='real-time factor of the last fifth')]
