"""
Scenarios of 001_ecc4d4a109eb0710.txt (DE stack, EKF, sliding-mode control).

Every scenario runs the real node graph in lockstep: ``bench`` (stack on the flyback
converter, 20 kHz), ``ekf_estimator`` (self-sensing, or ``feedback: sensor`` for the paper's
sensor-based comparison), a controller and a setpoint source, plus ``load_profile`` where a
load step is needed. The metrics come from :mod:`de_bringup.analysis.stack`; PNG figures in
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
  is applied from 0.3 s to 0.6 s. ``stack_fig7_charge_state`` is the same run with the EKF's
  ``estimator_variant: charge_state`` (the charge a fifth state, issue 15).
* Fig. 8: energy steps at 0, 20 and 40 ms (6.75, 18.75, 12 mJ: 1.5, 2.5 and 2 kV on 6 nF),
  the spread evaluated over 50-60 ms as in the text, on the blocked transducer (bench
  ``mechanics: blocked`` at 0 strain, as the paper's rig); ``stack_fig8_*_free`` are the same
  runs on the free stack (which deforms up to about 2.5 %), for comparison.
* Fig. 10: the voltages of Fig. 8 (1.5 / 2.5 / 2 kV at 0 / 20 / 40 ms), blocked like Fig. 8
  (the text compares it with Fig. 8), then 2 kV held to 1.5 s: with tau_p = 24 s the leakage
  takes 0.36 s to drain 30 V, so the hysteresis thresholds (30 V against the 3PC's ~16 V)
  only show over a long hold. The baseline is the converter's own hysteresis voltage control
  (``pi_controller`` open loop, VOLTAGE commands); the SMC runs 3PC with VOLTAGE setpoints
  (stack Eq. 22). All at 1-sample blocks.
* Fig. 11: strain setpoints 1 / 2 / 1.5 % at 0 / 30 / 60 ms, free, no load, 3PC (stack Eq. 20),
  from rest pre-charged to 1 kV (``PRECHARGE``: the paper keeps a charge q_p,min applied).
  Fig. 12: 1 % held, a 0.5 N tensile load from 30 to 80 ms (``load_profile``).
* Fig. 13: force setpoints 1.4 / 3.9 / 2.5 N at 0 / 20 / 40 ms (the blocking forces
  2 U / z_0 of Fig. 8's energies), blocked, 2PC 8 A / 2PC 4 A / 3PC (stack Eq. 21).
  Fig. 14: 2 N held, the drive steps the strain 0 -> 1 % at 30 ms (``mechanics:
  position``, critically damped drive, tau_d = 1 ms: 10-90 % in 3.4 ms), 3PC.
"""

from __future__ import annotations

import math
from pathlib import Path
import sys
from typing import Callable

import numpy as np

from de_bringup.analysis import stack as sa
from de_bringup.graph.spec import NodeSpec
from de_bringup.scenarios.spec import Check
from de_bringup.scenarios.spec import Scenario

FS = 20000.0  # Hz, f_DSP (Section 5.1)
ENERGY, VOLTAGE, STRAIN, FORCE = 4, 2, 1, 3  # Setpoint.quantity
BLOCKED = {'mechanics': 'blocked', 'blocked_strain': 0.0}  # the paper's blocked rig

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


def _figure(bag: Path, name: str, plot, run: sa.StackRun, title: str, *panels) -> None:
    """``plot(run, BAG/NAME.png, title, *panels)``: a failed figure is said on stderr."""
    try:
        plot(run, bag / f'{name}.png', title, *panels)
    except Exception as err:  # noqa: BLE001 - a figure must never cost the metrics
        print(f'{name}: figure not written ({type(err).__name__}: {err})', file=sys.stderr)


# -- Fig. 6: voltage steps, no load: self-sensing against the laser -------------------------

FIG6_STEPS = (0.0, 0.3, 0.6)
FIG6_VOLTAGES = (1500.0, 2500.0, 2000.0)


def fig6_voltage_steps(duration: float = 0.9,
                       steps: tuple[float, ...] = FIG6_STEPS) -> Scenario:
    """
    The Fig. 6 scenario: the converter's hysteresis control steps the voltage, no load; the
    EKF's strain is judged against the laser.

    :param duration: sim time, s.
    :param steps: times of the 1.5 / 2.5 / 2 kV steps, s.
    """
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

def fig7_load_step(duration: float = 0.9, load_on: float = 0.3, load_off: float = 0.6,
                   voltage: float = 2200.0, zeta_high: float = 1.0,
                   feedback: str = 'ekf', variant: str = 'paper') -> Scenario:
    """
    The Fig. 7 scenario: a 2 N tensile load step at constant voltage; the estimated strain and
    load are judged against the laser and the load cell.

    The paper's numbers under the load belong to the sensor-based filter (stack paper line
    372: "The sensor-based filter estimates the strain as well as the load force with errors
    less than |err_eps| <= 1 % and |err_F| <= 4 %"); of the self-sensing one it says that
    zeta = 1e-3 estimates strain and force "with errors below |err_eps| <= 1 % before the load
    is applied and after it is released" but too slowly under the load, and that zeta = 1
    follows the load but its "noise suppression ... is not sufficient": no number for the
    self-sensing error under the load. Our checks keep <= 1 % there (issue 15's target).
    The sensor-based run's strain is the laser's, so its strain errors are 0 by construction:
    they are shown beside the paper's number, not checked.

    :param duration: sim time, s.
    :param load_on: when the load is applied, s.
    :param load_off: when it is released, s.
    :param voltage: the held voltage, V.
    :param zeta_high: the EKF's zeta above the charge threshold (1e-3: the low variant).
    :param feedback: ``ekf`` (self-sensing) or ``sensor`` (the paper's sensor-based filter:
        strain from the laser, load from stack Eq. 19; ``zeta_high`` and ``variant`` unused).
    :param variant: the self-sensing EKF, the node's ``estimator_variant``: ``paper`` (the
        charge integrated from the current) or ``charge_state`` (the charge a fifth state,
        :class:`de_self_sensing.charge_state_ekf.ChargeStateEkf`).
    """
    block = 20

    def evaluate(bag: Path) -> dict[str, float]:
        run = sa.read_run(bag)
        # the last third of each phase (unloaded, loaded, released): the steady part
        before = sa.estimation_errors(run, load_on * 2 / 3, load_on)
        loaded = sa.estimation_errors(run, load_off - (load_off - load_on) / 3, load_off)
        after = sa.estimation_errors(run, duration - (duration - load_off) / 3, duration)
        _figure(bag, 'fig7_estimation', sa.plot_estimation, run,
                f'Fig. 7: 2 N load step at {voltage:g} V, {filter_label} vs laser / load cell')
        # The transient, the paper's point for zeta: how fast the load estimate follows the
        # 2 N step (90 % of the load cell's loaded mean), and its mean error over the first
        # 50 ms after the step and after the release, relative to the load.
        f_on = loaded['force']
        rise = sa.rise_time(run.estimate, 'load_force', load_on, 0.0, f_on)
        fall = sa.rise_time(run.estimate, 'load_force', load_off, f_on, 0.0)
        transient = _mean_abs_error(run, load_on, load_on + 0.05, f_on)
        transient_off = _mean_abs_error(run, load_off, load_off + 0.05, 0.0)
        return {
            'force_rise_time': rise * 1e3, 'force_fall_time': fall * 1e3,
            'force_error_transient': transient / abs(f_on) * 100.0,
            'force_error_transient_release': transient_off / abs(f_on) * 100.0,
            'strain_unloaded': before['strain'], 'strain_loaded': loaded['strain'],
            'strain_error_unloaded': before['strain_error'],
            'strain_error_loaded': loaded['strain_error'],
            'strain_error_released': after['strain_error'],
            'force_loaded': loaded['force'], 'force_estimate_loaded': loaded['force_estimate'],
            'force_error_loaded': loaded['force_error'],
        }

    sensor = feedback == 'sensor'
    charge_state = variant == 'charge_state'
    if sensor:
        suffix, filter_label = '_sensor', 'sensor-based filter'
        estimator = NodeSpec('ekf_estimator', {'feedback': 'sensor'})
        # stack paper line 372, the sensor-based filter under the load
        paper = {'strain_unloaded': 1.9, 'strain_loaded': 1.1, 'strain_error_loaded': 1.0,
                 'force_error_loaded': 4.0}
    else:
        suffix = ('' if zeta_high == 1.0 else '_zeta_low') + (
            '_charge_state' if charge_state else '')
        filter_label = (f'self-sensing EKF{", charge state," if charge_state else ""} '
                        f'(zeta 1e-3 -> {zeta_high:g} above 5 uAs)')
        estimator = NodeSpec('ekf_estimator', {'zeta_high': zeta_high, **(
            {'estimator_variant': 'charge_state'} if charge_state else {})})
        # stack paper line 372: "<= 1 %" before the load and after its release is said of
        # zeta = 1e-3 only; under the load the paper gives no self-sensing number
        paper = {'strain_unloaded': 1.9, 'strain_loaded': 1.1}
        if zeta_high != 1.0:
            paper.update(strain_error_unloaded=1.0, strain_error_released=1.0)
    return Scenario(
        name=f'stack_fig7{suffix}',
        description=f'Fig. 7: {voltage:g} V by the converter hysteresis control, 2 N tensile '
                    f'load {load_on:g}-{load_off:g} s; '
                    + ('sensor-based filter (laser strain, stack Eq. 19 load)' if sensor
                       else f'EKF (zeta_high {zeta_high:g}'
                       + (', charge as a fifth state' if charge_state else '') + ')')
                    + ' strain and load against laser and load cell'
                    + ('; the strain is the laser reading, so its strain errors are 0 by '
                       'construction: shown, not checked' if sensor else ''),
        nodes=(_bench(block), _steps(VOLTAGE, [0.0], [voltage], block),
               NodeSpec('pi_controller', {'feedback': 'none', 'output_min': 0.0,
                                          'output_max': 2500.0, 'sample_time': block / FS}),
               estimator,
               NodeSpec('load_profile', {'step_times': [load_on, load_off],
                                         'step_values': [2.0, 0.0]})),
        duration=duration, evaluate=evaluate,
        checks=((() if sensor else (Check('strain_error_unloaded', high=1.0),
                                    Check('strain_error_loaded', high=1.0)))
                + (Check('force_error_loaded', high=4.0),))
        # zeta = 1 after the charge threshold: "the influence of the load is accurately
        # estimated"; we ask the estimate to reach 90 % of the step within 20 ms.
        + ((Check('force_rise_time', high=20.0),) if zeta_high == 1.0 and not sensor else ()),
        paper=paper)


def _mean_abs_error(run: sa.StackRun, t0: float, t1: float, force: float) -> float:
    """Mean |F_hat - force| of the load estimate in ``[t0, t1]``, N."""
    t = run.estimate['t']
    w = (t >= t0) & (t <= t1)
    return float(np.mean(np.abs(run.estimate['load_force'][w] - force))) if np.any(w) else (
        math.nan)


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


def fig8_energy_steps(controller: str, feedback: str, duration: float = 0.06,
                      window: tuple[float, float] = (0.05, 0.06),
                      steps: tuple[float, ...] = FIG8_STEPS,
                      energies: tuple[float, ...] = FIG8_ENERGIES,
                      mechanics: str = 'blocked') -> Scenario:
    """
    The Fig. 8 scenario: energy steps under sliding-mode control; the energy's spread over
    ``window`` is judged against Section 5.3.

    :param controller: a key of ``CONTROLLERS`` (``2pc8``, ``2pc4``, ``3pc``).
    :param feedback: ``sensor`` (the paper's sensor-based comparison) or ``ekf``.
    :param duration: sim time, s.
    :param window: where the spread is evaluated, s.
    :param steps: times of the energy steps, s.
    :param energies: the energy setpoints, J.
    :param mechanics: ``blocked`` (the paper's rig) or ``free``.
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
        _figure(bag, f'fig8_{controller}_{feedback}', sa.plot_energy_control, run,
                f'Fig. 8: energy steps, {controller.upper()}, '
                f'{"sensor-based" if feedback == "sensor" else "self-sensing"}, {mechanics}')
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
        nodes=(_bench(block, **rig), _steps(ENERGY, list(steps), list(energies), block, 20),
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


def fig9_energy_sweep(controller: str, feedback: str, f0: float = 100.0, f1: float = 1500.0,
                      sweep: float = 0.2, settle: float = 0.015) -> Scenario:
    """
    The Fig. 9 scenario: a logarithmic sweep of the energy setpoint, 12 +- 2 mJ; the -3 dB
    frequency is judged against Section 5.3.

    :param controller: a key of ``CONTROLLERS``.
    :param feedback: ``sensor`` or ``ekf``.
    :param f0: sweep start, Hz.
    :param f1: sweep end, Hz.
    :param sweep: sweep duration (the run's sim time), s.
    :param settle: the first part, the charge-up, not evaluated, s.
    """
    block = 1
    est = {'feedback': 'sensor'} if feedback == 'sensor' else {}
    duration = sweep

    def evaluate(bag: Path) -> dict[str, float]:
        run = sa.read_run(bag)
        freqs, gains, phases = sa.sweep_bode(run, start=0.0, f0=f0, f1=f1, duration=sweep,
                                             amplitude=FIG9_AMPLITUDE, settle=settle)
        low = gains[np.isfinite(gains)]
        _figure_bandwidth(bag, f'fig9_{controller}_{feedback}', freqs, gains,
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


def _figure_bandwidth(bag: Path, name: str, freqs, gains, title: str, **kwargs) -> None:
    try:
        sa.plot_bandwidth(freqs, gains, bag / f'{name}.png', title, **kwargs)
    except Exception as err:  # noqa: BLE001 - a figure must never cost the metrics
        print(f'{name}: figure not written ({type(err).__name__}: {err})', file=sys.stderr)


def _estimator(feedback: str, **extra) -> NodeSpec:
    return NodeSpec('ekf_estimator',
                    {**({'feedback': 'sensor'} if feedback == 'sensor' else {}), **extra})


def _kind(feedback: str) -> str:
    return 'sensor-based' if feedback == 'sensor' else 'self-sensing'


def _feedforward_result(bag: Path, name: str, run: sa.StackRun, metrics: dict[str, float],
                        title: str, panels: tuple[str, ...]) -> dict[str, float]:
    """
    The end of a Fig. 10-14 evaluation: ``metrics`` plus the blocks the controller left
    unanswered (the last metric), after the figure in the feed-forward layout is written.
    """
    metrics['blocks_unanswered'] = sa.blocks_unanswered(run)
    _figure(bag, name, sa.plot_feedforward, run, title, panels)
    return metrics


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
    The Fig. 10 scenario: voltage steps then a long hold, blocked, by the converter's
    hysteresis voltage control or by the 3PC with voltage feed-forward (stack Eq. 22).

    :param variant: ``hysteresis`` or ``3pc``.
    :param feedback: ``sensor`` or ``ekf`` (3PC only).
    :param duration: sim time, s.
    :param window: where the held voltage is evaluated, s.
    :param steps: times of the voltage steps, s.
    :param voltages: the voltage setpoints, V.
    """
    block = 1
    if variant == 'hysteresis':
        control = (NodeSpec('pi_controller', {'feedback': 'none', 'output_min': 0.0,
                                              'output_max': 2500.0, 'sample_time': block / FS}),
                   _estimator('ekf'))
        name, label = 'stack_fig10_hysteresis', 'converter hysteresis voltage control (30 V)'
    else:
        control = (_estimator(feedback), NodeSpec('smc_controller', CONTROLLERS['3pc']))
        name = f'stack_fig10_3pc_{feedback}'
        label = f'3PC energy control with voltage feed-forward (stack Eq. 22), {_kind(feedback)}'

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
        return _feedforward_result(
            bag, name.removeprefix('stack_'), run, metrics,
            f'Fig. 10: voltage steps 1.5 / 2.5 / 2 kV, blocked: {label}', ('voltage', 'energy'))

    key = 'hysteresis' if variant == 'hysteresis' else '3pc'
    return Scenario(
        name=name,
        description=f'Fig. 10: voltage steps 1.5/2.5/2 kV then 2 kV held to {duration:g} s, '
                    f'blocked; {label}',
        nodes=(_bench(block, **BLOCKED),
               _steps(VOLTAGE, list(steps), list(voltages), block, 20), *control),
        duration=duration, evaluate=evaluate,
        # every step within the 30 V band within 10 ms ("within a few ms" at 8 A), the
        # threshold of the paper's order (a factor 2; its number is a design value)
        checks=tuple(Check(f'settling_time_{k + 1}', high=10.0) for k in range(len(steps)))
        + (Check('voltage_threshold', 0.5 * FIG10_PAPER_THRESHOLD[key],
                 2.0 * FIG10_PAPER_THRESHOLD[key]), Check('blocks_unanswered', 0, 0)),
        paper={'voltage_threshold': FIG10_PAPER_THRESHOLD[key]})


# -- Fig. 11 / 12: strain feed-forward (3PC, stack Eq. 20), steps and a 0.5 N load ---------------

FIG11_STEPS = (0.0, 0.03, 0.06)
FIG11_STRAINS = (0.01, 0.02, 0.015)
FIG12_LOAD = (0.03, 0.08, 0.5)  # on (s), off (s), force (N): Section 5.5
FIG12_BAND = 0.0005  # 0.05 % strain (5 % of the 1 % setpoint, 10x the laser noise)
# V: the strain runs start at rest pre-charged to q_p = 6 uC (> 5 uAs, zeta = 1 from the
# start): "a certain amount of charge q_p,min is always applied" (Section 3). From 0 C the
# EKF's first milliseconds (strain and load unobservable, stack Eq. 15) give a load estimate of a
# few N, stack Eq. (20) then clips U* to 0, the converter never charges, and the estimate stays.
PRECHARGE = 1000.0
# s: settling judged on the strain averaged over one period of the loop's ~400 Hz limit cycle
SMOOTH = 2.5e-3


def fig11_strain_steps(feedback: str, duration: float = 0.09,
                       steps: tuple[float, ...] = FIG11_STEPS,
                       strains: tuple[float, ...] = FIG11_STRAINS,
                       precharge: float = PRECHARGE) -> Scenario:
    """
    The Fig. 11 scenario: strain setpoint steps (3PC with strain feed-forward, stack Eq. 20), free,
    no load, from rest pre-charged.

    :param feedback: ``sensor`` or ``ekf``.
    :param duration: sim time, s.
    :param steps: times of the strain steps, s.
    :param strains: the strain setpoints, 1.
    :param precharge: the stack's voltage at rest, V.
    """
    block = 1

    def evaluate(bag: Path) -> dict[str, float]:
        run = sa.read_run(bag)
        tr = run.truth
        metrics: dict[str, float] = {}
        ends = (*steps[1:], duration)
        mean = sa.moving_average(tr, 'strain', SMOOTH)
        metrics['strain_initial'] = float(tr['strain'][0]) * 100.0
        for k, (t, t_end) in enumerate(zip(steps, ends)):
            before = float(tr['strain'][0]) if k == 0 else strains[k - 1]
            band = 0.1 * abs(strains[k] - before)
            metrics[f'rise_time_{k + 1}'] = sa.rise_time(tr, 'strain', t, before,
                                                        strains[k]) * 1e3
            # the centred mean is judged up to half its width before the next step
            metrics[f'settling_time_{k + 1}'] = sa.recovery_time(
                mean, 'strain', t, t_end - 0.5 * SMOOTH, strains[k], band) * 1e3
            end = sa.window_stats(tr, 'strain', t_end - 0.01, t_end)
            metrics[f'strain_error_{k + 1}'] = (end['mean'] - strains[k]) * 100.0
            metrics[f'strain_ripple_{k + 1}'] = end['p2p'] * 100.0
        return _feedforward_result(
            bag, f'fig11_3pc_{feedback}', run, metrics,
            f'Fig. 11: strain steps 1 / 2 / 1.5 %, no load, 3PC, {_kind(feedback)}',
            ('strain', 'voltage', 'force'))

    n = len(steps)
    return Scenario(
        name=f'stack_fig11_3pc_{feedback}',
        description='Fig. 11: strain setpoints 1/2/1.5 % (stack Eq. 20), free, no load, from rest '
                    f'at {precharge:g} V, 3PC, {_kind(feedback)}',
        nodes=(_bench(block, initial_voltage=precharge),
               _steps(STRAIN, list(steps), list(strains), block, 20),
               _estimator(feedback, initial_voltage=precharge),
               NodeSpec('smc_controller', CONTROLLERS['3pc'])),
        duration=duration, evaluate=evaluate,
        # "adjusted within a few milliseconds": 90 % of each step within 5 ms, the mean
        # within 10 % of the step within 15 ms; the end of each phase within 0.1 % strain
        # and, as the paper shows no oscillation, its peak-to-peak below 0.1 % strain
        checks=tuple(Check(f'rise_time_{k + 1}', high=5.0) for k in range(n))
        + tuple(Check(f'settling_time_{k + 1}', high=15.0) for k in range(n))
        + tuple(Check(f'strain_error_{k + 1}', -0.1, 0.1) for k in range(n))
        + tuple(Check(f'strain_ripple_{k + 1}', high=0.1) for k in range(n))
        + (Check('blocks_unanswered', 0, 0),),
        paper={})


def fig12_strain_under_load(feedback: str, duration: float = 0.13, strain: float = 0.01,
                            load: tuple[float, float, float] = FIG12_LOAD,
                            precharge: float = PRECHARGE) -> Scenario:
    """
    The Fig. 12 scenario: a strain setpoint held (stack Eq. 20 with the estimated load) while a
    tensile load is applied and released, free, 3PC.

    :param feedback: ``sensor`` or ``ekf``.
    :param duration: sim time, s.
    :param strain: the strain setpoint, 1.
    :param load: on (s), off (s), force (N).
    :param precharge: the stack's voltage at rest, V.
    """
    block = 1
    t_on, t_off, force = load

    def evaluate(bag: Path) -> dict[str, float]:
        run = sa.read_run(bag)
        tr = run.truth
        metrics: dict[str, float] = {}
        mean = sa.moving_average(tr, 'strain', SMOOTH)
        for tag, t0, t1 in (('on', t_on, t_off), ('off', t_off, duration)):
            # the centred mean is judged up to half its width before the next load step
            w = (tr['t'] >= t0) & (tr['t'] <= t1 - 0.5 * SMOOTH)
            metrics[f'deviation_{tag}'] = float(np.max(np.abs(mean['strain'][w] - strain))) * 100
            metrics[f'recovery_time_{tag}'] = sa.recovery_time(
                mean, 'strain', t0, t1 - 0.5 * SMOOTH, strain, FIG12_BAND) * 1e3
            end = sa.window_stats(tr, 'strain', t1 - 0.01, t1)
            metrics[f'strain_error_{tag}'] = (end['mean'] - strain) * 100.0
            metrics[f'strain_ripple_{tag}'] = end['p2p'] * 100.0
        loaded = sa.window_stats(run.estimate, 'load_force', t_off - 0.01, t_off)
        metrics['load_estimate'] = loaded['mean']
        return _feedforward_result(
            bag, f'fig12_3pc_{feedback}', run, metrics,
            f'Fig. 12: 1 % strain, 0.5 N load {t_on * 1e3:g}-{t_off * 1e3:g} ms, 3PC, '
            f'{_kind(feedback)}', ('strain', 'force', 'voltage'))

    return Scenario(
        name=f'stack_fig12_3pc_{feedback}',
        description=f'Fig. 12: strain setpoint {strain * 100:g} % (stack Eq. 20 with the '
                    f'estimated '
                    f'load), {force:g} N tensile load {t_on:g}-{t_off:g} s, free, 3PC, '
                    f'{_kind(feedback)}',
        nodes=(_bench(block, initial_voltage=precharge),
               _steps(STRAIN, [0.0], [strain], block, 20),
               _estimator(feedback, initial_voltage=precharge),
               NodeSpec('smc_controller', CONTROLLERS['3pc']),
               NodeSpec('load_profile', {'step_times': [t_on, t_off],
                                         'step_values': [force, 0.0]})),
        duration=duration, evaluate=evaluate,
        # "compensates the influence of the disturbance within approx. 15 ms": the mean
        # strain back within 0.05 % within 2x that; no oscillation in the paper: peak-to-peak
        # below 0.1 % strain
        checks=(Check('recovery_time_on', high=30.0), Check('recovery_time_off', high=30.0),
                Check('strain_error_on', -0.05, 0.05), Check('strain_ripple_on', high=0.1),
                Check('blocks_unanswered', 0, 0)),
        paper={'recovery_time_on': 15.0, 'recovery_time_off': 15.0})


# -- Fig. 13 / 14: force feed-forward (stack Eq. 21), blocked steps; a 1 % strain step
# -------------

FIG13_STEPS = (0.0, 0.02, 0.04)
FIG13_FORCES = (1.4, 3.9, 2.5)  # N: about 2 U / z_0 for Fig. 8's 6.75 / 18.75 / 12 mJ
FIG13_BAND = 0.05  # N: about the 0.2 mJ band of Fig. 8 (2 x 0.2 mJ / z_0 = 0.04 N)
FIG14_STEP = (0.03, 0.01)  # s, strain: the drive's step (Section 5.6)
FIG14_FORCE = 2.0  # N, held
FIG14_BAND = 0.1  # N, 5 % of the force held


def fig13_force_steps(controller: str, feedback: str, duration: float = 0.06,
                      window: tuple[float, float] = (0.05, 0.06),
                      steps: tuple[float, ...] = FIG13_STEPS,
                      forces: tuple[float, ...] = FIG13_FORCES) -> Scenario:
    """
    The Fig. 13 scenario: force setpoint steps (force feed-forward, stack Eq. 21) on the blocked
    stack.

    :param controller: a key of ``CONTROLLERS``.
    :param feedback: ``sensor`` or ``ekf``.
    :param duration: sim time, s.
    :param window: where the held force is evaluated, s.
    :param steps: times of the force steps, s.
    :param forces: the force setpoints, N.
    """
    block = 1

    def evaluate(bag: Path) -> dict[str, float]:
        run = sa.read_run(bag)
        tr = run.truth
        held = sa.window_stats(tr, 'force', *window)
        metrics = {'force_std': held['std'], 'force_mean_error': held['mean'] - forces[-1],
                   'force_estimate_mean': sa.window_stats(run.estimate, 'load_force',
                                                          *window)['mean'],
                   'strain_estimate_mean': sa.window_stats(run.estimate, 'strain',
                                                           *window)['mean'] * 100.0,
                   'switching_frequency': sa.switching_frequency(run, *window)}
        metrics['energy_std'] = sa.energy_spread(run, *window)['energy_std']
        for k, t in enumerate(steps):
            metrics[f'settling_time_{k + 1}'] = sa.first_within(
                tr, 'force', t, forces[k], FIG13_BAND) * 1e3
        return _feedforward_result(
            bag, f'fig13_{controller}_{feedback}', run, metrics,
            f'Fig. 13: force steps 1.4 / 3.9 / 2.5 N, blocked, {controller.upper()}, '
            f'{_kind(feedback)}', ('force', 'energy', 'strain'))

    return Scenario(
        name=f'stack_fig13_{controller}_{feedback}',
        description=f'Fig. 13: force setpoints 1.4/3.9/2.5 N (stack Eq. 21), blocked, '
                    f'{controller}, '
                    f'{_kind(feedback)}, spread over {window[0] * 1e3:g}-{window[1] * 1e3:g} ms',
        nodes=(_bench(block, **BLOCKED), _steps(FORCE, list(steps), list(forces), block, 20),
               _estimator(feedback), NodeSpec('smc_controller', CONTROLLERS[controller])),
        duration=duration, evaluate=evaluate,
        # The paper gives no number ("comparable to Fig. 8"): the last step settled within
        # 10 ms and the held force within 0.1 N (5 % of 2.5 N) of its setpoint.
        checks=(Check(f'settling_time_{len(steps)}', high=10.0),
                Check('force_mean_error', -0.1, 0.1), Check('blocks_unanswered', 0, 0)),
        paper={})


def fig14_force_under_strain_step(feedback: str, duration: float = 0.09,
                                  force: float = FIG14_FORCE,
                                  step: tuple[float, float] = FIG14_STEP,
                                  time_constant: float = 1.0e-3) -> Scenario:
    """
    The Fig. 14 scenario: a force setpoint held (stack Eq. 21, 3PC) while the position drive steps
    the stack's strain.

    :param feedback: ``sensor`` or ``ekf``.
    :param duration: sim time, s.
    :param force: the force setpoint, N.
    :param step: the drive's step: time (s), strain (1).
    :param time_constant: the drive's time constant tau_d, s.
    """
    block = 1
    t_step, strain = step

    def evaluate(bag: Path) -> dict[str, float]:
        run = sa.read_run(bag)
        tr = run.truth
        w = (tr['t'] >= t_step) & (tr['t'] <= duration)
        before = sa.window_stats(tr, 'force', t_step - 0.01, t_step)
        after = sa.window_stats(tr, 'force', duration - 0.01, duration)
        metrics = {
            'force_before': before['mean'],
            'force_dip': float(force - np.min(tr['force'][w])),
            'recovery_time': sa.recovery_time(tr, 'force', t_step, duration, force,
                                              FIG14_BAND) * 1e3,
            'force_error_after': after['mean'] - force,
            'strain_after': sa.window_stats(tr, 'strain', duration - 0.01,
                                            duration)['mean'] * 100.0,
            'strain_estimate_after': sa.window_stats(run.estimate, 'strain', duration - 0.01,
                                                     duration)['mean'] * 100.0}
        return _feedforward_result(
            bag, f'fig14_3pc_{feedback}', run, metrics,
            f'Fig. 14: {force:g} N held, strain step 0 -> {strain * 100:g} % at '
            f'{t_step * 1e3:g} ms (position drive), 3PC, {_kind(feedback)}',
            ('force', 'strain', 'voltage'))

    return Scenario(
        name=f'stack_fig14_3pc_{feedback}',
        description=f'Fig. 14: force setpoint {force:g} N (stack Eq. 21), the drive steps the '
                    f'strain '
                    f'0 -> {strain * 100:g} % at {t_step:g} s (tau_d {time_constant * 1e3:g} ms)'
                    f', 3PC, {_kind(feedback)}',
        nodes=(_bench(block, mechanics='position', drive_step_times=[0.0, t_step],
                      drive_step_strains=[0.0, strain], drive_time_constant=time_constant),
               _steps(FORCE, [0.0], [force], block, 20), _estimator(feedback),
               NodeSpec('smc_controller', CONTROLLERS['3pc'])),
        duration=duration, evaluate=evaluate,
        # "compensated comparable to ... Fig. 12" (about 15 ms): back within 0.1 N within
        # 2x that, and held within 0.1 N at the end
        checks=(Check('recovery_time', high=30.0), Check('force_error_after', -0.1, 0.1),
                Check('blocks_unanswered', 0, 0)),
        paper={'recovery_time': 15.0})


SCENARIOS: dict[str, Callable[[], Scenario]] = {
    'stack_fig6': fig6_voltage_steps,
    'stack_fig7': fig7_load_step,
    'stack_fig7_zeta_low': lambda: fig7_load_step(zeta_high=1.0e-3),
    'stack_fig7_sensor': lambda: fig7_load_step(feedback='sensor'),
    'stack_fig7_charge_state': lambda: fig7_load_step(variant='charge_state'),
}
for _c in CONTROLLERS:
    for _f in ('sensor', 'ekf'):
        SCENARIOS[f'stack_fig8_{_c}_{_f}'] = (lambda c=_c, f=_f: fig8_energy_steps(c, f))
        SCENARIOS[f'stack_fig8_{_c}_{_f}_free'] = (lambda c=_c, f=_f: fig8_energy_steps(c, f,
                                                                           mechanics='free'))
        SCENARIOS[f'stack_fig9_{_c}_{_f}'] = (lambda c=_c, f=_f: fig9_energy_sweep(c, f))
        SCENARIOS[f'stack_fig13_{_c}_{_f}'] = (lambda c=_c, f=_f: fig13_force_steps(c, f))
SCENARIOS['stack_fig10_hysteresis'] = lambda: fig10_voltage_feedforward('hysteresis')
for _f in ('sensor', 'ekf'):
    SCENARIOS[f'stack_fig10_3pc_{_f}'] = (lambda f=_f: fig10_voltage_feedforward('3pc', f))
    SCENARIOS[f'stack_fig11_3pc_{_f}'] = (lambda f=_f: fig11_strain_steps(f))
    SCENARIOS[f'stack_fig12_3pc_{_f}'] = (lambda f=_f: fig12_strain_under_load(f))
    SCENARIOS[f'stack_fig14_3pc_{_f}'] = (lambda f=_f: fig14_force_under_strain_step(f))
# The stack paper's flagship closed loop, for the main job: self-sensing energy control
# (EKF + three-point SMC with adaptive peak current) on the energy steps of Fig. 8.
FLAGSHIP = ('stack_fig8_3pc_ekf',)
