"""
Start-up: wall time from the start of a ``de_run`` process (a short rig, all its nodes in
that process) to the first command that reaches the bench, heard by a subscriber in this
process: the stack rig (``ekf_estimator``, numba cache empty, then warm) and the tube rig
(``fft_estimator``), beside the smoke loop's start-up.
"""

from __future__ import annotations

import os
from pathlib import Path
import subprocess
import tempfile
import time

from de_bringup.benchmark.graph_rtf import stack_nodes
from de_bringup.benchmark.report import row
from de_bringup.benchmark.report import Row
from de_bringup.benchmark.session import BenchmarkSession
from de_bringup.benchmark.session import de_run_command
from de_bringup.benchmark.session import smoke_nodes
from de_bringup.benchmark.session import STACK_FS
from de_bringup.graph.runner import NodeSpec
from de_bringup.graph.runner import RunError

TIMEOUT = 60.0  # s: a start-up longer than this fails the measurement


def first_command_after_start(nodes: tuple[NodeSpec, ...], duration: float, namespace: str,
                              env: dict, scratch: Path) -> float:
    """
    Start ``de_run`` of ``nodes`` in ``namespace`` and return the wall seconds from its
    process start to the first ``command`` heard here (the bench hears it alike).

    :param duration: sim time of the run, s (long enough for a few blocks).
    :param env: the child's environment.
    :param scratch: where the parameter files go.
    """
    import rclpy
    from rclpy.context import Context
    from rclpy.signals import SignalHandlerOptions

    from de_interfaces.msg import ActuatorCommand
    from de_node_common.node_main import make_executor
    from de_node_common.qos import DATA_QOS

    cmd = de_run_command(nodes, duration, namespace, scratch)
    context = Context()
    rclpy.init(context=context, signal_handler_options=SignalHandlerOptions.NO)
    executor = make_executor(context)
    node = rclpy.create_node('startup_probe', context=context, namespace=namespace)
    heard: list[float] = []
    node.create_subscription(ActuatorCommand, 'command',
                             lambda _: heard.append(time.monotonic()), DATA_QOS)
    executor.add_node(node)
    proc = None
    try:
        executor.spin_once(timeout_sec=0.05)
        t0 = time.monotonic()
        proc = subprocess.Popen(cmd, env=env, stdout=subprocess.DEVNULL,
                                stderr=subprocess.PIPE, text=True)
        while not heard and time.monotonic() - t0 < TIMEOUT and proc.poll() is None:
            executor.spin_once(timeout_sec=0.01)
        _, err = proc.communicate(timeout=TIMEOUT)
        if proc.returncode != 0 or not heard:
            tail = (err or '').strip().splitlines()[-1:] or ['no output']
            raise RunError(f'start-up run of {namespace} (exit {proc.returncode}, '
                           f'{len(heard)} commands heard): {tail[0]}')
        return heard[0] - t0
    finally:
        if proc is not None and proc.poll() is None:
            proc.kill()
            proc.wait()
        executor.remove_node(node)
        node.destroy_node()
        executor.shutdown()
        rclpy.try_shutdown(context=context)


def measure_startup(session: BenchmarkSession) -> list[Row]:
    """Process start -> first command at the bench: stack rig cold and warm, tube rig, smoke."""
    tag = os.getpid()
    with tempfile.TemporaryDirectory(prefix='de_benchmark_startup_') as tmp:
        scratch = Path(tmp)
        # numba's on-disk cache in a fresh directory: the first run compiles, the next loads
        env = {**os.environ, 'NUMBA_CACHE_DIR': str(scratch / 'numba_cache')}
        times = {}
        for name, nodes, duration in (
                ('smoke', smoke_nodes(STACK_FS, 20), 0.05),
                ('ekf_cold', stack_nodes(20), 0.05),
                ('ekf_warm', stack_nodes(20), 0.05),
                ('fft', session.tube_loop(), 1.0)):
            session.log(f'startup_{name}: de_run in a new process ...')
            times[name] = first_command_after_start(nodes, duration, f'/startup_{name}_{tag}',
                                                    env, scratch)
            session.log(f'startup_{name}: first command {times[name]:.2f} s after the start')
    rig = 'de_run bench ekf_estimator smc_controller setpoint_waveform (20 kHz, 1 ms blocks)'
    base = 'smoke loop (bench + constant_command)'
    return [
        row('startup_ekf_estimator_cold', times['ekf_cold'], 's', times['smoke'], base,
            high=2.0, note=f'{rig}, numba cache empty (a fresh NUMBA_CACHE_DIR): process '
                           'start -> the first command the bench receives'),
        row('startup_ekf_estimator_warm', times['ekf_warm'], 's', times['smoke'], base,
            high=2.0, note='the same, again: the kernel loaded from the cache on disk'),
        row('startup_fft_estimator', times['fft'], 's', times['smoke'], base, high=2.0,
            note='de_run bench fft_estimator pi_controller setpoint_waveform (tube Eq. 12 '
                 'loop, 1024 Hz, 32-sample blocks)'),
    ]
