"""
Scaling: 1, 2, 4 and 8 tube rigs in one graph (the slowest rig's real-time factor against
one rig's), and 4 rigs in processes of their own against one, beside the cores one rig
process keeps busy: n rigs of c cores on N cores reach at most min(n, N / c) x one rig.
"""

from __future__ import annotations

import dataclasses
import os
from pathlib import Path
import re
import subprocess
import sys
import tempfile
import time

from benchmarks.graph_rtf import stack_nodes
from benchmarks.report import row
from benchmarks.report import Row
from benchmarks.session import BenchmarkSession
from benchmarks.session import de_run_command
from de_bringup.graph.rig_processes import child_command
from de_bringup.graph.spec import NodeSpec
from de_bringup.graph.spec import RunError
from de_bringup.graph.spec import RunSpec

SCALE_RIGS = (1, 2, 4, 8)
PROCESS_RIGS = 4  # rigs of the separate-process measurement
AGGREGATE_TARGET = 1.6  # the target: 4 rig processes on 2 cores, x one rig
CLOCK_TICKS = os.sysconf('SC_CLK_TCK')  # /proc CPU times are in these, per s


def cpu_seconds(stat: Path) -> float:
    """User + system CPU time of a process (all its threads) or thread, from its /proc stat, s."""
    fields = stat.read_text().rsplit(')', 1)[1].split()  # after the command name
    return (int(fields[11]) + int(fields[12])) / CLOCK_TICKS  # utime, stime (proc(5))


@dataclasses.dataclass(frozen=True)
class ProcessCores:
    """
    Cores one ``de_run`` process keeps busy while its rig runs: CPU s over wall s from the
    bench's release to its last line; ``total`` all threads, ``main`` the executor's thread,
    ``wall`` the window (s).
    """

    total: float
    main: float
    wall: float

    @property
    def others(self) -> float:
        """The other threads (DDS receive and event threads, the executor's), cores."""
        return self.total - self.main


def process_cores(nodes: tuple[NodeSpec, ...], duration: float, namespace: str,
                  scratch: Path, env: dict) -> ProcessCores:
    """
    Run ``nodes`` as one ``de_run`` process and measure the cores it keeps busy: its /proc CPU
    times (the process and its main thread) at its ``bench released`` line and at its last
    line (``de_run: ... s wall``; if it has exited by then, the last progress line).
    """
    cmd = de_run_command(nodes, duration, namespace, scratch)
    errors = tempfile.TemporaryFile('w+')  # the nodes' log lines, for a failure's message
    proc = subprocess.Popen(cmd, env={**env, 'PYTHONUNBUFFERED': '1'}, stdout=subprocess.PIPE,
                            stderr=errors, text=True)
    marks = []  # (wall s, process CPU s, main thread CPU s)
    proc_dir = Path(f'/proc/{proc.pid}')
    try:
        for line in proc.stdout:
            if 'released' in line or line.startswith(('sim ', 'de_run:')):
                try:
                    marks.append((time.monotonic(), cpu_seconds(proc_dir / 'stat'),
                                  cpu_seconds(proc_dir / 'task' / str(proc.pid) / 'stat')))
                except OSError:  # gone after its last line: the progress lines' marks stand
                    pass
    finally:
        proc.stdout.close()
        proc.wait()
    with errors:
        errors.seek(0)
        tail = errors.read().strip().splitlines()[-1:] or ['no output']
    if proc.returncode != 0 or len(marks) < 2:
        msg = (f'rig_process_cores: de_run exited {proc.returncode} '
               f'({len(marks)} of its 2 lines read): {tail[0]}')
        raise RunError(msg)
    (t0, c0, m0), (t1, c1, m1) = marks[0], marks[-1]
    return ProcessCores(total=(c1 - c0) / (t1 - t0), main=(m1 - m0) / (t1 - t0), wall=t1 - t0)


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


# A pure-Python busy loop, no I/O and no DDS: what n processes of it reach over one shows the
# machine's own ceiling for n processes (ideally min(n, cores); less on cores that share a
# physical core or a host).
BUSY_LOOP = 'import time; t = time.monotonic(); sum(range({n})); print(time.monotonic() - t)'


def busy_processes(n: int, loops: int) -> float:
    """Aggregate loop iterations per wall s of ``n`` busy-loop processes at once."""
    procs = [subprocess.Popen([sys.executable, '-c', BUSY_LOOP.format(n=loops)],
                              stdout=subprocess.PIPE, text=True) for _ in range(n)]
    starts, ends = [], []
    for proc in procs:
        out, _ = proc.communicate()
        ends.append(time.monotonic())
        starts.append(ends[-1] - float(out))
    return n * loops / (max(ends) - min(starts))


def rig_processes_span(nodes: tuple[NodeSpec, ...], duration: float, rigs: int,
                       scratch: Path, domain_check: float | None = None) -> float:
    """
    Wall s from the first bench release to the last rig's end of ``de_run --rigs RIGS
    --rig-processes`` (its last line), on ``ROS_DOMAIN_ID`` .. + RIGS - 1; ``domain_check``:
    its ``--domain-check`` (None: de_run's default), which the span does not include.
    """
    cmd = [*child_command(RunSpec(nodes=nodes, duration=duration), scratch),
           '--rigs', str(rigs), '--rig-processes']
    if domain_check is not None:
        cmd += ['--domain-check', repr(domain_check)]
    proc = subprocess.run(cmd, env=os.environ.copy(), capture_output=True, text=True,
                          check=False)
    found = re.search(r'rigs? x \S+ s sim in ([0-9.]+) s wall', proc.stdout)
    if proc.returncode != 0 or found is None:
        tail = (proc.stderr.strip() or proc.stdout.strip()).splitlines()[-1:] or ['no output']
        raise RunError(f'rig_processes: de_run --rigs {rigs} exited {proc.returncode}: '
                       f'{tail[0]}')
    return float(found.group(1))


def measure_rig_processes(session: BenchmarkSession) -> list[Row]:
    """
    Aggregate sim s per wall s of 4 rigs, each a ``de_run`` process of its own (own DDS
    domain: ``de_run --rigs 4 --rig-processes``), against one rig so placed.
    """
    duration = 10.0 if session.quick else 120.0
    loop = session.tube_loop()
    base = int(os.environ.get('ROS_DOMAIN_ID', '0') or 0)
    free = [d for d in range(1, 101) if d != base]  # the domains de_reproduce --jobs uses
    with tempfile.TemporaryDirectory(prefix='de_benchmark_rigs_') as tmp:
        spans = {}
        for n in (1, PROCESS_RIGS):
            session.log(f'rig_processes: de_run --rigs {n} --rig-processes, {duration:g} s sim '
                        'each ...')
            # --quick (a check that the rows work) listens 1 s for nodes on the domains
            spans[n] = rig_processes_span(loop, duration, n, Path(tmp),
                                          1.0 if session.quick else None)
            session.log(f'rig_processes: {n} rig(s): {n * duration / spans[n]:.3g} sim s '
                        'per wall s')
        cores = {}
        for label, nodes, sim in (('tube', loop, duration),
                                  ('stack', stack_nodes(20), 0.5 if session.quick else 5.0)):
            session.log(f'rig_process_cores: one {label} rig, {sim:g} s sim ...')
            env = {**os.environ, 'ROS_DOMAIN_ID': str(free[base % len(free)])}
            cores[label] = process_cores(nodes, sim, '/cores', Path(tmp), env)
            session.log(f'rig_process_cores: {label}: {cores[label].total:.3g} cores '
                        f'(main thread {cores[label].main:.3g})')
    loops = 5_000_000 if session.quick else 20_000_000
    session.log(f'cpu_processes: 1 and {PROCESS_RIGS} busy-loop processes ...')
    busy = {n: busy_processes(n, loops) for n in (1, PROCESS_RIGS)}
    one = duration / spans[1]
    every = PROCESS_RIGS * duration / spans[PROCESS_RIGS]
    nproc = os.cpu_count() or 1
    bound = min(PROCESS_RIGS, nproc / cores['tube'].total)
    rows = [row(f'rig_process_cores_{label}', c.total, 'cores (CPU s / wall s)', 1.0,
                'one core', high=nproc / AGGREGATE_TARGET,
                note=f'one {label} rig as a de_run process (not recorded), from the bench\'s '
                     f'release over {c.wall:.1f} s wall, /proc CPU times: main thread (the '
                     f'executor) {c.main:.3g}, other threads (DDS, executor) {c.others:.3g} '
                     f'cores; {PROCESS_RIGS} such rigs on {nproc} cores reach at most '
                     f'{min(PROCESS_RIGS, nproc / c.total):.3g} x one rig (target '
                     f'{AGGREGATE_TARGET:g} needs <= {nproc / AGGREGATE_TARGET:.3g} cores)')
            for label, c in cores.items()]
    rows.append(row(f'cpu_processes_{PROCESS_RIGS}', busy[PROCESS_RIGS], 'loops / wall s',
                    busy[1], '1 busy-loop process',
                    note=f'{PROCESS_RIGS} pure-Python busy loops (sum(range({loops:.0e}))) at '
                         f'once against one alone: the ceiling of {PROCESS_RIGS} processes on '
                         f'this machine, ideally {min(PROCESS_RIGS, nproc)} on {nproc} cores '
                         '(less when the cores share a physical core, or a busy host)'))
    rows.append(row(f'rig_processes_{PROCESS_RIGS}_bound', every / one, 'x one rig', bound,
                    f'bound min({PROCESS_RIGS}, {nproc} / tube rig cores)',
                    note='the aggregate of rig_processes_4 as a share of what the cores one '
                         'tube rig process uses allow on this machine'))
    return [row(f'rig_processes_{PROCESS_RIGS}', every, 'sim s / wall s', one,
                '1 rig, one de_run process', low=AGGREGATE_TARGET, on='ratio',
                note=f'de_run --rigs {PROCESS_RIGS} --rig-processes (tube Eq. 12 loop, not '
                     f'recorded, each rig a process in its own DDS domain), {duration:g} s sim '
                     f'each, on {os.cpu_count()} cores: {PROCESS_RIGS} x sim over the wall '
                     'span from the first bench release to the last end; baseline --rigs 1'),
            *rows]
