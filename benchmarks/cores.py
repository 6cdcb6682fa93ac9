"""
Throughput of the cores outside ROS (samples per wall second, best of three) over the input
rate they must keep up with: the FFT estimator, the EKF implementations and the bench models.
"""

from __future__ import annotations

import math
import time
from typing import Callable

import numpy as np

from benchmarks.report import row
from benchmarks.report import Row
from benchmarks.session import BenchmarkSession
from benchmarks.session import STACK_FS
from benchmarks.session import TUBE_BLOCK
from benchmarks.session import TUBE_FS


def _best_rate(samples: int, fn: Callable[[], None], repeats: int = 3) -> float:
    """Samples per second of the fastest of ``repeats`` calls of ``fn``."""
    best = math.inf
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return samples / best


def _simulate(model, command, block: int, blocks: int, *, keep: bool) -> list:
    """``blocks`` blocks of ``block`` samples; their outputs if ``keep``, else none."""
    if keep:
        return [model.simulate_block(command, block, 0.0) for _ in range(blocks)]
    for _ in range(blocks):
        model.simulate_block(command, block, 0.0)
    return []


def measure_cores(session: BenchmarkSession) -> list[Row]:
    """Throughput of the FFT estimator, the EKFs and the bench models over their input rates."""
    from de_hw_sim.bench_model import Command
    from de_hw_sim.models import make_bench_model
    from de_hw_sim.models import ModelOptions
    from de_self_sensing.ekf_filters import make_ekf
    from de_self_sensing.fft_estimator import FftEstimatorConfig
    from de_self_sensing.fft_estimator import FftImpedanceEstimator

    rows = []
    scale = 0.1 if session.quick else 1.0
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

    session.log(f'cores: tube bench model, {tube_blocks} blocks of {TUBE_BLOCK} ...')
    tube_out = tube_run()
    rate = _best_rate(tube_blocks * TUBE_BLOCK, tube_run)
    rows.append(row('tube_bench_model_throughput', rate, 'samples/s', TUBE_FS,
                    'input rate 1024 Hz', note='32-sample blocks, 0.05 Hz 0-2 kV sine'))

    def fft_run() -> None:
        est = FftImpedanceEstimator(FftEstimatorConfig(block_steps=True))
        for k, out in enumerate(tube_out):
            est.update(out.voltage, out.current, k * TUBE_BLOCK)

    session.log('cores: FFT estimator ...')
    rate = _best_rate(tube_blocks * TUBE_BLOCK, fft_run)
    rows.append(row('fft_estimator_throughput', rate, 'samples/s', TUBE_FS,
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
    rows.append(row('fft_estimator_throughput_batched', rate, 'samples/s', TUBE_FS,
                    'input rate 1024 Hz', low=1000.0, on='ratio',
                    note='the same samples in 1024-sample blocks: 32 windows per call, '
                         'batched (one step per block start only)'))

    # Stack: the converter's hysteresis control charging to 2 kV and holding (EKF observable).
    stack_samples = max(400, int(0.2 * scale * STACK_FS))
    # Timed as the bench node runs it, each block's output dropped once used (kept, 4000
    # blocks of 1 sample cost the allocator about 10 % more); the kept run feeds the EKFs.
    for block in (20, 1):
        def stack_run(block=block, keep=False) -> list:
            model = make_bench_model('stack', 'flyback', sample_rate=STACK_FS, seed=0,
                                     options=ModelOptions())
            return _simulate(model, Command(voltage=2000.0), block, stack_samples // block,
                             keep=keep)

        session.log(f'cores: stack bench model, {block}-sample blocks ...')
        stack_out = stack_run(keep=True)
        rate = _best_rate(stack_samples, stack_run)
        rows.append(row(f'stack_bench_model_throughput_{block}', rate, 'samples/s', STACK_FS,
                        'input rate 20 kHz', low=20.0, on='ratio',
                        note=f'{block}-sample blocks, VOLTAGE 2 kV, outputs dropped'))
    v20 = np.concatenate([o.voltage for o in stack_out])
    i20 = np.concatenate([o.current for o in stack_out])
    from de_self_sensing.ekf_filters import compiled_available
    # the fast implementation (compiled, or unrolled where numba is missing) carries the
    # target in 20-sample blocks (the target is the core's 50 x, not a block size; the
    # 1-sample row is the per-call cost around the kernel, shown without a target); the others
    # (unrolled as the fallback, filterpy the readable reference) are shown without one
    fast = 'compiled' if compiled_available() else 'unrolled'
    implementations = [('unrolled', stack_samples), ('filterpy', stack_samples // 4)]
    if fast == 'compiled':
        implementations.insert(0, ('compiled', stack_samples))
    else:
        session.log('cores: numba is not installed: no compiled EKF row')
    for impl, samples in implementations:
        for block in (20, 1):
            def ekf_run(impl=impl, samples=samples, block=block) -> None:
                ekf = make_ekf(implementation=impl)
                for k in range(0, samples, block):
                    ekf.step_block(v20[k:k + block], i20[k:k + block])

            session.log(f'cores: EKF {impl}, {block}-sample blocks ...')
            rate = _best_rate(samples, ekf_run)
            rows.append(row(f'ekf_{impl}_throughput_{block}', rate, 'samples/s', STACK_FS,
                            'input rate 20 kHz', low=50.0 if impl == fast and block == 20 else None,
                            on='ratio',
                            note=f'{block}-sample blocks, charging to 2 kV and holding'
                            + ('; numba, compiled once and cached on disk'
                               if impl == 'compiled' else '')))
    return rows
