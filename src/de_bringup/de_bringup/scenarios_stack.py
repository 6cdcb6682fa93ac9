"""
Scenarios of 001_ecc4d4a109eb0710.txt (DE stack, EKF, sliding-mode control).

Every scenario runs the real node graph in lockstep: ``bench`` (stack on the flyback
converter, 20 kHz), ``ekf_estimator`` (self-sensing, or ``feedback: sensor`` for the paper's
sensor-based comparison), a controller and a setpoint source, plus ``load_profile`` where a
load step is needed. The metrics come from :mod:`de_bringup.stack_analysis`; PNG figures in
the paper's layout are written beside the bag.

Block sizes: the sliding-mode controller decides once per block, and the paper's runs it at
every sample of the 20 kHz DSP; with 1 ms blocks (20 samples) a bang-bang loop on a converter
that moves 3-4 W oscillates by about 1 mJ. So the closed-loop energy scenarios (Fig. 8-9)
run with 1-sample blocks (the paper's timing, about 0.02x real time here); the estimator
scenarios (Fig. 6-7), where the converter's own hysteresis voltage control closes the loop
inside the bench, run with 1 ms blocks.

Choices where the paper is silent (see also the note to the lead):

* Fig. 6: steps of 0.3 s each (1.5 / 2.5 / 2 kV); the paper's time axis is not in the text.
* Fig. 7: 2.2 kV, where Table 1's model gives the paper's 1.9 % unloaded strain; the 2 N load
  is applied from 0.3 s to 0.6 s.
* Fig. 8: energy steps at 0, 20 and 40 ms (6.75, 18.75, 12 mJ: 1.5, 2.5 and 2 kV on 6 nF),
  the spread evaluated over 50-60 ms as in the text. The transducer is *not* blocked: the
  bench has no blocked mode, so the stack deforms (up to about 2.5 % strain).
"""

from __future__ import annotations

import math
from pathlib import Path
import sys
from typing import Callable

import numpy as np

from de_bringup import stack_analysis as sa
from de_bringup.run_graph import NodeSpec
from de_bringup.scenario_spec import Check
from de_bringup.scenario_spec import Scenario

FS = 20000.0  # Hz, f_DSP (Section 5.1)
ENERGY, VOLTAGE = 4, 2  # Setpoint.quantity

def _bench(block_size: int, **extra) -> NodeSpec:
    return NodeSpec('bench', {'transducer': 'stack', 'power_stage': 'flyback',
                              'sample_rate': FS, 'block_size': block_size, 'seed': 0,
                              'lockstep_timeout': 5.0, **extra})


def _steps(quantity: int, times: list[float], values: list[float], block_size: int,
           lead_blocks: int = 4) -> NodeSpec:
    period = block_size / FS
    return NodeSpec('setpoint_waveform', {
        'quantity': quantity, 'shape': 'steps', 'step_times': [float(t) for t in times],
        'step_values': [float(v) for v in values], 'initial': float(values[0]),
        'period': period, 'lead': lead_blocks * period})


def _figure(bag: Path, name: str, plot, run: sa.StackRun, title: str) -> None:
    try:
        plot(run, bag / f'{name}.png', title)
    except Exception as err:  # noqa: BLE001 - a figure must never cost the metrics
        print(f'{name}: figure not written ({type(err).__name__}: {err})', file=sys.stderr)


# -- Fig. 6: voltage steps, no load: self-sensing against the laser -------------------------

FIG6_STEPS = (0.0, 0.3, 0.6)
FIG6_VOLTAGES = (1500.0, 2500.0, 2000.0)


def _fig6(duration: float = 0.9, steps: tuple[float, ...] = FIG6_STEPS) -> Scenario:
    block = 20

    def evaluate(bag: Path) -> dict[str, float]:
        run = sa.read_run(bag)
        metrics: dict[str, float] = {}
        ends = (*steps[1:], duration)
        for k, (t0, t1) in enumerate(zip(steps, ends)):
            tag = f'{FIG6_VOLTAGES[k] / 1000:g}kV'
            e = sa.estimation_errors(run, t1 - 0.4 * (t1 - t0), t1)
            metrics[f'strain_{tag}'] = e['strain']
            metrics[f'strain_estimate_{tag}'] = e['strain_estimate']
            metrics[f'strain_error_{tag}'] = e['strain_error']
        metrics['strain_error_max'] = max(v for n, v in metrics.items()
                                          if n.startswith('strain_error_'))
        _figure(bag, 'fig6_estimation', sa.plot_estimation, run,
                'Fig. 6: voltage steps 1.5 / 2.5 / 2 kV (converter hysteresis control), '
                'self-sensing EKF vs laser')
        return metrics

    return Scenario(
        name='stack_fig6',
        description='Fig. 6: voltage steps 1.5/2.5/2 kV by the converter hysteresis control, '
                    'no load; EKF strain against the laser',
        nodes=(_bench(block), _steps(VOLTAGE, list(steps), list(FIG6_VOLTAGES), block),
               NodeSpec('pi_controller', {'feedback': 'none', 'output_min': 0.0,
                                          'output_max': 2500.0, 'sample_time': block / FS}),
               NodeSpec('ekf_estimator', {})),
        duration=duration, evaluate=evaluate,
        checks=(Check('strain_error_max', high=5.0),),
        # Static strains of Table 1's model (MODEL_NOTES.md); the paper reports "almost no
        # deviations" between the estimators, without numbers.
        paper={})


# -- Fig. 7: 2 N load step at constant voltage ----------------------------------------------

def _fig7(duration: float = 0.9, load_on: float = 0.3, load_off: float = 0.6,
          voltage: float = 2200.0, zeta_high: float = 1.0) -> Scenario:
    block = 20

    def evaluate(bag: Path) -> dict[str, float]:
        run = sa.read_run(bag)
        # the last third of each phase (unloaded, loaded, released): the steady part
        before = sa.estimation_errors(run, load_on * 2 / 3, load_on)
        loaded = sa.estimation_errors(run, load_off - (load_off - load_on) / 3, load_off)
        after = sa.estimation_errors(run, duration - (duration - load_off) / 3, duration)
        _figure(bag, 'fig7_estimation', sa.plot_estimation, run,
                f'Fig. 7: 2 N load step at {voltage:g} V, self-sensing EKF '
                f'(zeta 1e-3 -> {zeta_high:g} above 5 uAs) vs laser / load cell')
        return {
            'strain_unloaded': before['strain'], 'strain_loaded': loaded['strain'],
            'strain_error_unloaded': before['strain_error'],
            'strain_error_loaded': loaded['strain_error'],
            'strain_error_released': after['strain_error'],
            'force_loaded': loaded['force'], 'force_estimate_loaded': loaded['force_estimate'],
            'force_error_loaded': loaded['force_error'],
        }

    suffix = '' if zeta_high == 1.0 else '_zeta_low'
    return Scenario(
        name=f'stack_fig7{suffix}',
        description=f'Fig. 7: {voltage:g} V by the converter hysteresis control, 2 N tensile '
                    f'load {load_on:g}-{load_off:g} s; EKF (zeta_high {zeta_high:g}) strain '
                    'and load against laser and load cell',
        nodes=(_bench(block), _steps(VOLTAGE, [0.0], [voltage], block),
               NodeSpec('pi_controller', {'feedback': 'none', 'output_min': 0.0,
                                          'output_max': 2500.0, 'sample_time': block / FS}),
               NodeSpec('ekf_estimator', {'zeta_high': zeta_high}),
               NodeSpec('load_profile', {'step_times': [load_on, load_off],
                                         'step_values': [2.0, 0.0]})),
        duration=duration, evaluate=evaluate,
        checks=(Check('strain_error_unloaded', high=1.0), Check('strain_error_loaded', high=1.0),
                Check('force_error_loaded', high=4.0)),
        paper={'strain_unloaded': 1.9, 'strain_loaded': 1.1, 'strain_error_unloaded': 1.0,
               'strain_error_loaded': 1.0, 'force_error_loaded': 4.0})


# -- Fig. 8: energy steps, 2PC 8 A / 2PC 4 A / 3PC adaptive, sensor-based and self-sensing --

FIG8_STEPS = (0.0, 0.02, 0.04)
FIG8_ENERGIES = (6.75e-3, 18.75e-3, 12.0e-3)  # J: 1.5, 2.5, 2 kV on 6 nF
CONTROLLERS = {
    '2pc8': {'law': 'two_point', 'adaptive': False, 'peak_current': 8.0},
    '2pc4': {'law': 'two_point', 'adaptive': False, 'peak_current': 4.0},
    '3pc': {'law': 'three_point', 'adaptive': True, 'peak_current': 8.0,
            'peak_current_min': 4.0},
}
# Section 5.3: std of the energy over 50-60 ms, mJ (3PC: not given).
FIG8_PAPER_STD = {('2pc8', 'sensor'): 0.05, ('2pc4', 'sensor'): 0.03,
                  ('2pc8', 'ekf'): 0.3, ('2pc4', 'ekf'): 0.1}


def _fig8(controller: str, feedback: str, duration: float = 0.06,
          window: tuple[float, float] = (0.05, 0.06), steps: tuple[float, ...] = FIG8_STEPS,
          energies: tuple[float, ...] = FIG8_ENERGIES) -> Scenario:
    block = 1
    est = {'feedback': 'sensor'} if feedback == 'sensor' else {}

    def evaluate(bag: Path) -> dict[str, float]:
        run = sa.read_run(bag)
        metrics = sa.energy_spread(run, *window)
        metrics['switching_frequency'] = sa.switching_frequency(run, *window)
        metrics['switching_frequency_run'] = sa.switching_frequency(run, 0.0, duration)
        for k, t in enumerate(steps):
            metrics[f'settling_time_{k + 1}'] = sa.settling_time(run, t, 0.2e-3) * 1e3
        metrics['blocks_unanswered'] = float(run.truth['t'].size - run.command['t'].size)
        _figure(bag, f'fig8_{controller}_{feedback}', sa.plot_energy_control, run,
                f'Fig. 8: energy steps, {controller.upper()}, '
                f'{"sensor-based" if feedback == "sensor" else "self-sensing"}')
        return metrics

    paper = {}
    if (controller, feedback) in FIG8_PAPER_STD:
        paper['energy_std'] = FIG8_PAPER_STD[(controller, feedback)]
    return Scenario(
        name=f'stack_fig8_{controller}_{feedback}',
        description=f'Fig. 8: energy steps 6.75/18.75/12 mJ, {controller}, '
                    f'{"sensor-based" if feedback == "sensor" else "self-sensing"} '
                    f'feedback, std over {window[0] * 1e3:g}-{window[1] * 1e3:g} ms',
        nodes=(_bench(block), _steps(ENERGY, list(steps), list(energies), block, 20),
               NodeSpec('ekf_estimator', est),
               NodeSpec('smc_controller', CONTROLLERS[controller])),
        duration=duration, evaluate=evaluate,
        # The paper's spread within a factor 5 (same order), the steps settled within 10 ms.
        checks=tuple([Check('energy_std', high=5 * paper['energy_std'])] if paper else [])
        + (Check(f'settling_time_{len(steps)}', high=10.0), Check('blocks_unanswered', 0, 0)),
        paper=paper)


# -- Fig. 9: small-signal bandwidth, 12 mJ +- 2 mJ, logarithmic sweep ------------------------

FIG9_OFFSET, FIG9_AMPLITUDE = 12.0e-3, 2.0e-3  # J (Section 5.3)
FIG9_PAPER_CUTOFF = {'2pc8': 400.0, '3pc': 400.0, '2pc4': 200.0}  # Hz, Section 5.3


def _fig9(controller: str, feedback: str, f0: float = 100.0, f1: float = 1500.0,
          sweep: float = 0.2, settle: float = 0.015) -> Scenario:
    block = 1
    est = {'feedback': 'sensor'} if feedback == 'sensor' else {}
    duration = sweep

    def evaluate(bag: Path) -> dict[str, float]:
        run = sa.read_run(bag)
        freqs, gains = sa.sweep_response(run, start=0.0, f0=f0, f1=f1, duration=sweep,
                                         amplitude=FIG9_AMPLITUDE, settle=settle)
        low = gains[np.isfinite(gains)]
        _figure_bandwidth(bag, f'fig9_{controller}_{feedback}', freqs, gains,
                          f'Fig. 9: 12 +- 2 mJ sweep, {controller.upper()}, '
                          f'{"sensor-based" if feedback == "sensor" else "self-sensing"}')
        return {'cutoff_frequency': sa.cutoff_frequency(freqs, gains),
                'gain_low_frequency': float(low[0]) if low.size else math.nan,
                'gain_peak': float(np.max(low)) if low.size else math.nan}

    return Scenario(
        name=f'stack_fig9_{controller}_{feedback}',
        description=f'Fig. 9: energy 12 +- 2 mJ, log sweep {f0:g}-{f1:g} Hz in {sweep:g} s '
                    f'(the first {settle * 1e3:g} ms, the charge-up, not evaluated), '
                    f'{controller}, {"sensor-based" if feedback == "sensor" else "self-sensing"}',
        nodes=(_bench(block),
               NodeSpec('setpoint_waveform', {
                   'quantity': ENERGY, 'shape': 'sweep', 'offset': FIG9_OFFSET,
                   'amplitude': FIG9_AMPLITUDE, 'sweep_start': f0, 'sweep_end': f1,
                   'sweep_duration': sweep, 'sweep_method': 'logarithmic',
                   'period': block / FS, 'lead': 20 * block / FS}),
               NodeSpec('ekf_estimator', est),
               NodeSpec('smc_controller', CONTROLLERS[controller])),
        duration=duration, evaluate=evaluate,
        # Within a factor 2 of the paper's -3 dB frequency.
        checks=(Check('cutoff_frequency', 0.5 * FIG9_PAPER_CUTOFF[controller],
                      2.0 * FIG9_PAPER_CUTOFF[controller]),),
        paper={'cutoff_frequency': FIG9_PAPER_CUTOFF[controller]})


def _figure_bandwidth(bag: Path, name: str, freqs, gains, title: str) -> None:
    try:
        sa.plot_bandwidth(freqs, gains, bag / f'{name}.png', title)
    except Exception as err:  # noqa: BLE001 - a figure must never cost the metrics
        print(f'{name}: figure not written ({type(err).__name__}: {err})', file=sys.stderr)


# -- the load source -------------------------------------------------------------------------

SCENARIOS: dict[str, Callable[[], Scenario]] = {
    'stack_fig6': _fig6,
    'stack_fig7': _fig7,
    'stack_fig7_zeta_low': lambda: _fig7(zeta_high=1.0e-3),
}
for _c in CONTROLLERS:
    for _f in ('sensor', 'ekf'):
        SCENARIOS[f'stack_fig8_{_c}_{_f}'] = (lambda c=_c, f=_f: _fig8(c, f))
        SCENARIOS[f'stack_fig9_{_c}_{_f}'] = (lambda c=_c, f=_f: _fig9(c, f))
# The stack paper's flagship closed loop, for the main job: self-sensing energy control
# (EKF + three-point SMC with adaptive peak current) on the energy steps of Fig. 8.
FLAGSHIP = ('stack_fig8_3pc_ekf',)
