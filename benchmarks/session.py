"""
What every measurement of a benchmark run shares: options, progress, the calibration, graph
runs (profiled on request), temporary bags, the smoke loop the real-time factors are
measured against, and a graph as a ``de_run`` command line.
"""

from __future__ import annotations

import cProfile
import io
import math
from pathlib import Path
import pstats
import tempfile
import time
from typing import Callable

from de_bringup.graph.rig_processes import child_command
from de_bringup.graph.parameters import load_params_file
from de_bringup.graph.spec import NodeSpec
from de_bringup.graph.runner import run
from de_bringup.graph.spec import RunError
from de_bringup.graph.spec import RunResult
from de_bringup.graph.spec import RunSpec

TUBE_FS, TUBE_BLOCK = 1024.0, 32  # Hz, samples: the tube loop
STACK_FS = 20000.0  # Hz: the stack loop


class BenchmarkSession:
    """
    What the measurements of one benchmark run share: options, progress lines, the calibration
    (fitted once unless ``calibration`` gives one), graph runs (cProfile into ``profile_dir``)
    and their temporary bags; ``quick``: short runs.
    """

    def __init__(self, quick: bool, calibration: Path | None, profile_dir: Path | None,
                 log: Callable[[str], None]) -> None:
        self.quick = quick
        self.log = log
        self.profile_dir = profile_dir
        self._calibration = calibration
        self._tmp = tempfile.TemporaryDirectory(prefix='de_benchmark_')
        self._bags = 0

    def close(self) -> None:
        self._tmp.cleanup()

    def bag(self, label: str) -> Path:
        self._bags += 1
        return Path(self._tmp.name) / f'{self._bags:02d}_{label}'

    def calibration(self) -> Path:
        """The sensing-model file: ``--calibration`` or a tube_calibration run (once)."""
        if self._calibration is None:
            from de_bringup.scenarios.run import get_scenario
            from de_bringup.scenarios.run import run_scenario

            bag = self.bag('tube_calibration')
            self.log('calibration: running tube_calibration (80 s sim) for the sensing model')
            t0 = time.monotonic()
            run_scenario(get_scenario('tube_calibration'), bag=bag, log=lambda _: None)
            self.log(f'calibration: done in {time.monotonic() - t0:.1f} s wall')
            self._calibration = bag / 'calibration.yaml'
        if not self._calibration.is_file():
            raise RunError(f'calibration file {self._calibration} does not exist')
        return self._calibration

    def tube_loop(self) -> tuple[NodeSpec, ...]:
        """The tube Eq. 12 closed loop with the calibrated estimator."""
        from de_bringup.scenarios.tube import closed_loop_nodes

        cal = load_params_file(self.calibration(), 'fft_estimator')
        return tuple(NodeSpec(n.executable, {**n.parameters, **cal})
                     if n.executable == 'fft_estimator' else n
                     for n in closed_loop_nodes({'shape': 'multisine'}, 'estimate'))

    def run(self, label: str, spec: RunSpec) -> RunResult:
        """Run a graph (under cProfile with ``--profile``, one process only); log a line."""
        mode = 'one process per node' if spec.separate_processes else 'one process'
        self.log(f'{label}: {spec.duration:g} s sim, {mode} ...')
        t0 = time.monotonic()
        if self.profile_dir is not None and not spec.separate_processes:
            result, _ = self.profiled(label, lambda: run(spec, log=lambda _: None))
        else:
            result = run(spec, log=lambda _: None)
        if result.interrupted:
            raise RunError(f'{label}: interrupted')
        if spec.bag is not None:  # a foreign /clock on the domain would end a run early
            bench = next(n for n in spec.nodes if n.executable == 'bench').parameters
            blocks = math.ceil(spec.duration * bench['sample_rate'] / bench['block_size']
                               - 1e-9)
            if result.counts.get('/clock') != blocks:
                msg = (f'{label}: {result.counts.get("/clock")} /clock messages recorded, '
                       f'{blocks} expected (another run on ROS_DOMAIN_ID?)')
                raise RunError(msg)
        self.log(f'{label}: real-time factor {result.real_time_factor:.3g} '
                 f'({time.monotonic() - t0:.1f} s wall with start-up)')
        return result

    def profiled(self, label: str, fn: Callable[[], object]) -> tuple[object, pstats.Stats]:
        """Call ``fn`` under cProfile; with ``--profile``, write and summarise the stats."""
        profiler = cProfile.Profile()
        profiler.enable()
        try:
            result = fn()
        finally:
            profiler.disable()
        stats = pstats.Stats(profiler)
        if self.profile_dir is not None:
            self.profile_dir.mkdir(parents=True, exist_ok=True)
            path = self.profile_dir / f'{label}.prof'
            stats.dump_stats(path)
            text = io.StringIO()
            pstats.Stats(profiler, stream=text).sort_stats('tottime').print_stats(10)
            self.log(f'{label}: profile {path}; hottest by own time:\n'
                     + '\n'.join(line for line in text.getvalue().splitlines()[-16:] if line))
        return result, stats


def smoke_nodes(sample_rate: float, block_size: int) -> tuple[NodeSpec, ...]:
    """The baseline loop: the bench's series-RC load under a constant 100 V command."""
    bench = {'transducer': 'rc', 'power_stage': 'ideal', 'sample_rate': sample_rate,
             'block_size': block_size, 'rc_resistance': 10.0e6, 'rc_capacitance': 100.0e-9,
             'lockstep_timeout': 5.0}
    return (NodeSpec('bench', bench), NodeSpec('constant_command', {'voltage': 100.0}))


def de_run_command(nodes: tuple[NodeSpec, ...], duration: float, namespace: str,
                   scratch: Path) -> list[str]:
    """
    The ``de_run`` command line (the installed executable, as ``./de run`` starts it) of
    ``nodes`` in one process in ``namespace``; each node's parameters go to a file in ``scratch``.
    """
    return child_command(RunSpec(nodes=nodes, duration=duration, namespace=namespace), scratch)
