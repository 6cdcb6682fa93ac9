"""
``de_benchmark``: how fast the graph and its cores run, each number beside a same-run baseline.

Machines are noisy (and shared), so every number is reported with a baseline measured in the
same run of this tool, and as their ratio; targets are those of issue 5. Measurements
(``--only`` takes these names):

``tube_rtf``
    Real-time factor (sim s / wall s) of the tube closed loop of the Eq. 12 scenario (bench
    tube/hva, ``fft_estimator`` with the calibrated cubic model, ``pi_controller`` on the
    estimate, ``setpoint_waveform`` multi-sine, and the recorder writing MCAP: what a scenario
    runs) in lockstep, in one process and in one process per node. Target >= 30. Baseline: the
    smoke loop (bench rc/ideal + ``constant_command``, recorded) at the same block rate, in
    the same mode. The calibration is fitted once at the start (the ``tube_calibration``
    scenario) unless ``--calibration FILE`` gives one.
``stack_rtf``
    Real-time factor of the stack closed loop (bench stack/flyback at 20 kHz, free stack,
    ``ekf_estimator``, ``smc_controller`` 3PC adaptive, ``setpoint_waveform`` with the
    Fig. 8 energy steps; no recording), 1 ms (20-sample) blocks (target >= 1, the paper's DSP)
    and 1-sample blocks. Baseline: the smoke loop at the same 20 kHz and block size.
``cores``
    Throughput outside ROS, samples per wall second, best of three repetitions, as a ratio
    over the input rate it has to keep up with (the baseline): the windowed FFT estimator
    (node settings; 1024 Hz; target >= 1000), the EKF, lean and filterpy (20 kHz; target
    >= 10), and the tube and stack bench models (1024 Hz, 32-sample blocks; 20 kHz, 20- and
    1-sample blocks). The input streams are simulated first by the bench models themselves.
``realtime``
    The tube loop with the bench in real time (``lockstep: false``, waveform on the system
    clock), in one process, for 60 s (``--quick``: 5 s): latency from the bench's publish of a
    block to the arrival at the bench of the command that answers it (median and p99), and
    missed deadlines (blocks whose command arrived after the next block started, or never).
    The bench's optional ``BlockTiming`` diagnostic (``bench_node.py``) records the times.
    Baseline: the smoke loop in real time, same length.
``recorder``
    The tube loop in one process at full lockstep rate with the recorder: every ``publish`` of
    the run is counted at the publisher (a counting wrapper around rclpy's
    ``Publisher.publish``, installed for this run only) and compared with what the recorder
    wrote, per recorded topic (target: none lost). Its CPU share: the process CPU time
    (``time.process_time``, all threads) per sim second of the same run without the recorder
    against with it, ``1 - without / with``; and, from a shorter run under cProfile, the
    recorder's callbacks' cumulative time over the whole run's.
``scale``
    The tube loop (without recording) with 1, 2, 4 and 8 rigs in namespaces ``/act1`` ..
    in one process and one graph (``RunSpec.rigs``; each rig's ``/clock`` remapped to
    ``<rig>/clock``, see ``run_graph``'s docstring for why): the slowest rig's real-time
    factor against one rig's, and the aggregate (N x real-time factor).

Every run gets its own temporary bag directory (removed at the end) and the DDS domain of
the environment (set ``ROS_DOMAIN_ID`` to keep others' runs out). ``--profile DIR`` writes a
cProfile file per in-process run and prints its ten hottest functions.

Exit status: 0 when the measurements ran (whether or not targets are met: the table says),
1 when a run failed, 2 on bad arguments.
"""

from __future__ import annotations

import argparse
import collections
import contextlib
import cProfile
import dataclasses
import datetime
import importlib
import io
import json
import math
import os
from pathlib import Path
import platform
import pstats
import sys
import tempfile
import time
from typing import Callable

import numpy as np

from de_bringup.graph.runner import load_params_file
from de_bringup.graph.runner import NODE_REGISTRY
from de_bringup.graph.runner import NodeSpec
from de_bringup.graph.runner import run
from de_bringup.graph.runner import RunError
from de_bringup.graph.runner import RunResult
from de_bringup.graph.runner import RunSpec

TUBE_FS, TUBE_BLOCK = 1024.0, 32
STACK_FS = 20000.0
SCALE_RIGS = (1, 2, 4, 8)


@dataclasses.dataclass
class Row:
    """
    One line of the table.

    :param name: what was measured (stable, for tools).
    :param value: the measurement.
    :param unit: its unit.
    :param baseline: the same-run baseline.
    :param baseline_name: what the baseline is.
    :param ratio: value / baseline (None where it means nothing, e.g. 0 / 0).
    :param target: the issue's target, as text ('' for none).
    :param ok: whether the target is met (None without a target).
    :param note: anything the reader needs beside the numbers.
    """

    name: str
    value: float
    unit: str
    baseline: float
    baseline_name: str
    ratio: float | None
    target: str = ''
    ok: bool | None = None
    note: str = ''


def _ratio(value: float, baseline: float) -> float | None:
    if baseline == 0.0 or not (math.isfinite(value) and math.isfinite(baseline)):
        return None
    return value / baseline


def _row(name: str, value: float, unit: str, baseline: float, baseline_name: str, *,
         low: float | None = None, on: str = 'value', high: float | None = None,
         note: str = '') -> Row:
    """A row; ``low``/``high`` bound ``on`` (``value`` or ``ratio``) for the target check."""
    ratio = _ratio(value, baseline)
    target, ok = '', None
    subject = value if on == 'value' else ratio
    label = '' if on == 'value' else 'ratio '
    if low is not None:
        target = f'{label}>= {low:g}'
        ok = subject is not None and subject >= low
    if high is not None:
        target = f'{label}<= {high:g}'
        ok = subject is not None and subject <= high
    return Row(name, float(value), unit, float(baseline), baseline_name, ratio, target, ok,
               note)


class Bench:
    """
    What the measurements share: options, logging, the calibration, profiling, temp bags.

    :param quick: short runs (for a test).
    :param calibration: a sensing-model parameter file, or None to fit one when first needed.
    :param profile_dir: where cProfile files go, or None.
    :param log: progress output.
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
        """The Eq. 12 closed loop with the calibrated estimator."""
        from de_bringup.scenarios.tube import _closed_loop_nodes

        cal = load_params_file(self.calibration(), 'fft_estimator')
        return tuple(NodeSpec(n.executable, {**n.parameters, **cal})
                     if n.executable == 'fft_estimator' else n
                     for n in _closed_loop_nodes({'shape': 'multisine'}, 'estimate'))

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


# -- 1. tube real-time factor -----------------------------------------------------------------

def _smoke_nodes(sample_rate: float, block_size: int) -> tuple[NodeSpec, ...]:
    bench = {'transducer': 'rc', 'power_stage': 'ideal', 'sample_rate': sample_rate,
             'block_size': block_size, 'rc_resistance': 10.0e6, 'rc_capacitance': 100.0e-9,
             'lockstep_timeout': 5.0}
    return (NodeSpec('bench', bench), NodeSpec('constant_command', {'voltage': 100.0}))


def measure_tube_rtf(b: Bench) -> list[Row]:
    duration = 5.0 if b.quick else 60.0
    loop = b.tube_loop()
    # Not reported: the first tube loop of a process ran ~25 % slower than the same loop
    # later in the same process (24 vs 32, twice), which is not the steady state measured.
    b.run('tube_warm_up', RunSpec(nodes=loop, duration=min(duration, 10.0)))
    rows = []
    for separate, tag in ((False, 'one_process'), (True, 'separate_processes')):
        smoke = b.run(f'smoke_{tag}', RunSpec(
            nodes=_smoke_nodes(TUBE_FS, TUBE_BLOCK), duration=duration,
            bag=b.bag(f'smoke_{tag}'), separate_processes=separate))
        tube = b.run(f'tube_{tag}', RunSpec(nodes=loop, duration=duration,
                                            bag=b.bag(f'tube_{tag}'),
                                            separate_processes=separate))
        rows.append(_row(f'tube_rtf_{tag}', tube.real_time_factor, 'x real time',
                         smoke.real_time_factor, f'smoke loop, {tag.replace("_", " ")}',
                         low=30.0, note=f'{duration:g} s sim, recorded'))
    return rows


# -- 2. stack real-time factor ----------------------------------------------------------------

def _stack_nodes(block_size: int) -> tuple[NodeSpec, ...]:
    period = block_size / STACK_FS
    bench = {'transducer': 'stack', 'power_stage': 'flyback', 'sample_rate': STACK_FS,
             'block_size': block_size, 'seed': 0, 'lockstep_timeout': 5.0}
    steps = {'quantity': 4, 'shape': 'steps', 'step_times': [0.0, 0.02, 0.04],
             'step_values': [6.75e-3, 18.75e-3, 12.0e-3], 'initial': 6.75e-3,
             'period': period, 'lead': max(4, 20 // block_size) * period}
    smc = {'law': 'three_point', 'adaptive': True, 'peak_current': 8.0,
           'peak_current_min': 4.0}
    return (NodeSpec('bench', bench), NodeSpec('setpoint_waveform', steps),
            NodeSpec('ekf_estimator', {}), NodeSpec('smc_controller', smc))


def measure_stack_rtf(b: Bench) -> list[Row]:
    rows = []
    for block, duration, tag, low in ((20, 0.05 if b.quick else 0.5, '1ms_blocks', 1.0),
                                      (1, 0.005 if b.quick else 0.05, '1_sample_blocks', None)):
        smoke = b.run(f'smoke_20kHz_{tag}', RunSpec(
            nodes=_smoke_nodes(STACK_FS, block), duration=duration))
        stack = b.run(f'stack_{tag}', RunSpec(nodes=_stack_nodes(block), duration=duration))
        rows.append(_row(f'stack_rtf_{tag}', stack.real_time_factor, 'x real time',
                         smoke.real_time_factor, f'smoke loop, 20 kHz, {block}-sample blocks',
                         low=low, note=f'{duration:g} s sim, one process, not recorded'))
    return rows


# -- 3. core throughput -----------------------------------------------------------------------

def _best_rate(samples: int, fn: Callable[[], None], repeats: int = 3) -> float:
    """Samples per second of the fastest of ``repeats`` calls of ``fn``."""
    best = math.inf
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return samples / best


def _simulate(model, command, block: int, blocks: int) -> list:
    return [model.simulate_block(command, block, 0.0) for _ in range(blocks)]


def measure_cores(b: Bench) -> list[Row]:
    from de_hw_sim.bench_model import Command
    from de_hw_sim.models import make_bench_model
    from de_hw_sim.models import ModelOptions
    from de_self_sensing.ekf import make_ekf
    from de_self_sensing.fft_estimator import FftEstimatorConfig
    from de_self_sensing.fft_estimator import FftImpedanceEstimator

    rows = []
    scale = 0.1 if b.quick else 1.0
    # Tube: a 0.05 Hz 0-2 kV sine, one command per 32-sample block, as in the calibration.
    tube_blocks = max(8, int(20.0 * scale * TUBE_FS / TUBE_BLOCK))

    def tube_model():
        return make_bench_model('tube', 'hva', sample_rate=TUBE_FS, seed=0,
                                options=ModelOptions())

    def tube_run() -> list:
        model = tube_model()
        out = []
        for k in range(tube_blocks):
            v = 1000.0 - 1000.0 * math.cos(2 * math.pi * 0.05 * k * TUBE_BLOCK / TUBE_FS)
            out.append(model.simulate_block(Command(voltage=v), TUBE_BLOCK, 0.0))
        return out

    b.log(f'cores: tube bench model, {tube_blocks} blocks of {TUBE_BLOCK} ...')
    tube_out = tube_run()
    rate = _best_rate(tube_blocks * TUBE_BLOCK, tube_run)
    rows.append(_row('tube_bench_model_throughput', rate, 'samples/s', TUBE_FS,
                     'input rate 1024 Hz', note='32-sample blocks, 0.05 Hz 0-2 kV sine'))

    def fft_run() -> None:
        est = FftImpedanceEstimator(FftEstimatorConfig(block_steps=True))
        for k, out in enumerate(tube_out):
            est.update(out.voltage, out.current, k * TUBE_BLOCK)

    b.log('cores: FFT estimator ...')
    rate = _best_rate(tube_blocks * TUBE_BLOCK, fft_run)
    rows.append(_row('fft_estimator_throughput', rate, 'samples/s', TUBE_FS,
                     'input rate 1024 Hz', low=1000.0, on='ratio',
                     note='windowed fit, 64/32, block steps (the node settings), fed the '
                          "lockstep's 32-sample blocks: one window per call"))
    v32 = np.concatenate([o.voltage for o in tube_out])
    i32 = np.concatenate([o.current for o in tube_out])

    def fft_batched() -> None:
        est = FftImpedanceEstimator(FftEstimatorConfig(block_steps=True))
        for k in range(0, v32.size, 1024):
            est.update(v32[k:k + 1024], i32[k:k + 1024], k)

    rate = _best_rate(v32.size, fft_batched)
    rows.append(_row('fft_estimator_throughput_batched', rate, 'samples/s', TUBE_FS,
                     'input rate 1024 Hz', low=1000.0, on='ratio',
                     note='the same samples in 1024-sample blocks: 32 windows per call, '
                          'batched (one step per block start only)'))

    # Stack: the converter's hysteresis control charging to 2 kV and holding (EKF observable).
    stack_samples = max(400, int(0.2 * scale * STACK_FS))
    for block in (20, 1):
        def stack_run(block=block) -> list:
            model = make_bench_model('stack', 'flyback', sample_rate=STACK_FS, seed=0,
                                     options=ModelOptions())
            return _simulate(model, Command(voltage=2000.0), block, stack_samples // block)

        b.log(f'cores: stack bench model, {block}-sample blocks ...')
        stack_out = stack_run()
        rate = _best_rate(stack_samples, stack_run, repeats=1 if block == 1 else 3)
        rows.append(_row(f'stack_bench_model_throughput_{block}', rate, 'samples/s', STACK_FS,
                         'input rate 20 kHz', note=f'{block}-sample blocks, VOLTAGE 2 kV'))
    v20 = np.concatenate([o.voltage for o in stack_out])
    i20 = np.concatenate([o.current for o in stack_out])
    from de_self_sensing.ekf import compiled_available
    # the compiled kernel carries the speed target; lean (its fallback) and filterpy (the
    # readable reference) are shown against the same baseline, without one
    implementations = [('lean', stack_samples, None), ('filterpy', stack_samples // 4, None)]
    if compiled_available():  # numba: the target of the compiled kernel is 50 x
        implementations.insert(0, ('compiled', stack_samples, 50.0))
    else:
        b.log('cores: numba is not installed: no compiled EKF row')
    for impl, samples, target in implementations:
        def ekf_run(impl=impl, samples=samples) -> None:
            ekf = make_ekf(implementation=impl)
            for k in range(0, samples, 20):
                ekf.step_block(v20[k:k + 20], i20[k:k + 20])

        b.log(f'cores: EKF {impl} ...')
        rate = _best_rate(samples, ekf_run)
        rows.append(_row(f'ekf_{impl}_throughput', rate, 'samples/s', STACK_FS,
                         'input rate 20 kHz', low=target, on='ratio',
                         note='20-sample blocks, charging to 2 kV and holding'
                         + ('; numba, compiled once and cached on disk' if impl == 'compiled'
                            else '')))
    return rows


# -- 4. real-time mode ------------------------------------------------------------------------

def _node_class(executable: str) -> type:
    module, cls = NODE_REGISTRY[executable][1].split(':')
    return getattr(importlib.import_module(module), cls)


def realtime_loop(nodes: tuple[NodeSpec, ...], duration: float, namespace: str,
                  settle: float = 0.5) -> dict:
    """
    Run ``nodes`` in one process with the bench in real time; return its block timing.

    :param nodes: the graph; the bench's ``lockstep``, ``duration`` and ``hold_start`` are
        set here, and a ``setpoint_waveform`` is put on the system clock.
    :param duration: sim (= wall) time, s.
    :param namespace: namespace of every node.
    :param settle: wall time for discovery before the bench is released, s.
    :returns: ``latencies`` (s, one per answered block), ``missed``, ``blocks``.
    """
    import rclpy
    from rclpy.context import Context
    from rclpy.parameter import Parameter
    from rclpy.signals import SignalHandlerOptions

    from de_hw_sim.bench_node import BlockTiming
    from de_node_common.node_main import make_executor

    context = Context()
    rclpy.init(context=context, signal_handler_options=SignalHandlerOptions.NO)
    executor = make_executor(context)
    built = []
    try:
        for spec in nodes:
            params = dict(spec.parameters)
            if spec.executable == 'bench':
                params.update(lockstep=False, duration=float(duration), hold_start=True)
            if spec.executable == 'setpoint_waveform':
                params['clock'] = 'system'
            built.append(_node_class(spec.executable)(
                parameter_overrides=[Parameter(k, value=v) for k, v in params.items()],
                context=context, namespace=namespace))
        bench = next(n for n, s in zip(built, nodes) if s.executable == 'bench')
        bench.timing = timing = BlockTiming()
        for node in built:
            executor.add_node(node)
        deadline = time.monotonic() + 20.0
        while not (bench._pub_voltage.get_subscription_count() > 0
                   and bench._sub_command.get_publisher_count() > 0):
            executor.spin_once(timeout_sec=0.02)
            if time.monotonic() > deadline:
                raise RunError('real-time graph did not connect within 20 s')
        end_settle = time.monotonic() + settle
        while time.monotonic() < end_settle:
            executor.spin_once(timeout_sec=0.02)
        bench.set_parameters([Parameter('hold_start', value=False)])
        deadline = time.monotonic() + duration * 3 + 30.0
        while not bench.finished:
            executor.spin_once(timeout_sec=0.05)
            if time.monotonic() > deadline:
                raise RunError('real-time run did not finish')
        drain = time.monotonic() + 0.3
        while time.monotonic() < drain:
            executor.spin_once(timeout_sec=0.02)
    finally:
        for node in reversed(built):
            executor.remove_node(node)
            node.destroy_node()
        executor.shutdown()
        rclpy.try_shutdown(context=context)
    lasts = sorted(timing.published)
    block = lasts[1] - lasts[0] if len(lasts) > 1 else 1  # samples
    latencies, missed, missed_blocks = [], 0, []
    for last in lasts:
        answered = timing.answered.get(last)
        # the next block's start; after the last block, one block period after its own
        next_start = timing.started.get(last + block,
                                        timing.started[last] + block / bench_rate(nodes))
        if answered is None or answered > next_start:
            missed += 1
            missed_blocks.append(last // block)
        if answered is not None:
            latencies.append(answered - timing.published[last])
    return {'latencies': np.asarray(latencies), 'missed': missed, 'blocks': len(lasts),
            'missed_blocks': missed_blocks}


def bench_rate(nodes: tuple[NodeSpec, ...]) -> float:
    """The bench's sample rate in ``nodes``, Hz."""
    bench = next(n for n in nodes if n.executable == 'bench')
    return float(bench.parameters.get('sample_rate', 1024.0))


def measure_realtime(b: Bench) -> list[Row]:
    duration = 5.0 if b.quick else 60.0
    stats = {}
    for tag, nodes in (('smoke', _smoke_nodes(TUBE_FS, TUBE_BLOCK)), ('tube', b.tube_loop())):
        b.log(f'realtime_{tag}: {duration:g} s in real time, one process ...')
        stats[tag] = realtime_loop(nodes, duration, f'/rt_{tag}_{os.getpid()}')
        lat = stats[tag]['latencies']
        b.log(f'realtime_{tag}: {stats[tag]["blocks"]} blocks, median latency '
              f'{np.median(lat) * 1e3:.3g} ms, {stats[tag]["missed"]} missed')
    rows = []
    for stat, q in (('median', 50.0), ('p99', 99.0)):
        value, base = (float(np.percentile(stats[t]['latencies'], q)) * 1e3
                       for t in ('tube', 'smoke'))
        rows.append(_row(f'realtime_latency_{stat}', value, 'ms', base,
                         f'smoke loop in real time, {stat}',
                         note='bench publish -> answering command at the bench'))
    tube, smoke = stats['tube'], stats['smoke']
    rows.append(_row('realtime_missed_deadlines', tube['missed'], 'blocks', tube['blocks'],
                     'blocks of the run', high=0.0, on='value',
                     note=f'missed blocks {tube["missed_blocks"][:10]}; smoke loop: '
                          f'{smoke["missed"]} of {smoke["blocks"]} '
                          f'{smoke["missed_blocks"][:10]}; {duration:g} s, 31.25 ms blocks'))
    return rows


# -- 5. recorder ------------------------------------------------------------------------------

@contextlib.contextmanager
def count_publishes():
    """Count every ``Publisher.publish`` of this process per topic while the block runs."""
    from rclpy.publisher import Publisher

    counts: collections.Counter = collections.Counter()
    names: dict[int, str] = {}
    original = Publisher.publish

    def publish(self, msg) -> None:
        key = id(self)
        name = names.get(key)
        if name is None:
            name = names[key] = self.topic_name
        counts[name] += 1
        original(self, msg)

    Publisher.publish = publish
    try:
        yield counts
    finally:
        Publisher.publish = original


def measure_recorder(b: Bench) -> list[Row]:
    duration = 5.0 if b.quick else 60.0
    loop = b.tube_loop()
    c0 = time.process_time()
    bare = b.run('recorder_off', RunSpec(nodes=loop, duration=duration))
    cpu_off = (time.process_time() - c0) / bare.sim_time
    c0 = time.process_time()
    with count_publishes() as published:
        rec = b.run('recorder_on', RunSpec(nodes=loop, duration=duration,
                                           bag=b.bag('recorder')))
    cpu_on = (time.process_time() - c0) / rec.sim_time
    sent = {t: published.get(t, 0) for t in rec.counts}
    lost = {t: n - rec.counts[t] for t, n in sent.items() if n != rec.counts[t]}
    rows = [_row('recorder_messages_recorded', sum(rec.counts.values()), 'messages',
                 sum(sent.values()), 'messages published on the recorded topics',
                 low=1.0, on='ratio',
                 note=(f'lost per topic: {lost}' if lost else 'none lost')
                 + f'; {len(sent)} topics, {duration:g} s sim at '
                   f'{rec.real_time_factor:.3g}x real time')]
    rows.append(_row('recorder_process_cpu', cpu_on * 1e3, 'ms CPU per sim s', cpu_off * 1e3,
                     'the same loop without the recorder',
                     note=f'recorder share of the process CPU: 1 - without / with = '
                          f'{1.0 - cpu_off / cpu_on:.1%}; time.process_time, all threads'))
    rows.append(_row('recorder_rtf', rec.real_time_factor, 'x real time',
                     bare.real_time_factor, 'the same loop without the recorder',
                     note='one process'))
    short = 2.0 if b.quick else 10.0
    spec = RunSpec(nodes=loop, duration=short, bag=b.bag('recorder_profiled'))
    b.log(f'recorder_profiled: {short:g} s sim under cProfile ...')
    _, stats = b.profiled('recorder_profiled', lambda: run(spec, log=lambda _: None))
    total = max(s[3] for s in stats.stats.values())  # cumulative of the outermost call
    own = sum(s[3] for (file, _, func), s in stats.stats.items()
              if file.endswith('recorder_node.py') and func == 'on_message')
    rows.append(_row('recorder_callback_time', own, 's (cProfile)', total,
                     'the whole profiled run, s',
                     note=f'ratio = the share of the recorder callbacks (on_message, '
                          f'cumulative) in a {short:g} s sim run under cProfile'))
    return rows


# -- 6. scale ---------------------------------------------------------------------------------

def measure_scale(b: Bench) -> list[Row]:
    duration = 5.0 if b.quick else 60.0
    loop = b.tube_loop()
    rtf = {}
    for n in SCALE_RIGS:
        rigs = tuple(f'/act{k + 1}' for k in range(n))
        rtf[n] = b.run(f'scale_{n}', RunSpec(nodes=loop, duration=duration,
                                             rigs=rigs)).real_time_factor
    return [_row(f'scale_rtf_{n}_rigs', rtf[n], 'x real time', rtf[1], '1 rig, same sweep',
                 note=f'aggregate {n * rtf[n]:.3g}x ({n} x slowest rig); one process, '
                      'not recorded')
            for n in SCALE_RIGS]


# -- 7. soak ---------------------------------------------------------------------------------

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


def measure_soak(b: Bench) -> list[Row]:
    duration = 300.0 if b.quick else 3600.0
    b.log(f'soak: tube closed loop, {duration:g} s sim, recorded ...')
    result, samples = soak(b.tube_loop(), duration, b.bag('soak'))
    rss0, rss1, early, late = soak_summary(samples)
    note = (f'{duration:g} s sim in {result.wall_time:.0f} s wall, {len(samples)} samples, '
            'one process, recorded')
    return [_row('soak_rss', rss1, 'MiB', rss0, 'RSS at 20 % of the run', high=1.10, on='ratio',
                 note=note),
            _row('soak_rtf_late', late, 'x real time', early, 'the first fifth of the run',
                 low=0.8, on='ratio', note='real-time factor of the last fifth')]


MEASUREMENTS: dict[str, Callable[[Bench], list[Row]]] = {
    'tube_rtf': measure_tube_rtf,
    'stack_rtf': measure_stack_rtf,
    'cores': measure_cores,
    'realtime': measure_realtime,
    'recorder': measure_recorder,
    'scale': measure_scale,
    'soak': measure_soak,
}


# -- output -----------------------------------------------------------------------------------

def _fmt(x: float | None) -> str:
    if x is None:
        return '-'
    return f'{x:.4g}'


def format_table(rows: list[Row]) -> str:
    """The table: value, same-run baseline, ratio, target and whether it is met."""
    w = max(len(r.name) for r in rows) + 2
    wb = max(len(r.baseline_name) for r in rows) + 2
    head = (f'{"measurement":<{w}}{"value":>11}  {"unit":<22}{"baseline":>11}  '
            f'{"baseline is":<{wb}}{"ratio":>9}  {"target":<14}ok')
    lines = [head, '-' * len(head)]
    for r in rows:
        ok = '' if r.ok is None else ('yes' if r.ok else 'NO')
        lines.append(f'{r.name:<{w}}{_fmt(r.value):>11}  {r.unit:<22}{_fmt(r.baseline):>11}  '
                     f'{r.baseline_name:<{wb}}{_fmt(r.ratio):>9}  {r.target:<14}{ok}')
    notes = [f'  {r.name}: {r.note}' for r in rows if r.note]
    return '\n'.join(lines + (['notes:'] + notes if notes else []))


def machine() -> dict:
    """nproc, CPU model, Python, platform."""
    model = platform.processor() or ''
    with contextlib.suppress(OSError):
        for line in Path('/proc/cpuinfo').read_text().splitlines():
            if line.startswith('model name'):
                model = line.split(':', 1)[1].strip()
                break
    return {'nproc': os.cpu_count(), 'cpu': model, 'python': platform.python_version(),
            'platform': platform.platform(),
            'executor': os.environ.get('DE_EXECUTOR', 'events'),
            'ros_domain_id': os.environ.get('ROS_DOMAIN_ID', '')}


def build_arg_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog='de_benchmark',
        description='Measure real-time factors, core throughput, real-time latency, the '
                    'recorder and multi-rig scaling, each beside a baseline measured in the '
                    'same run, and print the table (targets of issue 5).',
        epilog=f'measurements: {", ".join(MEASUREMENTS)}. Set ROS_DOMAIN_ID so that other '
               'runs on the host do not cross-talk.')
    parser.add_argument('--quick', action='store_true',
                        help='short runs (seconds of sim time): checks that it works, the '
                             'numbers are rougher')
    parser.add_argument('--only', nargs='+', choices=list(MEASUREMENTS), metavar='NAME',
                        help='run only these measurements (default: all)')
    parser.add_argument('--json', type=Path, metavar='FILE',
                        help='also write the rows, the machine and the command as JSON')
    parser.add_argument('--calibration', type=Path, metavar='FILE',
                        help='sensing-model parameter file (de_calibrate / tube_calibration); '
                             'default: run tube_calibration once when a tube loop needs it')
    parser.add_argument('--verbose', action='store_true',
                        help="show the nodes' INFO log lines (default: warnings and errors)")
    parser.add_argument('--profile', type=Path, metavar='DIR',
                        help='run each in-process graph under cProfile and write DIR/NAME.prof')
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_arg_parser().parse_args(argv)
    from rclpy.logging import get_logger_level
    from rclpy.logging import LoggingSeverity
    from rclpy.logging import set_logger_level
    level = get_logger_level('')
    if not args.verbose:
        # The nodes' INFO lines (in-process runs) would bury the progress lines.
        set_logger_level('', LoggingSeverity.WARN)
    try:
        return _main(args, argv)
    finally:
        set_logger_level('', level)  # a caller in this process (a test) keeps its logging


def _main(args: argparse.Namespace, argv: list[str] | None) -> int:
    names = args.only or list(MEASUREMENTS)

    def log(text: str) -> None:
        print(f'[de_benchmark] {text}', flush=True)

    bench = Bench(args.quick, args.calibration, args.profile, log)
    rows: list[Row] = []
    t0 = time.monotonic()
    try:
        for k, name in enumerate(names):
            log(f'({k + 1}/{len(names)}) {name}')
            rows.extend(MEASUREMENTS[name](bench))
    except RunError as err:
        print(f'de_benchmark: error: {err}', file=sys.stderr)
        return 1
    finally:
        bench.close()
    print(format_table(rows))
    missed = [r.name for r in rows if r.ok is False]
    print(f'{len(rows)} rows in {time.monotonic() - t0:.0f} s; '
          + (f'targets missed: {", ".join(missed)}' if missed else 'every target met'))
    if args.json is not None:
        document = {
            'date': datetime.datetime.now().isoformat(timespec='seconds'),
            'command': ['de_benchmark', *(sys.argv[1:] if argv is None else argv)],
            'quick': args.quick, 'machine': machine(),
            'rows': [dataclasses.asdict(r) for r in rows],
        }
        args.json.write_text(json.dumps(document, indent=2) + '\n')
    return 0


if __name__ == '__main__':
    sys.exit(main())
