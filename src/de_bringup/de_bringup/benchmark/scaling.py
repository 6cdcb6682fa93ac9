"""
Scaling: the tube loop with 1, 2, 4 and 8 rigs in one process and one graph (the slowest
rig's real-time factor against one rig's), and 4 rigs as 4 ``de_run`` processes (their
aggregate sim s per wall s against one such process alone).
"""

from __future__ import annotations

import os
from pathlib import Path
import re
import subprocess
import tempfile
import time

from de_bringup.benchmark.report import row
from de_bringup.benchmark.report import Row
from de_bringup.benchmark.session import BenchmarkSession
from de_bringup.benchmark.session import de_run_command
from de_bringup.graph.runner import RunError
from de_bringup.graph.runner import RunSpec

SCALE_RIGS = (1, 2, 4, 8)
PROCESS_RIGS = 4  # rigs of the separate-process measurement


def measure_scale(session: BenchmarkSession) -> list[Row]:
    """The slowest rig's real-time factor with 1, 2, 4 and 8 rigs against one rig's."""
    duration = 5.0 if session.quick else 60.0
    loop = session.tube_loop()
    rtf = {}
    for n in SCALE_RIGS:
        rigs = tuple(f'/act{k + 1}' for k in range(n))
        rtf[n] = session.run(f'scale_{n}', RunSpec(nodes=loop, duration=duration,
                                                   rigs=rigs)).real_time_factor
    return [row(f'scale_rtf_{n}_rigs', rtf[n], 'x real time', rtf[1], '1 rig, same sweep',
                note=f'aggregate {n * rtf[n]:.3g}x ({n} x slowest rig); one process, '
                     'not recorded')
            for n in SCALE_RIGS]


def measure_rig_processes(session: BenchmarkSession) -> list[Row]:
    """
    Aggregate sim s per wall s of 4 rigs, each a ``de_run`` process of its own (own DDS
    domain), against one such rig alone.
    """
    duration = 10.0 if session.quick else 120.0
    loop = session.tube_loop()
    base = int(os.environ.get('ROS_DOMAIN_ID', '0') or 0)
    free = [d for d in range(1, 101) if d != base]  # the domains de_reproduce --jobs uses
    with tempfile.TemporaryDirectory(prefix='de_benchmark_rigs_') as tmp:
        spans = {}
        for n in (1, PROCESS_RIGS):
            session.log(f'rig_processes: {n} de_run process(es), {duration:g} s sim each ...')
            procs = []
            for k in range(n):
                cmd = de_run_command(loop, duration, f'/rig{k + 1}', Path(tmp))
                env = {**os.environ, 'ROS_DOMAIN_ID': str(free[(base + k) % len(free)])}
                procs.append(subprocess.Popen(cmd, env=env, stdout=subprocess.PIPE,
                                              stderr=subprocess.DEVNULL, text=True))
            starts, ends = [], []
            for proc in procs:
                out, _ = proc.communicate()
                end = time.monotonic()
                found = re.search(r'in ([0-9.]+) s wall', out)
                if proc.returncode != 0 or found is None:
                    raise RunError(f'rig_processes: de_run exited {proc.returncode}: '
                                   f'{out.strip()[-200:]}')
                ends.append(end)
                starts.append(end - float(found.group(1)))
            spans[n] = max(ends) - min(starts)
            session.log(f'rig_processes: {n} rig(s): {n * duration / spans[n]:.3g} sim s '
                        'per wall s')
    one = duration / spans[1]
    every = PROCESS_RIGS * duration / spans[PROCESS_RIGS]
    return [row(f'rig_processes_{PROCESS_RIGS}', every, 'sim s / wall s', one,
                '1 rig, one de_run process', low=1.6, on='ratio',
                note=f'{PROCESS_RIGS} de_run processes (tube Eq. 12 loop, not recorded, each '
                     f'in its own DDS domain), {duration:g} s sim each, on '
                     f'{os.cpu_count()} cores: {PROCESS_RIGS} x sim over the wall span from '
                     'the first bench release to the last end')]
