"""
A run's nodes as child processes, one per node (``--separate-processes``), that die with the runner.

Each child is started with the Linux parent-death signal set to SIGTERM
(``prctl(PR_SET_PDEATHSIG)``, kept across the exec): a SIGKILLed runner leaves no node behind.
"""

from __future__ import annotations

import ctypes
import os
from pathlib import Path
import signal
import subprocess
import sys
import tempfile
import time
from typing import Callable

import yaml

from de_bringup.graph.parameters import node_parameters
from de_bringup.graph.spec import NODE_REGISTRY
from de_bringup.graph.spec import RunError
from de_bringup.graph.spec import RunSpec


# prctl(2) option: the signal a process gets when the thread that started it dies.
PR_SET_PDEATHSIG = 1


def parent_death_preexec() -> Callable[[], None] | None:
    """A ``preexec_fn``: SIGTERM to the child when the runner dies (None without prctl)."""
    if not sys.platform.startswith('linux'):
        return None
    try:
        prctl = ctypes.CDLL(None, use_errno=True).prctl
    except (OSError, AttributeError):
        return None
    parent = os.getpid()
    sigterm = int(signal.SIGTERM)

    def preexec() -> None:
        prctl(PR_SET_PDEATHSIG, sigterm, 0, 0, 0)
        if os.getppid() != parent:  # the runner is gone already: nobody would signal
            os._exit(1)

    return preexec


class Children:
    """One process per node: start from the installed executables, stop with SIGINT."""

    def __init__(self, spec: RunSpec, log: Callable[[str], None]) -> None:
        from ament_index_python.packages import get_package_prefix

        self._procs: list[tuple[str, subprocess.Popen]] = []
        self._tmp = tempfile.TemporaryDirectory(prefix='de_run_')
        die_with_parent = parent_death_preexec()
        for i, node in enumerate(spec.nodes):
            package = NODE_REGISTRY[node.executable][0]
            exe = Path(get_package_prefix(package)) / 'lib' / package / node.executable
            params_file = Path(self._tmp.name) / f'{i}_{node.executable}.yaml'
            params_file.write_text(yaml.safe_dump(
                {'/**': {'ros__parameters': node_parameters(spec, node)}}))
            for rig in spec.rig_namespaces():
                cmd = [str(exe), '--ros-args', '--params-file', str(params_file)]
                if rig:
                    cmd += ['-r', f'__ns:={rig}']
                if spec.rigs:
                    cmd += ['-r', f'/clock:={spec.clock_topic(rig)}']
                # The whole environment goes to the child: the ROS wheels re-exec with
                # LD_LIBRARY_PATH and fail in a child that inherits only part of it.
                self._procs.append((node.executable, subprocess.Popen(
                    cmd, env=os.environ.copy(), preexec_fn=die_with_parent)))
                log(f'started {rig}/{node.executable} (pid {self._procs[-1][1].pid})'
                    if spec.rigs else
                    f'started {node.executable} (pid {self._procs[-1][1].pid})')

    def check(self) -> None:
        for name, proc in self._procs:
            code = proc.poll()
            if code is not None:
                msg = f'{name} exited with status {code} before the run ended'
                raise RunError(msg)

    def stop(self) -> None:
        for _, proc in self._procs:
            if proc.poll() is None:
                proc.send_signal(signal.SIGINT)
        deadline = time.monotonic() + 5.0
        for _, proc in self._procs:
            try:
                proc.wait(timeout=max(0.1, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()
        self._tmp.cleanup()

