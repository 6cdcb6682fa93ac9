"""
Identify the tube bench's viscoelastic parameters from the paper's Table II (no rclpy here).

At most four of :data:`PARAMETERS` fitted to Table II's five open-loop errors on the replica
(sum of squared log ratios, Nelder-Mead in the logs inside :data:`BOUNDS`); Table III and
tube Eq. 12 held out (:func:`held_out`). Notes: docs/TUBE.md.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Callable

import numpy as np
from scipy.optimize import minimize

from de_bringup.analysis.tube import fit_calibration
from de_bringup.analysis.tube import self_sensing_error
from de_bringup.analysis.tube import tracking_error
from de_bringup.replica.tube_loop import LoopSpec
from de_bringup.replica.tube_loop import run_loop
from de_controllers.waveforms import MultiSine
from de_controllers.waveforms import PeriodicWaveform
from de_hw_sim.tube import TubeConfig

#: The tube parameters that may be identified, with their units.
PARAMETERS = {'set_modulus': 'Pa', 'creep_modulus': 'Pa', 'axial_viscosity': 'Pa s',
              'hoop_viscosity': 'Pa s'}
#: Search bounds (physical plausibility for VHB 4910 at these strains), same units.
BOUNDS = {'set_modulus': (10.0e3, 200.0e3), 'creep_modulus': (1.0e3, 100.0e3),
          'axial_viscosity': (2.0e3, 500.0e3), 'hoop_viscosity': (2.0e3, 1000.0e3)}
#: Table II rows: key -> (shape, frequency Hz, periods run), and the paper's error, %.
ROWS = {'sine_0.02': ('sine', 0.02, 3), 'sine_0.05': ('sine', 0.05, 4),
        'sine_0.1': ('sine', 0.1, 6), 'sawtooth_0.05': ('sawtooth', 0.05, 4),
        'square_0.05': ('square', 0.05, 4)}
TABLE_II = {'sine_0.02': 3.16, 'sine_0.05': 0.96, 'sine_0.1': 4.4, 'sawtooth_0.05': 1.93,
            'square_0.05': 0.93}
CALIBRATION_SEED, RUN_SEED = 0, 1


class IdentifyError(ValueError):
    """An identification was asked for with a setting it cannot take."""


def table_ii(tube: TubeConfig) -> dict[str, float]:
    """The five Table II errors, %, of the paper's method on a bench with this tube."""
    cal_run = run_loop(LoopSpec(setpoint=PeriodicWaveform('sine', 0.0, 2000.0, 0.05).value,
                                duration=80.0, seed=CALIBRATION_SEED, tube=tube))
    model = fit_calibration(cal_run, 20.0).model
    out = {}
    for key, (shape, frequency, periods) in ROWS.items():
        run = run_loop(LoopSpec(setpoint=PeriodicWaveform(shape, 0.0, 2000.0, frequency).value,
                                duration=periods / frequency, seed=RUN_SEED, model=model,
                                tube=tube))
        out[key] = self_sensing_error(run, 1.0 / frequency)
    return out


#: Held-out rows: Table III (0.2-0.6 mm, 0.05 Hz, 80 s) and tube Eq. 12 (120 s), the paper's error
#: %.
HELD_OUT = {'closed_sine': 3.0, 'closed_sawtooth': 3.55, 'closed_square': 2.6,
            'closed_triangle': 1.24, 'closed_eq12': 1.19}


def held_out(tube: TubeConfig) -> dict[str, float]:
    """The closed-loop rows the fit never sees, by the paper's method on the replica, %."""
    cal_run = run_loop(LoopSpec(setpoint=PeriodicWaveform('sine', 0.0, 2000.0, 0.05).value,
                                duration=80.0, seed=CALIBRATION_SEED, tube=tube))
    model = fit_calibration(cal_run, 20.0).model
    out = {}
    for key in HELD_OUT:
        shape = key.split('_', 1)[1]
        if shape == 'eq12':
            reference, duration = MultiSine().value, 120.0
        else:
            reference, duration = PeriodicWaveform(shape, 0.2e-3, 0.6e-3, 0.05).value, 80.0
        run = run_loop(LoopSpec(setpoint=reference, duration=duration, feedback='estimate',
                                seed=RUN_SEED, model=model, tube=tube))
        out[key] = tracking_error(run, 20.0)
    return out


def objective(errors: dict[str, float]) -> float:
    """Sum over the rows of log(ours / paper)^2."""
    return float(sum(math.log(errors[k] / TABLE_II[k]) ** 2 for k in TABLE_II))


@dataclasses.dataclass(frozen=True)
class Identification:
    """The result of :func:`identify`."""

    parameters: dict[str, float]  # identified values by name (units in :data:`PARAMETERS`).
    start: dict[str, float]  # the values the search started from.
    before: dict[str, float]  # Table II errors of the starting bench, %.
    after: dict[str, float]  # Table II errors of the identified bench, %.
    cost_before: float  # :func:`objective` at the start.
    cost_after: float  # :func:`objective` at the end.
    evaluations: int  # number of bench evaluations.
    # :func:`held_out` rows of the starting bench, %.
    held_out_before: dict[str, float] = dataclasses.field(default_factory=dict)
    # :func:`held_out` rows of the identified bench, %.
    held_out_after: dict[str, float] = dataclasses.field(default_factory=dict)

    def tube(self, base: TubeConfig | None = None) -> TubeConfig:
        """The identified tube (the other parameters from ``base``)."""
        return dataclasses.replace(base or TubeConfig(), **self.parameters)


def identify(names: tuple[str, ...] = tuple(PARAMETERS), *, base: TubeConfig | None = None,
             max_evaluations: int = 120, validate: bool = True,
             log: Callable[[str], None] = lambda line: None) -> Identification:
    """Fit ``names`` (<= 4 of :data:`PARAMETERS`) to Table II from ``base`` (IdentifyError)."""
    unknown = [n for n in names if n not in PARAMETERS]
    if unknown or not names or len(set(names)) != len(names):
        raise IdentifyError(f'parameters must be distinct names from {sorted(PARAMETERS)}, '
                            f'got {list(names)}')
    if isinstance(max_evaluations, bool) or not isinstance(max_evaluations, int) \
            or max_evaluations < 1:
        raise IdentifyError(f'max_evaluations must be an integer >= 1, got {max_evaluations!r}')
    base = base or TubeConfig()
    start = {n: float(getattr(base, n)) for n in names}
    lo = np.log([BOUNDS[n][0] for n in names])
    hi = np.log([BOUNDS[n][1] for n in names])
    cache: dict[tuple[float, ...], tuple[float, dict[str, float]]] = {}

    def evaluate(log_values: np.ndarray) -> float:
        clipped = np.clip(log_values, lo, hi)
        key = tuple(np.round(clipped, 6))
        if key not in cache:
            values = dict(zip(names, (float(v) for v in np.exp(clipped))))
            errors = table_ii(dataclasses.replace(base, **values))
            # outside the bounds: the bound's value plus a penalty that leads back in
            cost = objective(errors) + 10.0 * float(np.sum((log_values - clipped) ** 2))
            cache[key] = (cost, errors)
            log(f'evaluation {len(cache):3d}: ' + ', '.join(
                f'{n} {v:.4g}' for n, v in values.items()) + f' -> cost {cost:.4f} ('
                + ' '.join(f'{errors[k]:.2f}' for k in TABLE_II) + ' %)')
        return cache[key][0]

    x0 = np.log([start[n] for n in names])
    cost_before = evaluate(x0)
    before = cache[tuple(np.round(np.clip(x0, lo, hi), 6))][1]
    # a simplex of +-25 % steps: the Table II errors move by tens of percent over that
    simplex = [x0] + [x0 + np.eye(len(names))[i] * math.log(1.25) for i in range(len(names))]
    res = minimize(evaluate, x0, method='Nelder-Mead',
                   options={'maxfev': max_evaluations, 'initial_simplex': np.array(simplex),
                            'xatol': 0.01, 'fatol': 1e-4})
    best = np.clip(res.x, lo, hi)
    cost_after = evaluate(best)  # cached: the search evaluated it
    after = cache[tuple(np.round(best, 6))][1]
    parameters = dict(zip(names, (float(v) for v in np.exp(best))))
    result = Identification(parameters=parameters, start=start, before=before, after=after,
                            cost_before=cost_before, cost_after=cost_after,
                            evaluations=len(cache))
    if not validate:
        return result
    log('held-out validation (Table III, tube Eq. 12; never in the fit): start and identified '
        'bench')
    return dataclasses.replace(result, held_out_before=held_out(base),
                               held_out_after=held_out(result.tube(base)))
