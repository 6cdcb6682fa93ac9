"""
The tube's lockstep loop without ROS: bench model, FFT estimator, sensing model, PI, waveform.

The ``scenarios_tube`` graph's rules: a command acts over the next block; setpoints on the
block grid, one block ahead; one estimate per block, the last valid held ``max_hold`` (NaN
beyond); the PI is the node's own step (:class:`de_controllers.pi_loop.PiLoop`).
"""

from __future__ import annotations

import dataclasses
import math
from typing import Callable

import numpy as np

from de_bringup.analysis.tube import TubeRun
from de_controllers.pi import PiConfig
from de_controllers.pi_loop import PiLoop
from de_controllers.setpoint_queue import SetpointQueue
from de_hw_sim.bench_model import Command
from de_hw_sim.tube import TubeConfig
from de_hw_sim.tube_bench import TubeHvaBench
from de_hw_sim.tube_bench import TubeHvaBenchConfig
from de_node_common.codes import QUANTITY_DISPLACEMENT
from de_node_common.codes import QUANTITY_VOLTAGE
from de_node_common.measurement_gate import MeasurementGate
from de_self_sensing.dynamic_sensing_model import SensingModelTracker
from de_self_sensing.fft_estimator import FftEstimatorConfig
from de_self_sensing.fft_estimator import FftImpedanceEstimator
from de_self_sensing.impedance import ImpedanceEstimate

SAMPLE_RATE = 1024.0
BLOCK_SIZE = 32


@dataclasses.dataclass(frozen=True)
class LoopSpec:
    """One tube run."""

    # the waveform, t (s) -> value (V open loop, m closed loop).
    setpoint: Callable[[np.ndarray], np.ndarray]
    duration: float  # sim time, s.
    feedback: str = 'none'  # 'none' (open loop, VOLTAGE setpoints) or 'estimate' (self-sensed z).
    # the transducer's parameters.
    tube: TubeConfig = dataclasses.field(default_factory=TubeConfig)
    seed: int = 1  # the bench's noise seed.
    # sensing model (CubicSensingModel or DynamicSensingModel); None: none.
    model: object | None = None
    pi: PiConfig = dataclasses.field(default_factory=PiConfig)  # PI settings for 'estimate'.
    feed_forward: Callable[[float], float] | None = None  # static V(r) for the PI, or None.
    preview: float = 0.0  # the PI answers the setpoint this many seconds ahead of the estimate.
    max_hold: float = 0.5  # how long the estimator holds its last valid estimate, s.


def run_loop(spec: LoopSpec) -> TubeRun:
    """Run the loop block by block; the per-block series of the run."""
    if spec.feedback not in ('none', 'estimate'):
        raise ValueError(f"feedback must be 'none' or 'estimate', got {spec.feedback!r}")
    period = BLOCK_SIZE / SAMPLE_RATE
    n_blocks = int(round(spec.duration / period))
    bench = TubeHvaBench(TubeHvaBenchConfig(sample_rate=SAMPLE_RATE, seed=spec.seed,
                                            tube=spec.tube))
    estimator = FftImpedanceEstimator(FftEstimatorConfig(
        sample_rate=SAMPLE_RATE, startup=True, block_steps=True))
    tracker = SensingModelTracker(spec.model) if spec.model is not None else None
    open_loop = spec.feedback == 'none'
    # the node's defaults: setpoint ranges, stamp guard (1 s, 3), first dt one block
    ranges = ({QUANTITY_VOLTAGE: (spec.pi.output_min, spec.pi.output_max)} if open_loop
              else {QUANTITY_DISPLACEMENT: (0.0, 0.01)})
    loop = PiLoop(spec.pi, SetpointQueue(ranges), MeasurementGate(1_000_000_000, 3, 0.0),
                  open_loop=open_loop, feed_forward=spec.feed_forward,
                  preview=0.0 if open_loop else spec.preview, sample_time=period)
    quantity = next(iter(ranges))
    period_ns = round(period * 1e9)
    last_ns = round((BLOCK_SIZE - 1) * 1e9 / SAMPLE_RATE)  # a block's last sample after its first
    grid = np.arange(n_blocks + 2) * period
    ref_grid = np.asarray(spec.setpoint(grid), dtype=float)
    out = {k: np.full(n_blocks, math.nan) for k in
           ('laser', 'true_capacitance', 'self_sensed', 'capacitance', 'reference', 'command')}
    voltage = 0.0
    held: tuple[int, float] | None = None  # (last_index, z) of the last valid estimate
    for k in range(n_blocks):
        first = k * BLOCK_SIZE
        last = first + BLOCK_SIZE - 1
        block = bench.simulate_block(Command(voltage=voltage), BLOCK_SIZE, 0.0)
        out['laser'][k] = block.truth.displacement
        out['true_capacitance'][k] = block.truth.capacitance
        out['reference'][k] = ref_grid[k]
        for r in estimator.update(block.voltage, block.current, first):
            if isinstance(r, ImpedanceEstimate):
                if r.last_index == last:
                    out['capacitance'][k] = r.capacitance
                if tracker is not None:
                    held = (r.last_index, tracker.update(r.last_index / SAMPLE_RATE,
                                                         r.capacitance))
        fresh = held is not None and (last - held[0]) / SAMPLE_RATE <= spec.max_hold
        if fresh:
            out['self_sensed'][k] = held[1]
        # the setpoint source publishes ahead on the block grid; a stale estimate is NaN
        for j in (0, 1) if k == 0 else (k + 1,):
            loop.on_setpoint(quantity, float(ref_grid[j]), j * period_ns)
        measurement = held[1] if fresh and not open_loop else math.nan
        voltage = loop.on_measurement(last, k * period_ns + last_ns, measurement).command.voltage
        out['command'][k] = voltage
    t = (np.arange(n_blocks) * BLOCK_SIZE + BLOCK_SIZE - 1) / SAMPLE_RATE
    return TubeRun(t=t, index=np.arange(n_blocks) * BLOCK_SIZE + BLOCK_SIZE - 1, **out)
