"""
The stack paper's energy-control scenarios (Fig. 8-10): sliding-mode energy steps, the
energy loop's bandwidth, voltage feed-forward against the converter's hysteresis control.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from de_bringup.analysis import stack as sa
from de_bringup.analysis import stack_figures as sf
from de_bringup.graph.spec import NodeSpec
from de_bringup.scenarios.spec import Check
from de_bringup.scenarios.spec import Scenario
from de_bringup.scenarios.stack_rig import BLOCKED
from de_bringup.scenarios.stack_rig import CONTROLLERS
from de_bringup.scenarios.stack_rig import ENERGY
from de_bringup.scenarios.stack_rig import estimator_node
from de_bringup.scenarios.stack_rig import feedforward_result
from de_bringup.scenarios.stack_rig import figure
from de_bringup.scenarios.stack_rig import figure_bandwidth
from de_bringup.scenarios.stack_rig import FS
from de_bringup.scenarios.stack_rig import kind
from de_bringup.scenarios.stack_rig import setpoint_steps
from de_bringup.scenarios.stack_rig import stack_bench
from de_bringup.scenarios.stack_rig import VOLTAGE


# -- Fig. 8: energy steps, 2PC 8 A / 2PC 4 A / 3PC adaptive, sensor-based and self-sensing --

FIG8_STEPS = (0.0, 0.02, 0.04)
FIG8_ENERGIES = (6.75e-3, 18.75e-3, 12.0e-3)  # J: 1.5, 2.5, 2 kV on 6 nF
# Section 5.3: std of the energy over 50-60 ms, mJ (3PC: not given).
FIG8_PAPER_STD = {('2pc8', 'sensor'): 0.05, ('2pc4', 'sensor'): 0.03,
                  ('2pc8', 'ekf'): 0.3, ('2pc4', 'ekf'): 0.1}
FIG8_STD_WHY = (
    'the two-point spread is the limit cycle on the energy one 50 us decision moves (83 uJ at '
    "4 A, 168 uJ at 8 A) whichever the feedback; the paper's sensor-based 0.03 / 0.05 mJ would "
    'need 3.3-4.5 x less per decision, which its Fig. 9 bandwidths do not allow, so the check '
    'asks for the same order (docs/STACK.md, "Fig. 8 sensor-based baseline")')
# Section 5.3 gives the three-point control's switching, not its spread.
FIG8_3PC_NOTE = ("the paper gives no spread for the 3PC; its claim is the switching: \"more "
                 'than 80 %" (sensor-based) and "30 %" (self-sensing) less than the two-point '
                 'control, against the 2PC runs of docs/RESULTS.md')


def fig8_energy_steps(controller: str, feedback: str, duration: float = 0.06,
                      window: tuple[float, float] = (0.05, 0.06),
                      steps: tuple[float, ...] = FIG8_STEPS,
                      energies: tuple[float, ...] = FIG8_ENERGIES,
                      mechanics: str = 'blocked') -> Scenario:
    """
    Fig. 8: energy steps ``energies`` (J) at ``steps`` (s) under the sliding-mode ``controller`` (a
    key of ``CONTROLLERS``) on ``feedback`` ``sensor`` or ``ekf``, ``mechanics`` ``blocked`` (the
    paper's rig) or ``free``; the true energy's spread over ``window`` (s) against Section 5.3.
    """
    block = 1
    rig = BLOCKED if mechanics == 'blocked' else {}
    est = {'feedback': 'sensor'} if feedback == 'sensor' else {}

    def evaluate(bag: Path) -> dict[str, float]:
        run = sa.read_run(bag)
        metrics = sa.energy_spread(run, *window)
        metrics['switching_frequency'] = sa.switching_frequency(run, *window)
        metrics['switching_frequency_run'] = sa.switching_frequency(run, 0.0, duration)
        for k, t in enumerate(steps):
            metrics[f'settling_time_{k + 1}'] = sa.settling_time(run, t, 0.2e-3) * 1e3
        metrics['blocks_unanswered'] = sa.blocks_unanswered(run)
        metrics['strain_max'] = float(np.max(np.abs(run.truth['strain']))) * 100.0
        figure(bag, f'fig8_{controller}_{feedback}', sf.plot_energy_control, run,
                f'Fig. 8: energy steps, {controller.upper()}, '
                f'{"sensor-based" if feedback == "sensor" else "self-sensing"}, {mechanics}',
                window, FIG8_PAPER_STD.get((controller, feedback)))
        return metrics

    paper = {}
    if (controller, feedback) in FIG8_PAPER_STD:
        paper['energy_std'] = FIG8_PAPER_STD[(controller, feedback)]
    return Scenario(
        name=f'stack_fig8_{controller}_{feedback}' + ('' if mechanics == 'blocked' else '_free'),
        description=f'Fig. 8: energy steps 6.75/18.75/12 mJ, {controller}, '
                    f'{"sensor-based" if feedback == "sensor" else "self-sensing"} '
                    f'feedback, std over {window[0] * 1e3:g}-{window[1] * 1e3:g} ms, '
                    f'{mechanics} transducer',
        nodes=(stack_bench(block, **rig),
               setpoint_steps(ENERGY, list(steps), list(energies), block, 20),
               NodeSpec('ekf_estimator', est),
               NodeSpec('smc_controller', CONTROLLERS[controller])),
        duration=duration, evaluate=evaluate,
        # The paper's spread within a factor 5 (same order), the steps settled within 10 ms.
        checks=tuple([Check('energy_std', high=5 * paper['energy_std'], why=FIG8_STD_WHY)]
                     if paper else [])
        + (Check(f'settling_time_{len(steps)}', high=10.0), Check('blocks_unanswered', 0, 0)),
        paper=paper, paper_note=FIG8_3PC_NOTE if controller == '3pc' else '')


# -- Fig. 9: small-signal bandwidth, 12 mJ +- 2 mJ, logarithmic sweep ------------------------

FIG9_OFFSET, FIG9_AMPLITUDE = 12.0e-3, 2.0e-3  # J (Section 5.3)
FIG9_PAPER_CUTOFF = {'2pc8': 400.0, '3pc': 400.0, '2pc4': 200.0}  # Hz, Section 5.3


def fig9_energy_sweep(controller: str, feedback: str, f0: float = 100.0, f1: float = 1500.0,
                      sweep: float = 0.2, settle: float = 0.015) -> Scenario:
    """
    Fig. 9: a logarithmic sweep of the energy setpoint, 12 +- 2 mJ, ``f0`` to ``f1`` Hz in
    ``sweep`` s, the first ``settle`` s not evaluated; the -3 dB frequency against Section 5.3.
    """
    block = 1
    est = {'feedback': 'sensor'} if feedback == 'sensor' else {}
    duration = sweep

    def evaluate(bag: Path) -> dict[str, float]:
        run = sa.read_run(bag)
        freqs, gains, phases = sa.sweep_bode(run, start=0.0, f0=f0, f1=f1, duration=sweep,
                                             amplitude=FIG9_AMPLITUDE, settle=settle)
        low = gains[np.isfinite(gains)]
        figure_bandwidth(bag, f'fig9_{controller}_{feedback}', freqs, gains,
                          f'Fig. 9: 12 +- 2 mJ sweep, {controller.upper()}, '
                          f'{"sensor-based" if feedback == "sensor" else "self-sensing"}',
                          phases=phases, paper_cutoff=FIG9_PAPER_CUTOFF.get(controller))
        return {'cutoff_frequency': sa.cutoff_frequency(freqs, gains),
                'gain_low_frequency': float(low[0]) if low.size else math.nan,
                'gain_peak': float(np.max(low)) if low.size else math.nan}

    return Scenario(
        name=f'stack_fig9_{controller}_{feedback}',
        description=f'Fig. 9: energy 12 +- 2 mJ, log sweep {f0:g}-{f1:g} Hz in {sweep:g} s '
                    f'(the first {settle * 1e3:g} ms, the charge-up, not evaluated), '
                    f'{controller}, {"sensor-based" if feedback == "sensor" else "self-sensing"}',
        nodes=(stack_bench(block),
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



# -- Fig. 10: voltage feed-forward (3PC, stack Eq. 22) against 30 V hysteresis voltage control

FIG10_STEPS = (0.0, 0.02, 0.04)
FIG10_VOLTAGES = (1500.0, 2500.0, 2000.0)  # V, the voltages of Fig. 8
FIG10_BAND = 30.0  # V: settled when within the hysteresis threshold of the setpoint
# Section 5.4: hysteresis threshold 30 V; the 3PC's delta_S = 4 Delta U_max corresponds to
# v_p ~ 16 V. Read as the largest drop below the setpoint before the control reacts.
FIG10_PAPER_THRESHOLD = {'hysteresis': 30.0, '3pc': 16.0}


def fig10_voltage_feedforward(variant: str, feedback: str = 'ekf', duration: float = 1.5,
                              window: tuple[float, float] = (0.1, 1.5),
                              steps: tuple[float, ...] = FIG10_STEPS,
                              voltages: tuple[float, ...] = FIG10_VOLTAGES) -> Scenario:
    """
    Fig. 10: voltage steps ``voltages`` (V) at ``steps`` (s), then a hold to ``duration``, blocked,
    by the converter's hysteresis control (``variant`` ``hysteresis``) or the 3PC with voltage
    feed-forward (``3pc``, stack Eq. 22, on ``feedback``); the held voltage over ``window``.
    """
    block = 1
    if variant == 'hysteresis':
        control = (NodeSpec('pi_controller', {'feedback': 'none', 'output_min': 0.0,
                                              'output_max': 2500.0, 'sample_time': block / FS}),
                   estimator_node('ekf'))
        name, label = 'stack_fig10_hysteresis', 'converter hysteresis voltage control (30 V)'
    else:
        control = (estimator_node(feedback), NodeSpec('smc_controller', CONTROLLERS['3pc']))
        name = f'stack_fig10_3pc_{feedback}'
        label = f'3PC energy control with voltage feed-forward (stack Eq. 22), {kind(feedback)}'

    def evaluate(bag: Path) -> dict[str, float]:
        run = sa.read_run(bag)
        tr = run.truth
        metrics: dict[str, float] = {}
        for k, t in enumerate(steps):
            metrics[f'settling_time_{k + 1}'] = sa.first_within(
                tr, 'voltage_p', t, voltages[k], FIG10_BAND) * 1e3
        held = sa.window_stats(tr, 'voltage_p', *window)
        target = voltages[-1]
        w = (tr['t'] >= window[0]) & (tr['t'] <= window[1])
        metrics['voltage_mean_error'] = held['mean'] - target
        metrics['voltage_std'] = held['std']
        metrics['voltage_ripple'] = held['p2p']
        metrics['voltage_threshold'] = float(target - np.min(tr['voltage_p'][w]))
        metrics['voltage_overshoot'] = float(np.max(tr['voltage_p'][w]) - target)
        metrics['switching_frequency'] = sa.converter_switching_frequency(run, *window)
        return feedforward_result(
            bag, name.removeprefix('stack_'), run, metrics,
            f'Fig. 10: voltage steps 1.5 / 2.5 / 2 kV, blocked: {label}', ('voltage', 'energy'))

    key = 'hysteresis' if variant == 'hysteresis' else '3pc'
    return Scenario(
        name=name,
        description=f'Fig. 10: voltage steps 1.5/2.5/2 kV then 2 kV held to {duration:g} s, '
                    f'blocked; {label}',
        nodes=(stack_bench(block, **BLOCKED),
               setpoint_steps(VOLTAGE, list(steps), list(voltages), block, 20), *control),
        duration=duration, evaluate=evaluate,
        # every step within the 30 V band within 10 ms ("within a few ms" at 8 A), the
        # threshold of the paper's order (a factor 2; its number is a design value)
        checks=tuple(Check(f'settling_time_{k + 1}', high=10.0) for k in range(len(steps)))
        + (Check('voltage_threshold', 0.5 * FIG10_PAPER_THRESHOLD[key],
                 2.0 * FIG10_PAPER_THRESHOLD[key]), Check('blocks_unanswered', 0, 0)),
        paper={'voltage_threshold': FIG10_PAPER_THRESHOLD[key]})
