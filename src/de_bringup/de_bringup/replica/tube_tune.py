"""
How the improved tube chain's PI gains were chosen: a kp x ki sweep on the replica (no rclpy),
scored on :data:`TUNING_REFERENCE` (none of the reported rows). Notes: docs/TUBE.md.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Callable

import numpy as np
from numpy.polynomial import Polynomial

from de_bringup.analysis.tube import Calibration
from de_bringup.analysis.tube import fit_calibration
from de_bringup.analysis.tube import tracking_error
from de_bringup.replica.tube_loop import BLOCK_SIZE
from de_bringup.replica.tube_loop import LoopSpec
from de_bringup.replica.tube_loop import run_loop
from de_bringup.replica.tube_loop import SAMPLE_RATE
from de_controllers.pi import PiConfig
from de_controllers.waveforms import MultiSine
from de_hw_sim.tube import TubeConfig

#: 0.4 mm +- 0.08 mm at 0.03 Hz +- 0.04 mm at 0.08 Hz: inside 0.2-0.6 mm, faster than tube Eq. 12.
TUNING_REFERENCE = MultiSine(amplitudes=(0.08e-3, 0.04e-3), frequencies=(0.03, 0.08),
                             phases=(0.0, 0.0), offset=0.4e-3)
TUNING_DURATION, TUNING_SKIP = 100.0, 20.0
KP_GRID = (0.5e6, 1.0e6, 1.5e6, 2.0e6, 3.0e6)  # V/m
KI_GRID = (2.5e6, 5.0e6, 1.0e7, 2.0e7)  # V/(m s)
# The improved chain's calibration drive (scenarios_tube.MULTISINE_DRIVE), V.
CALIBRATION_DRIVE = MultiSine(amplitudes=(500.0, 500.0), frequencies=(0.01, 0.05),
                              phases=(-math.pi / 2.0, -math.pi / 2.0), offset=1000.0)


@dataclasses.dataclass(frozen=True)
class Sweep:
    """The sweep's table and its best point."""

    errors: dict[tuple[float, float], float]  # error % by (kp, ki).
    best: tuple[float, float]  # the (kp, ki) with the lowest error.


def improved_calibration(tube: TubeConfig | None = None, seed: int = 0) -> Calibration:
    """The improved chain's calibration on the replica: multi-sine drive, rate-aware model."""
    run = run_loop(LoopSpec(setpoint=CALIBRATION_DRIVE.value, duration=220.0, seed=seed,
                            tube=tube or TubeConfig()))
    return fit_calibration(run, 20.0, model='dynamic')


def sweep(kp_grid: tuple[float, ...] = KP_GRID, ki_grid: tuple[float, ...] = KI_GRID, *,
          tube: TubeConfig | None = None, seed: int = 1,
          log: Callable[[str], None] = lambda line: None) -> Sweep:
    """Tracking error of the tuning reference for every (kp, ki) of the grids."""
    cal = improved_calibration(tube)
    feed_forward = Polynomial(cal.feed_forward)
    errors = {}
    for kp in kp_grid:
        for ki in ki_grid:
            run = run_loop(LoopSpec(
                setpoint=TUNING_REFERENCE.value, duration=TUNING_DURATION, feedback='estimate',
                tube=tube or TubeConfig(), seed=seed, model=cal.model,
                pi=PiConfig(kp=kp, ki=ki), feed_forward=feed_forward,
                preview=BLOCK_SIZE / SAMPLE_RATE))
            errors[(kp, ki)] = tracking_error(run, TUNING_SKIP)
            log(f'kp {kp:.3g} V/m, ki {ki:.3g} V/(m s): {errors[(kp, ki)]:.3f} %')
    best = min(errors, key=lambda k: errors[k] if np.isfinite(errors[k]) else math.inf)
    return Sweep(errors=errors, best=best)


def format_sweep(result: Sweep) -> str:
    """The sweep as a kp x ki table, the best point marked with *."""
    kis = sorted({ki for _, ki in result.errors})
    kps = sorted({kp for kp, _ in result.errors})
    lines = ['kp \\ ki (V/m, V/(m s)) ' + ''.join(f'{ki:>10.3g}' for ki in kis)]
    for kp in kps:
        cells = ''.join(
            f'{result.errors[(kp, ki)]:>9.3f}' + ('*' if (kp, ki) == result.best else ' ')
            for ki in kis)
        lines.append(f'{kp:<23.3g}' + cells)
    return '\n'.join(lines)
