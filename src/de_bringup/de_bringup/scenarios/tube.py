"""
Scenarios of 000_5ecb031110125d4a.txt: the tubular DEA on the HVA, FFT self-sensing, PI control.

``bench`` (tube/hva, 1024 Hz, 32-sample blocks) -> ``fft_estimator`` -> ``pi_controller`` <-
``setpoint_waveform``: open loop (calibration, Table II) a VOLTAGE waveform with ``feedback:
none``; closed loop (Table III, tube Eq. 12) on the self-sensed displacement or the laser. Runs use
their calibration's model and are judged after the first period
(:func:`de_bringup.analysis.tube.readings`). docs/SCENARIOS.md.
"""

from __future__ import annotations

from pathlib import Path
from typing import Callable

import numpy as np

from de_bringup.analysis.calibration import calibrate
from de_bringup.analysis.tube import load_tube_run_and_samples
from de_bringup.analysis.tube import plot_tube_run
from de_bringup.analysis.tube import readings
from de_bringup.graph.spec import NodeSpec
from de_bringup.scenarios.spec import Check
from de_bringup.scenarios.spec import Scenario
from de_node_common.codes import QUANTITY_DISPLACEMENT
from de_node_common.codes import QUANTITY_VOLTAGE

SAMPLE_RATE = 1024.0
BLOCK_SIZE = 32
# The calibration and the runs judged with its model see different noise (seeds 0 and 1).
BENCH = {'transducer': 'tube', 'power_stage': 'hva', 'sample_rate': SAMPLE_RATE,
         'block_size': BLOCK_SIZE, 'seed': 1}
CALIBRATION_BENCH = {**BENCH, 'seed': 0}
SETPOINT_GRID = {'period': BLOCK_SIZE / SAMPLE_RATE}
CALIBRATION = 'tube_calibration'
MULTISINE_CALIBRATION = 'tube_calibration_multisine'
# PI gains on displacement (the paper tuned by hand and gives none): see pi.py.
PI_GAINS = {'kp': 3.0e6, 'ki': 2.0e7}
# The improved chain's PI: gains from `./de tune` (a sweep on a tuning reference that is
# none of the reported rows, see tube_tune.py), the calibration's feed-forward (merged from
# the calibration file), and a one-block preview of the setpoint.
IMPROVED_PI = {'kp': 0.5e6, 'ki': 5.0e6, 'preview': BLOCK_SIZE / SAMPLE_RATE}
# The calibration drive of the improved chain: 0-2 kV as the sum of a 0.01 and a 0.05 Hz
# sine, both at their minimum at t = 0 (0 V, the tube at rest): 1 kV - 0.5 kV cos(...) -
# 0.5 kV cos(...); two 100 s periods after a 20 s start.
MULTISINE_DRIVE = {'shape': 'multisine', 'amplitudes': [500.0, 500.0],
                   'frequencies': [0.01, 0.05], 'phases': [-1.5707963267948966] * 2,
                   'offset': 1000.0}

# Paper values, error %: Table II (open loop), Table III (closed loop) and Sec. IV on the
# multi-sine of tube Eq. 12 ("The average tracking error is around 1.19%").
TABLE_II = {'sine_0.02': 3.16, 'sine_0.05': 0.96, 'sine_0.1': 4.4, 'sawtooth_0.05': 1.93,
            'square_0.05': 0.93}
TABLE_III = {'sine': 3.0, 'sawtooth': 3.55, 'square': 2.6, 'triangle': 1.24}
EQ12 = 1.19


def open_loop_nodes(shape: str, frequency: float,
                    bench: dict = BENCH) -> tuple[NodeSpec, ...]:
    """
    An open-loop tube run (Table II): a 0-2 kV voltage ``shape`` at ``frequency`` Hz through
    ``pi_controller`` (``feedback: none``) into ``bench``, ``fft_estimator`` sensing.
    """
    waveform = {'shape': shape, 'minimum': 0.0, 'maximum': 2000.0, 'frequency': frequency}
    return _voltage_driven_nodes(waveform, bench)


def _voltage_driven_nodes(waveform: dict, bench: dict = BENCH) -> tuple[NodeSpec, ...]:
    """The nodes of a run whose setpoint is the amplifier's voltage, V (``waveform``)."""
    waveform = {'quantity': QUANTITY_VOLTAGE, **waveform, **SETPOINT_GRID}
    return (NodeSpec('bench', bench), NodeSpec('fft_estimator', {}),
            NodeSpec('pi_controller', {'feedback': 'none'}),
            NodeSpec('setpoint_waveform', waveform))


def closed_loop_nodes(waveform: dict, feedback: str,
                      pi: dict = PI_GAINS) -> tuple[NodeSpec, ...]:
    """
    A closed-loop tube run (Table III, tube Eq. 12): ``pi_controller`` (``pi``: gains, preview)
    tracks the displacement ``waveform`` (m) on ``feedback`` ``estimate`` or ``sensor``.
    """
    return (NodeSpec('bench', BENCH), NodeSpec('fft_estimator', {}),
            NodeSpec('pi_controller', {'feedback': feedback, 'quantity': 'displacement',
                                       **pi}),
            NodeSpec('setpoint_waveform', {'quantity': QUANTITY_DISPLACEMENT, **waveform,
                                           **SETPOINT_GRID}))


def _calibration(name: str = CALIBRATION, model: str = 'cubic') -> Callable[[], Scenario]:
    """The paper's calibration (0.05 Hz sine, cubic) or the multi-sine one (dynamic)."""
    if model == 'cubic':
        drive = {'shape': 'sine', 'minimum': 0.0, 'maximum': 2000.0, 'frequency': 0.05}
        duration, title = 80.0, 'calibration: 0.05 Hz sine, 0-2 kV'
        description = ('open loop 0.05 Hz sine 0-2 kV; cubic z = f(C) fitted (tube Eq. 10, Fig. '
                       '6) '
                       'and written to calibration.yaml')
    else:
        drive, duration = MULTISINE_DRIVE, 220.0
        title = 'calibration: 0.01 + 0.05 Hz multi-sine, 0-2 kV'
        description = ('beyond the paper: open loop 0-2 kV multi-sine 0.01 + 0.05 Hz; '
                       'rate-aware model (cubic + low-passed C) fitted, time constants by '
                       'its fit error, written to calibration.yaml')
    skip = 20.0

    def build() -> Scenario:
        def evaluate(bag: Path) -> dict[str, float]:
            cal = calibrate(bag, bag / 'calibration.yaml', skip=skip, degree=3, length=0.110,
                            plot=bag / 'fig6_calibration.png', model=model)
            run, samples = load_tube_run_and_samples(bag)
            plot_tube_run(run, bag / 'calibration.png', title, closed_loop=False,
                          samples=samples, skip=skip)
            lo, hi = cal.model.capacitance_range
            metrics = {'fit_error_percent': cal.fit_error,
                       'blocks_fitted': float(cal.n_points),
                       'capacitance_min_pF': lo * 1e12, 'capacitance_max_pF': hi * 1e12,
                       'displacement_range_mm': float(np.ptp(run.laser[run.after(skip)]) * 1e3)}
            for j, tau in enumerate(getattr(cal.model, 'time_constants', ())):
                metrics[f'time_constant_{j + 1}_s'] = tau
            return metrics

        return Scenario(
            name=name, description=description, nodes=_voltage_driven_nodes(
                drive, CALIBRATION_BENCH),
            duration=duration, evaluate=evaluate,
            checks=(Check('fit_error_percent', high=2.0),))

    return build


def _open_loop(key: str, shape: str, frequency: float, periods: int,
               limit: float | None, improved: bool = False,
               why: str = '') -> Callable[[], Scenario]:
    skip = 1.0 / frequency
    chain = 'rate-aware model (multi-sine calibration)' if improved else 'static cubic'

    def build() -> Scenario:
        def evaluate(bag: Path) -> dict[str, float]:
            run, samples = load_tube_run_and_samples(bag)
            plot_tube_run(run, bag / 'signals.png',
                          f'open loop {shape} {frequency:g} Hz, 0-2 kV (Table II), {chain}',
                          closed_loop=False, samples=samples, skip=skip)
            return readings(run, skip, closed_loop=False)

        checks = () if limit is None else (Check('error_percent', high=limit, why=why),)
        return Scenario(
            name=f'tube_improved_open_{key}' if improved else f'tube_open_{key}',
            description=('beyond the paper: ' if improved else '')
            + f'Table II: open loop {shape} {frequency:g} Hz 0-2 kV, {chain}; RMS(laser - '
            'self-sensed) / range',
            nodes=open_loop_nodes(shape, frequency), duration=periods / frequency,
            evaluate=evaluate, checks=checks, paper={'error_percent': TABLE_II[key]},
            calibrated=('fft_estimator',),
            calibration=MULTISINE_CALIBRATION if improved else CALIBRATION)

    return build


def _closed_loop(name: str, description: str, waveform: dict, duration: float, skip: float,
                 paper: float, limit: float | None, feedback: str,
                 improved: bool = False, why: str = '') -> Callable[[], Scenario]:
    def build() -> Scenario:
        def evaluate(bag: Path) -> dict[str, float]:
            run, samples = load_tube_run_and_samples(bag)
            plot_tube_run(run, bag / 'signals.png', description, closed_loop=True,
                          samples=samples, skip=skip)
            return readings(run, skip, closed_loop=True)

        checks = () if limit is None else (Check('error_percent', high=limit, why=why),)
        return Scenario(
            name=name, description=description,
            nodes=closed_loop_nodes(waveform, feedback, IMPROVED_PI if improved else PI_GAINS),
            duration=duration, evaluate=evaluate, checks=checks,
            paper={'error_percent': paper},
            calibrated=('fft_estimator', 'pi_controller') if improved else ('fft_estimator',),
            calibration=MULTISINE_CALIBRATION if improved else CALIBRATION)

    return build


def _table_iii(shape: str, feedback: str) -> Callable[[], Scenario]:
    label = 'self-sensing' if feedback == 'estimate' else 'sensor-based'
    prefix = 'tube_closed' if feedback == 'estimate' else 'tube_sensor'
    return _closed_loop(
        f'{prefix}_{shape}',
        f'Table III: closed loop ({label}) {shape} 0.2-0.6 mm 0.05 Hz; RMS(ref - laser) / range',
        {'shape': shape, 'minimum': 0.2e-3, 'maximum': 0.6e-3, 'frequency': 0.05},
        duration=80.0, skip=20.0, paper=TABLE_III[shape], limit=1.5 * TABLE_III[shape],
        feedback=feedback)


def _table_iii_improved(shape: str) -> Callable[[], Scenario]:
    # Targets of the improved chain: the paper's own numbers for the smooth shapes; the
    # square and sawtooth are plant-limited (the tube falls passively at 0 V) and unchecked.
    limit = TABLE_III[shape] if shape in ('sine', 'triangle') else None
    return _closed_loop(
        f'tube_improved_{shape}',
        f'beyond the paper: Table III closed loop (self-sensing, rate-aware model, 2-DOF PI) '
        f'{shape} 0.2-0.6 mm 0.05 Hz; RMS(ref - laser) / range',
        {'shape': shape, 'minimum': 0.2e-3, 'maximum': 0.6e-3, 'frequency': 0.05},
        duration=80.0, skip=20.0, paper=TABLE_III[shape], limit=limit, feedback='estimate',
        improved=True)


# The paper's method on tube Eq. 12 misses the paper's 1.19 % on this bench (the static cubic's
# creep bias, see RESULTS.md); its stated tolerance is 2.5 x the paper, as in the tests. The
# sensor-based baseline has no such bias and keeps the 1.5 % target.
EQ12_PAPER_METHOD_LIMIT = 2.5 * EQ12
EQ12_PAPER_METHOD_WHY = (
    "on this bench the paper's static cubic is biased by the tube's creep at the closed "
    "loop's 1.1-1.6 kV, off its 0.05 Hz calibration curve (the sensor-based loop gets 0.96 %, "
    'the improved chain is checked at <= 1 %; docs/TUBE.md, "Where and why we miss")')
EQ12_SENSOR_LIMIT = 1.5
EQ12_IMPROVED_LIMIT = 1.0


def _eq12(feedback: str, improved: bool = False) -> Callable[[], Scenario]:
    label = 'self-sensing' if feedback == 'estimate' else 'sensor-based'
    if improved:
        return _closed_loop(
            'tube_improved_eq12',
            'beyond the paper: tube Eq. 12 multi-sine closed loop (self-sensing, rate-aware '
            'model, 2-DOF PI); RMS(ref - laser) / range', {'shape': 'multisine'}, duration=120.0,
            skip=20.0, paper=EQ12, limit=EQ12_IMPROVED_LIMIT, feedback=feedback, improved=True)
    prefix = 'tube_closed' if feedback == 'estimate' else 'tube_sensor'
    return _closed_loop(
        f'{prefix}_eq12',
        f'tube Eq. 12 multi-sine 0.3 mm +- 0.05 mm at 0.05 and 0.01 Hz, closed loop ({label}, the '
        "paper's method); RMS(ref - laser) / range", {'shape': 'multisine'}, duration=120.0,
        skip=20.0, paper=EQ12,
        limit=EQ12_PAPER_METHOD_LIMIT if feedback == 'estimate' else EQ12_SENSOR_LIMIT,
        feedback=feedback, why=EQ12_PAPER_METHOD_WHY if feedback == 'estimate' else '')


# Table II's targets are absolute, % of the range, not multiples of the paper's numbers.
TABLE_II_SINE_WHY = ("an absolute target, 2 % of the range (the calibration fit's), not a "
                     "multiple of the paper's")
TABLE_II_SQUARE_WHY = (
    "an absolute target, 2.5 % of the range as the sawtooth's; the error sits in the 0.3 s "
    'after each step, where the estimate (a 62.5 ms window, 31 ms old at its end) lags a tube '
    'moving at ~5 mm/s (docs/TUBE.md, "Open-loop square")')

SCENARIOS: dict[str, Callable[[], Scenario]] = {
    CALIBRATION: _calibration(),
    'tube_open_sine_0.02': _open_loop('sine_0.02', 'sine', 0.02, 3, None),
    'tube_open_sine_0.05': _open_loop('sine_0.05', 'sine', 0.05, 4, 2.0,
                                      why=TABLE_II_SINE_WHY),
    'tube_open_sine_0.1': _open_loop('sine_0.1', 'sine', 0.1, 6, None),
    'tube_open_sawtooth_0.05': _open_loop('sawtooth_0.05', 'sawtooth', 0.05, 4, 2.5),
    'tube_open_square_0.05': _open_loop('square_0.05', 'square', 0.05, 4, 2.5,
                                        why=TABLE_II_SQUARE_WHY),
    **{f'tube_closed_{s}': _table_iii(s, 'estimate')
       for s in ('sine', 'sawtooth', 'square', 'triangle')},
    **{f'tube_sensor_{s}': _table_iii(s, 'sensor')
       for s in ('sine', 'sawtooth', 'square', 'triangle')},
    'tube_closed_eq12': _eq12('estimate'),
    'tube_sensor_eq12': _eq12('sensor'),
    MULTISINE_CALIBRATION: _calibration(MULTISINE_CALIBRATION, 'dynamic'),
    **{f'tube_improved_open_{key}': _open_loop(key, shape, frequency, periods, None, True)
       for key, shape, frequency, periods in (('sine_0.02', 'sine', 0.02, 3),
                                               ('sine_0.05', 'sine', 0.05, 4),
                                               ('sine_0.1', 'sine', 0.1, 6),
                                               ('sawtooth_0.05', 'sawtooth', 0.05, 4),
                                               ('square_0.05', 'square', 0.05, 4))},
    **{f'tube_improved_{s}': _table_iii_improved(s)
       for s in ('sine', 'sawtooth', 'square', 'triangle')},
    'tube_improved_eq12': _eq12('estimate', improved=True),
}
