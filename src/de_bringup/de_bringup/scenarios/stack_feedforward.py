"""
The stack paper's feed-forward scenarios (Fig. 11-14): strain (stack Eq. 20) and force
(stack Eq. 21) setpoints through the three-point SMC, steps and disturbances.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from de_bringup.analysis import stack as sa
from de_bringup.graph.spec import NodeSpec
from de_bringup.scenarios.spec import Check
from de_bringup.scenarios.spec import Scenario
from de_bringup.scenarios.stack_rig import BLOCKED
from de_bringup.scenarios.stack_rig import CONTROLLERS
from de_bringup.scenarios.stack_rig import estimator_node
from de_bringup.scenarios.stack_rig import feedforward_result
from de_bringup.scenarios.stack_rig import FORCE
from de_bringup.scenarios.stack_rig import kind
from de_bringup.scenarios.stack_rig import setpoint_steps
from de_bringup.scenarios.stack_rig import stack_bench
from de_bringup.scenarios.stack_rig import STRAIN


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
    Fig. 11: strain setpoints ``strains`` (1) at ``steps`` (s), 3PC with strain feed-forward (stack
    Eq. 20), free, no load, from rest at ``precharge`` V, on ``feedback``.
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
        return feedforward_result(
            bag, f'fig11_3pc_{feedback}', run, metrics,
            f'Fig. 11: strain steps 1 / 2 / 1.5 %, no load, 3PC, {kind(feedback)}',
            ('strain', 'voltage', 'force'))

    n = len(steps)
    return Scenario(
        name=f'stack_fig11_3pc_{feedback}',
        description='Fig. 11: strain setpoints 1/2/1.5 % (stack Eq. 20), free, no load, from rest '
                    f'at {precharge:g} V, 3PC, {kind(feedback)}',
        nodes=(stack_bench(block, initial_voltage=precharge),
               setpoint_steps(STRAIN, list(steps), list(strains), block, 20),
               estimator_node(feedback, initial_voltage=precharge),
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
    Fig. 12: ``strain`` held (stack Eq. 20 with the estimated load) while ``load`` (on s, off s,
    force N) is applied, free, 3PC, from rest at ``precharge`` V, on ``feedback``.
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
        return feedforward_result(
            bag, f'fig12_3pc_{feedback}', run, metrics,
            f'Fig. 12: 1 % strain, 0.5 N load {t_on * 1e3:g}-{t_off * 1e3:g} ms, 3PC, '
            f'{kind(feedback)}', ('strain', 'force', 'voltage'))

    return Scenario(
        name=f'stack_fig12_3pc_{feedback}',
        description=f'Fig. 12: strain setpoint {strain * 100:g} % (stack Eq. 20 with the '
                    f'estimated '
                    f'load), {force:g} N tensile load {t_on:g}-{t_off:g} s, free, 3PC, '
                    f'{kind(feedback)}',
        nodes=(stack_bench(block, initial_voltage=precharge),
               setpoint_steps(STRAIN, [0.0], [strain], block, 20),
               estimator_node(feedback, initial_voltage=precharge),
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
    Fig. 13: force setpoints ``forces`` (N) at ``steps`` (s), force feed-forward (stack Eq. 21),
    blocked, ``controller`` on ``feedback``; the held force over ``window`` (s).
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
        return feedforward_result(
            bag, f'fig13_{controller}_{feedback}', run, metrics,
            f'Fig. 13: force steps 1.4 / 3.9 / 2.5 N, blocked, {controller.upper()}, '
            f'{kind(feedback)}', ('force', 'energy', 'strain'))

    return Scenario(
        name=f'stack_fig13_{controller}_{feedback}',
        description=f'Fig. 13: force setpoints 1.4/3.9/2.5 N (stack Eq. 21), blocked, '
                    f'{controller}, '
                    f'{kind(feedback)}, spread over {window[0] * 1e3:g}-{window[1] * 1e3:g} ms',
        nodes=(stack_bench(block, **BLOCKED),
               setpoint_steps(FORCE, list(steps), list(forces), block, 20),
               estimator_node(feedback), NodeSpec('smc_controller', CONTROLLERS[controller])),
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
    Fig. 14: ``force`` (N) held (stack Eq. 21, 3PC) while the position drive steps the strain
    (``step``: time s, strain 1; ``time_constant`` tau_d s), on ``feedback``.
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
        return feedforward_result(
            bag, f'fig14_3pc_{feedback}', run, metrics,
            f'Fig. 14: {force:g} N held, strain step 0 -> {strain * 100:g} % at '
            f'{t_step * 1e3:g} ms (position drive), 3PC, {kind(feedback)}',
            ('force', 'strain', 'voltage'))

    return Scenario(
        name=f'stack_fig14_3pc_{feedback}',
        description=f'Fig. 14: force setpoint {force:g} N (stack Eq. 21), the drive steps the '
                    f'strain '
                    f'0 -> {strain * 100:g} % at {t_step:g} s (tau_d {time_constant * 1e3:g} ms)'
                    f', 3PC, {kind(feedback)}',
        nodes=(stack_bench(block, mechanics='position', drive_step_times=[0.0, t_step],
                           drive_step_strains=[0.0, strain], drive_time_constant=time_constant),
               setpoint_steps(FORCE, [0.0], [force], block, 20), estimator_node(feedback),
               NodeSpec('smc_controller', CONTROLLERS['3pc'])),
        duration=duration, evaluate=evaluate,
        # "compensated comparable to ... Fig. 12" (about 15 ms): back within 0.1 N within
        # 2x that, and held within 0.1 N at the end
        checks=(Check('recovery_time', high=30.0), Check('force_error_after', -0.1, 0.1),
                Check('blocks_unanswered', 0, 0)),
        paper={'recovery_time': 15.0})
