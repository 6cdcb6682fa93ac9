"""
Pairings neither paper ran, which the design allows: estimators, controllers and benches swapped by
parameters only.

``cross_tube_sliding_open_0.05`` (the sliding DFT on Table II's open loop),
``cross_stack_pi_strain`` (the tube's PI on the stack EKF's strain, the flyback in VOLTAGE mode),
``cross_tube_ekf_calibration`` and ``cross_tube_ekf_open_0.05`` (the stack EKF fitted to the tube,
no probe). Why each: docs/SCENARIOS.md.
"""

from __future__ import annotations

from pathlib import Path
from typing import Callable

import numpy as np

from de_bringup.analysis import stack as sa
from de_bringup.analysis import stack_figures as sf
from de_bringup.analysis import tube_ekf_fit
from de_bringup.analysis.tube import load_tube_run_and_samples
from de_bringup.analysis.tube import plot_tube_run
from de_bringup.analysis.tube import self_sensing_error
from de_bringup.graph.spec import NodeSpec
from de_bringup.scenarios.spec import Check
from de_bringup.scenarios.spec import Scenario
from de_bringup.scenarios.tube import BENCH as TUBE_BENCH
from de_bringup.scenarios.tube import CALIBRATION
from de_bringup.scenarios.tube import CALIBRATION_BENCH as TUBE_CALIBRATION_BENCH
from de_bringup.scenarios.tube import TABLE_II_SINE_WHY

STACK_FS = 20000.0
STRAIN_STEPS = (0.0, 0.1, 0.2)
STRAINS = (0.01, 0.02, 0.015)
PRECHARGE = 1000.0  # V, as Fig. 11 (the EKF needs a charge to observe the strain, stack Eq. 15)
# PI on strain for the stack: ~1.4 % strain per kV around 2 kV, so kp 5e4 V (per unit strain)
# gives a loop gain of ~0.7; ki / kp = 100 1/s. Two choices a plain PI needs here: a static
# feed-forward V(r) = 650 V + 75 kV r (the line through the static strains of 1.5, 2 and 2.5 kV,
# MODEL_NOTES), and a lowest output of 900 V: 5.4 uC on 6 nF, above the 5 uAs at which the EKF
# switches to zeta = 1. Without them the first PI output discharged the stack, the EKF lost its
# observability at q = 0 (stack Eq. 15) with its strain estimate stuck above the setpoint, and the
# loop stayed at 0 V for the whole first step.
STACK_PI = {'feedback': 'estimate', 'quantity': 'strain', 'kp': 5.0e4, 'ki': 5.0e6,
            'output_min': 900.0, 'output_max': 2500.0, 'setpoint_min': 0.0,
            'setpoint_max': 0.05, 'sample_time': 1.0e-3, 'feed_forward': [650.0, 75000.0]}


def _sliding_open() -> Scenario:
    block, frequency = 8, 0.05
    skip = 1.0 / frequency

    def evaluate(bag: Path) -> dict[str, float]:
        run, samples = load_tube_run_and_samples(bag)
        plot_tube_run(run, bag / 'signals.png', 'open loop 0.05 Hz, sliding single-bin DFT',
                      closed_loop=False, samples=samples, skip=skip)
        return {'error_percent': self_sensing_error(run, skip)}

    period = block / TUBE_BENCH['sample_rate']
    return Scenario(
        name='cross_tube_sliding_open_0.05',
        description='Table II 0.05 Hz sine 0-2 kV open loop with the sliding single-bin DFT '
                    'estimator, 8-sample blocks; RMS(laser - self-sensed) / range',
        nodes=(NodeSpec('bench', {**TUBE_BENCH, 'block_size': block}),
               NodeSpec('fft_estimator', {'estimator': 'sliding'}),
               NodeSpec('pi_controller', {'feedback': 'none', 'sample_time': period}),
               NodeSpec('setpoint_waveform', {'quantity': 2, 'shape': 'sine', 'minimum': 0.0,
                                              'maximum': 2000.0, 'frequency': frequency,
                                              'period': period, 'lead': 0.125})),
        duration=4 / frequency, evaluate=evaluate,
        checks=(Check('error_percent', high=2.0, why=TABLE_II_SINE_WHY),),
        paper={'error_percent': 0.96}, calibrated=('fft_estimator',), calibration=CALIBRATION)


def _stack_pi_strain() -> Scenario:
    block, duration = 20, 0.3

    def evaluate(bag: Path) -> dict[str, float]:
        run = sa.read_run(bag)
        tr = run.truth
        metrics: dict[str, float] = {}
        ends = (*STRAIN_STEPS[1:], duration)
        for k, (t, t_end) in enumerate(zip(STRAIN_STEPS, ends)):
            before = float(tr['strain'][0]) if k == 0 else STRAINS[k - 1]
            metrics[f'rise_time_{k + 1}'] = sa.rise_time(tr, 'strain', t, before,
                                                        STRAINS[k]) * 1e3
            metrics[f'settling_time_{k + 1}'] = sa.recovery_time(
                tr, 'strain', t, t_end, STRAINS[k], 0.1 * abs(STRAINS[k] - before)) * 1e3
            end = sa.window_stats(tr, 'strain', t_end - 0.02, t_end)
            metrics[f'strain_error_{k + 1}'] = (end['mean'] - STRAINS[k]) * 100.0
            metrics[f'strain_ripple_{k + 1}'] = end['p2p'] * 100.0
        metrics['blocks_unanswered'] = sa.blocks_unanswered(run)
        sf.plot_feedforward(run, bag / 'cross_stack_pi_strain.png',
                            'PI on the EKF strain, flyback in VOLTAGE mode',
                            ('strain', 'voltage', 'force'))
        return metrics

    period = block / STACK_FS
    n = len(STRAIN_STEPS)
    return Scenario(
        name='cross_stack_pi_strain',
        description='PI on the EKF strain driving the flyback in VOLTAGE mode (30 V '
                    'hysteresis), strain steps 1/2/1.5 %, 1 ms blocks',
        nodes=(NodeSpec('bench', {'transducer': 'stack', 'power_stage': 'flyback',
                                  'sample_rate': STACK_FS, 'block_size': block, 'seed': 0,
                                  'initial_voltage': PRECHARGE, 'lockstep_timeout': 5.0}),
               NodeSpec('ekf_estimator', {'initial_voltage': PRECHARGE}),
               NodeSpec('pi_controller', STACK_PI),
               NodeSpec('setpoint_waveform', {
                   'quantity': 1, 'shape': 'steps', 'step_times': list(STRAIN_STEPS),
                   'step_values': list(STRAINS), 'initial': STRAINS[0], 'period': period,
                   'lead': 20 * period})),
        duration=duration, evaluate=evaluate,
        # the same judgement as Fig. 11's strain feed-forward, on a loop 20 x slower (1 ms)
        checks=tuple(Check(f'strain_error_{k + 1}', -0.1, 0.1) for k in range(n))
        + (Check('blocks_unanswered', 0, 0),))


EKF_CALIBRATION = 'cross_tube_ekf_calibration'
# The EKF's filter settings on the tube (node parameters; the model comes from the fit):
# 1024 Hz; R = 0.005 V^2, the voltage monitor's 0.067 V RMS (R_s i adds 1 mV); q_p,min
# 30 nC (~50 V on 0.62 nF: the stack's 0.3 uAs would be 485 V); the tube's charge stays
# below the 5 uAs switch, so zeta_low scales Q of stack Eq. (40) throughout: 1e-12, the lowest the
# node takes. Of 1e-3 ... 1e-13 tried offline on a simulated run whose current carried the
# step charges, the smallest were best (4.5 % at 1e-12, 56 % at the stack's 1e-3): stack Eq. (40)
# is the stack's Q, scaled for a 20 kHz filter of a stiffer, faster transducer.
TUBE_EKF = {'sample_rate': TUBE_BENCH['sample_rate'], 'measurement_noise': 0.005,
            'min_charge': 3.0e-8, 'zeta_low': 1.0e-12, 'zeta_high': 1.0}


def _tube_ekf_nodes(bench: dict, frequency: float) -> tuple[NodeSpec, ...]:
    return (NodeSpec('bench', {**bench, 'probe_amplitude': 0.0}),
            NodeSpec('ekf_estimator', TUBE_EKF),
            NodeSpec('pi_controller', {'feedback': 'none'}),
            NodeSpec('setpoint_waveform', {
                'quantity': 2, 'shape': 'sine', 'minimum': 0.0, 'maximum': 2000.0,
                'frequency': frequency, 'period': TUBE_BENCH['block_size']
                / TUBE_BENCH['sample_rate']}))


def _tube_ekf_calibration() -> Scenario:
    frequency, periods = 0.05, 4
    skip = 1.0 / frequency

    def evaluate(bag: Path) -> dict[str, float]:
        fit = tube_ekf_fit.fit_from_bag(bag, skip=skip)
        tube_ekf_fit.write_parameter_file(fit, bag / 'calibration.yaml', source=str(bag))
        prm = fit.params
        return {'model_error_percent': fit.model_error_percent,
                'capacitance_fit_error_ppm': fit.capacitance_error * 1e6,
                'c_p0_pF': prm.c_p0 * 1e12, 'kappa': prm.kappa,
                'youngs_modulus_kPa': prm.youngs_modulus * 1e-3, 'eta_e_kPa_s': prm.eta_e * 1e-3,
                'e1_kPa': prm.e1 * 1e-3, 'eta1_kPa_s': prm.eta1 * 1e-3,
                'mass_g': prm.mass * 1e3, 'tau_p_s': prm.tau_p}

    return Scenario(
        name=EKF_CALIBRATION,
        description='open loop 0.05 Hz sine 0-2 kV, no probe; the stack EKF\'s model '
                    '(C_p(eps), Y, eta_E, E_1, eta_1) fitted to the tube, written to '
                    'calibration.yaml',
        nodes=_tube_ekf_nodes(TUBE_CALIBRATION_BENCH, frequency),
        duration=periods / frequency, evaluate=evaluate,
        checks=(Check('model_error_percent', high=5.0),))


def _tube_ekf_open() -> Scenario:
    frequency, periods = 0.05, 4
    skip = 1.0 / frequency

    def evaluate(bag: Path) -> dict[str, float]:
        # strain.displacement = eps z_0 = the elongation, m
        run, samples = load_tube_run_and_samples(bag)
        plot_tube_run(run, bag / 'signals.png',
                      'open loop 0.05 Hz, no probe, stack EKF with the tube-fitted model',
                      closed_loop=False, samples=samples, skip=skip)
        m = run.after(skip)
        finite = np.isfinite(run.self_sensed[m])
        return {'error_percent': self_sensing_error(run, skip),
                'finite_blocks_percent': float(finite.mean() * 100.0)}

    return Scenario(
        name='cross_tube_ekf_open_0.05',
        description='Table II 0.05 Hz sine 0-2 kV open loop, no probe, the stack EKF with its '
                    'model fitted to the tube; RMS(laser - EKF displacement) / range',
        nodes=_tube_ekf_nodes({**TUBE_BENCH, 'current_sampling': 'mean'}, frequency),
        duration=periods / frequency,
        evaluate=evaluate, paper={'error_percent': 0.96}, calibrated=('ekf_estimator',),
        calibration=EKF_CALIBRATION)


SCENARIOS: dict[str, Callable[[], Scenario]] = {
    'cross_tube_sliding_open_0.05': _sliding_open,
    'cross_stack_pi_strain': _stack_pi_strain,
    EKF_CALIBRATION: _tube_ekf_calibration,
    'cross_tube_ekf_open_0.05': _tube_ekf_open,
}
