"""
Start-up: wall time from the start of a ``de_run`` process of a short rig to the first command
the bench receives (its own log line's wall stamp): the stack rig with numba's cache empty,
then filled by ``de_warm`` alone, and the tube rig, beside the smoke loop's start-up
(docs/BENCHMARK.md, "Start-up caches").
"""

from __future__ import annotations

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
from benchmarks.session import smoke_nodes
from benchmarks.session import STACK_FS
from de_bringup.graph.spec import NodeSpec
from de_bringup.graph.spec import RunError

TIMEOUT = 60.0  # s: a start-up longer than this fails the measurement
# rcutils' default console format, set for the child so that its stamps can be read here
CONSOLE_FORMAT = '[{severity}] [{time}] [{name}]: {message}'
# the bench's line when it accepts its first command (de_hw_sim.bench_node: the commander,
# the first node heard); {time} is the wall clock, as time.time() here
FIRST_COMMAND = re.compile(r'\[\w+\] \[(\d+(?:\.\d+)?)\] \[(?:[^\]]*\.)?bench\]: commander: ')


def first_command_after_start(nodes: tuple[NodeSpec, ...], duration: float, namespace: str,
                              env: dict, scratch: Path) -> float:
    """
    Wall s from the start of a ``de_run`` process of ``nodes`` to the first command its bench
    received; ``duration``: sim s of the run.

    :raises RunError: the run failed, timed out, or its bench never took a command.
    """
    cmd = de_run_command(nodes, duration, namespace, scratch)
    env = {**env, 'RCUTILS_CONSOLE_OUTPUT_FORMAT': CONSOLE_FORMAT}
    t0 = time.time()
    try:
        proc = subprocess.run(cmd, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                              text=True, timeout=TIMEOUT)
    except subprocess.TimeoutExpired:
        msg = f'start-up run of {namespace} took longer than {TIMEOUT:g} s'
        raise RunError(msg) from None
    lines = proc.stdout.splitlines()
    stamps = [float(m.group(1)) for m in map(FIRST_COMMAND.match, lines) if m]
    if proc.returncode != 0 or not stamps:
        tail = lines[-1:] or ['no output']
        msg = (f'start-up run of {namespace} (exit {proc.returncode}, '
               f'{"a" if stamps else "no"} first command logged by its bench): {tail[0]}')
        raise RunError(msg)
    return stamps[0] - t0


def measure_startup(session: BenchmarkSession) -> list[Row]:
    """Process start -> first command at the bench: stack rig cold and warm, tube rig, smoke."""
    tag = os.getpid()
    with tempfile.TemporaryDirectory(prefix='de_benchmark_startup_') as tmp:
        scratch = Path(tmp)
        cold = {**os.environ, 'NUMBA_CACHE_DIR': str(scratch / 'numba_cache_cold')}
        warm = {**os.environ, 'NUMBA_CACHE_DIR': str(scratch / 'numba_cache_warm')}
        session.log('startup: de_warm fills a fresh numba cache (as ./de bootstrap does) ...')
        subprocess.run([sys.executable, '-m', 'de_bringup.tools.de_warm', '--quiet'],
                       env=warm, check=True, timeout=TIMEOUT)
        times = {}
        for name, nodes, duration, env in (
                ('smoke', smoke_nodes(STACK_FS, 20), 0.05, cold),
                ('ekf_cold', stack_nodes(20), 0.05, cold),
                ('ekf_warm', stack_nodes(20), 0.05, warm),
                ('fft_cold', session.tube_loop(), 1.0, cold),
                ('fft', session.tube_loop(), 1.0, warm)):
            session.log(f'startup_{name}: de_run in a new process ...')
            times[name] = first_command_after_start(nodes, duration, f'/startup_{name}_{tag}',
                                                    env, scratch)
            session.log(f'startup_{name}: first command {times[name]:.2f} s after the start')
    rig = 'de_run bench ekf_estimator smc_controller setpoint_waveform (20 kHz, 1 ms blocks)'
    base = 'smoke loop (bench + constant_command)'
    return [
        row('startup_ekf_estimator_cold', times['ekf_cold'], 's', times['smoke'], base,
            note=f'{rig}, numba cache and rest-state memo empty (a fresh NUMBA_CACHE_DIR): '
                 'process start -> the first command the bench receives; the process '
                 'compiles the kernels (no target: ./de bootstrap compiles them with de_warm, '
                 'so a run meets this only with the cache deleted)'),
        row('startup_ekf_estimator_warm', times['ekf_warm'], 's', times['smoke'], base,
            high=2.0, note='the same on a cache filled by de_warm alone (as ./de bootstrap '
                           'does): the kernels and the rest state read from disk'),
        row('startup_fft_estimator', times['fft'], 's', times['smoke'], base, high=2.0,
            note='de_run bench fft_estimator pi_controller setpoint_waveform (tube Eq. 12 '
                 'loop, 1024 Hz, 32-sample blocks), the tube kernel read from a cache filled '
                 'by de_warm'),
        row('startup_fft_estimator_cold', times['fft_cold'], 's', times['smoke'], base,
            note='the same, the tube kernel compiled by the process itself (no target, as '
                 'startup_ekf_estimator_cold)'),
    ]
