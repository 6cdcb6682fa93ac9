"""
Scenarios of 000_5ecb031110125d4a.txt: the tubular DEA on the HVA, FFT self-sensing, PI control.

Graph: ``bench`` (tube/hva, 1024 Hz, 32-sample blocks, 32 Hz 100 V probe) -> ``fft_estimator``
-> ``pi_controller`` <- ``setpoint_waveform``. Open-loop runs (calibration, Table II) drive
the amplifier with a VOLTAGE waveform through ``pi_controller`` with ``feedback: none``;
closed-loop runs (Table III, Eq. 12) track a displacement waveform on the self-sensed
displacement (``feedback: estimate``) or, as the sensor-based baseline, on the laser
(``feedback: sensor``). Every run but the calibration uses the sensing model fitted by the
calibration run (``calibrated``), run first unless a calibration file is given.

Each run is several periods long and is judged after its first period (``SKIP``): the error
tables describe the periodic regime, the first period starts from rest.
"""

from __future__ import annotations

from pathlib import Path
from typing import Callable

from de_bringup.calibrate_tool import calibrate
from de_bringup.run_graph import NodeSpec
from de_bringup.scenario_spec import Check
from de_bringup.scenario_spec import Scenario
from de_bringup.tube_analysis import load_samples
from de_bringup.tube_analysis import load_tube_run
from de_bringup.tube_analysis import plot_tube_run
from de_bringup.tube_analysis import self_sensing_error
from de_bringup.tube_analysis import tracking_error

SAMPLE_RATE = 1024.0
BLOCK_SIZE = 32
# The calibration and the runs judged with its model see different noise (seeds 0 and 1).
BENCH = {'transducer': 'tube', 'power_stage': 'hva', 'sample_rate': SAMPLE_RATE,
         'block_size': BLOCK_SIZE, 'seed': 1}
CALIBRATION_BENCH = {**BENCH, 'seed': 0}
SETPOINT_GRID = {'period': BLOCK_SIZE / SAMPLE_RATE}
CALIBRATION = 'tube_calibration'
# PI gains on displacement (the paper tuned by hand and gives none): see pi.py.
PI_GAINS = {'kp': 3.0e6, 'ki': 2.0e7}
VOLTAGE, DISPLACEMENT = 2, 0  # de_interfaces/Setpoint quantities

# Paper values: Table II (open loop) and Table III / Sec. IV (closed loop), error %.
TABLE_II = {'sine_0.02': 3.16, 'sine_0.05': 0.96, 'sine_0.1': 4.4, 'sawtooth_0.05': 1.93,
            'square_0.05': 0.93}
TABLE_III = {'sine': 3.0, 'sawtooth': 3.55, 'square': 2.6, 'triangle': 1.24}
EQ12 = 1.19


def _open_loop_nodes(shape: str, frequency: float,
                     bench: dict = BENCH) -> tuple[NodeSpec, ...]:
    waveform = {'quantity': VOLTAGE, 'shape': shape, 'minimum': 0.0, 'maximum': 2000.0,
                'frequency': frequency, **SETPOINT_GRID}
    return (NodeSpec('bench', bench), NodeSpec('fft_estimator', {}),
            NodeSpec('pi_controller', {'feedback': 'none'}),
            NodeSpec('setpoint_waveform', waveform))


def _closed_loop_nodes(waveform: dict, feedback: str) -> tuple[NodeSpec, ...]:
    return (NodeSpec('bench', BENCH), NodeSpec('fft_estimator', {}),
            NodeSpec('pi_controller', {'feedback': feedback, 'quantity': 'displacement',
                                       **PI_GAINS}),
            NodeSpec('setpoint_waveform', {'quantity': DISPLACEMENT, **waveform,
                                           **SETPOINT_GRID}))


def _calibration() -> Scenario:
    frequency, periods = 0.05, 4
    skip = 1.0 / frequency

    def evaluate(bag: Path) -> dict[str, float]:
        cal = calibrate(bag, bag / 'calibration.yaml', skip=skip, degree=3, length=0.110,
                        plot=bag / 'fig6_calibration.png')
        run = load_tube_run(bag)
        plot_tube_run(run, bag / 'calibration.png', 'calibration: 0.05 Hz sine, 0-2 kV',
                      closed_loop=False, samples=load_samples(bag))
        lo, hi = cal.model.capacitance_range
        return {'fit_error_percent': cal.fit_error, 'blocks_fitted': float(cal.n_points),
                'capacitance_min_pF': lo * 1e12, 'capacitance_max_pF': hi * 1e12,
                'displacement_range_mm': float(
                    (run.laser[run.after(skip)].max() - run.laser[run.after(skip)].min()) * 1e3)}

    return Scenario(
        name=CALIBRATION,
        description='open loop 0.05 Hz sine 0-2 kV; cubic z = f(C) fitted (Eq. 10, Fig. 6) '
                    'and written to calibration.yaml',
        nodes=_open_loop_nodes('sine', frequency, CALIBRATION_BENCH),
        duration=periods / frequency, evaluate=evaluate,
        checks=(Check('fit_error_percent', high=2.0),))


def _open_loop(key: str, shape: str, frequency: float, periods: int,
               limit: float | None) -> Callable[[], Scenario]:
    skip = 1.0 / frequency

    def build() -> Scenario:
        def evaluate(bag: Path) -> dict[str, float]:
            run = load_tube_run(bag)
            plot_tube_run(run, bag / 'signals.png',
                          f'open loop {shape} {frequency:g} Hz, 0-2 kV (Table II)',
                          closed_loop=False, samples=load_samples(bag))
            return {'error_percent': self_sensing_error(run, skip)}

        checks = () if limit is None else (Check('error_percent', high=limit),)
        return Scenario(
            name=f'tube_open_{key}',
            description=f'Table II: open loop {shape} {frequency:g} Hz 0-2 kV; RMS(laser - '
                        'self-sensed) / range',
            nodes=_open_loop_nodes(shape, frequency), duration=periods / frequency,
            evaluate=evaluate, checks=checks, paper={'error_percent': TABLE_II[key]},
            calibrated=('fft_estimator',), calibration=CALIBRATION)

    return build


def _closed_loop(name: str, description: str, waveform: dict, duration: float, skip: float,
                 paper: float, limit: float, feedback: str) -> Callable[[], Scenario]:
    def build() -> Scenario:
        def evaluate(bag: Path) -> dict[str, float]:
            run = load_tube_run(bag)
            plot_tube_run(run, bag / 'signals.png', description, closed_loop=True,
                          samples=load_samples(bag))
            return {'error_percent': tracking_error(run, skip),
                    'self_sensing_error_percent': self_sensing_error(run, skip)}

        return Scenario(
            name=name, description=description,
            nodes=_closed_loop_nodes(waveform, feedback), duration=duration, evaluate=evaluate,
            checks=(Check('error_percent', high=limit),), paper={'error_percent': paper},
            calibrated=('fft_estimator',), calibration=CALIBRATION)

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


def _eq12(feedback: str) -> Callable[[], Scenario]:
    label = 'self-sensing' if feedback == 'estimate' else 'sensor-based'
    prefix = 'tube_closed' if feedback == 'estimate' else 'tube_sensor'
    return _closed_loop(
        f'{prefix}_eq12',
        f'Eq. 12 multi-sine 0.3 mm +- 0.05 mm at 0.05 and 0.01 Hz, closed loop ({label}); '
        'RMS(ref - laser) / range', {'shape': 'multisine'}, duration=120.0, skip=20.0,
        paper=EQ12, limit=1.5, feedback=feedback)


SCENARIOS: dict[str, Callable[[], Scenario]] = {
    CALIBRATION: _calibration,
    'tube_open_sine_0.02': _open_loop('sine_0.02', 'sine', 0.02, 3, None),
    'tube_open_sine_0.05': _open_loop('sine_0.05', 'sine', 0.05, 4, 2.0),
    'tube_open_sine_0.1': _open_loop('sine_0.1', 'sine', 0.1, 6, None),
    'tube_open_sawtooth_0.05': _open_loop('sawtooth_0.05', 'sawtooth', 0.05, 4, 2.5),
    'tube_open_square_0.05': _open_loop('square_0.05', 'square', 0.05, 4, 2.5),
    **{f'tube_closed_{s}': _table_iii(s, 'estimate')
       for s in ('sine', 'sawtooth', 'square', 'triangle')},
    **{f'tube_sensor_{s}': _table_iii(s, 'sensor')
       for s in ('sine', 'sawtooth', 'square', 'triangle')},
    'tube_closed_eq12': _eq12('estimate'),
    'tube_sensor_eq12': _eq12('sensor'),
}
