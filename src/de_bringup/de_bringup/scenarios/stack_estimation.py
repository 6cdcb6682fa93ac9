"""
The stack paper's estimator scenarios (Fig. 6-7): the converter's hysteresis control holds a
voltage, the EKF's strain and load are judged against the laser and the load cell.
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
from de_bringup.scenarios.stack_rig import figure
from de_bringup.scenarios.stack_rig import FS
from de_bringup.scenarios.stack_rig import setpoint_steps
from de_bringup.scenarios.stack_rig import stack_bench
from de_bringup.scenarios.stack_rig import VOLTAGE


# -- Fig. 6: voltage steps, no load: self-sensing against the laser -------------------------

FIG6_STEPS = (0.0, 0.3, 0.6)
FIG6_VOLTAGES = (1500.0, 2500.0, 2000.0)


def fig6_voltage_steps(duration: float = 0.9,
                       steps: tuple[float, ...] = FIG6_STEPS) -> Scenario:
    """
    Fig. 6: the converter's hysteresis control steps the voltage at ``steps`` (s) to 1.5 / 2.5 / 2
    kV, no load; the EKF's strain against the laser; ``duration`` s of sim time.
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
        figure(bag, 'fig6_estimation', sf.plot_estimation, run,
                'Fig. 6: voltage steps 1.5 / 2.5 / 2 kV (converter hysteresis control), '
                'self-sensing EKF vs laser')
        return metrics

    return Scenario(
        name='stack_fig6',
        description='Fig. 6: voltage steps 1.5/2.5/2 kV by the converter hysteresis control, '
                    'no load; EKF strain against the laser',
        nodes=(stack_bench(block),
               setpoint_steps(VOLTAGE, list(steps), list(FIG6_VOLTAGES), block),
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
    Fig. 7: a 2 N tensile load from ``load_on`` to ``load_off`` (s) at ``voltage`` V; the strain
    and load of ``feedback`` ``ekf`` (the self-sensing EKF, ``zeta_high`` above the charge
    threshold, ``variant`` ``paper`` or ``charge_state``) or ``sensor`` (the paper's sensor-based
    filter) against the laser and the load cell (docs/SCENARIOS.md: which paper numbers apply).
    """
    block = 20

    def evaluate(bag: Path) -> dict[str, float]:
        run = sa.read_run(bag)
        # the last third of each phase (unloaded, loaded, released): the steady part
        before = sa.estimation_errors(run, load_on * 2 / 3, load_on)
        loaded = sa.estimation_errors(run, load_off - (load_off - load_on) / 3, load_off)
        after = sa.estimation_errors(run, duration - (duration - load_off) / 3, duration)
        figure(bag, 'fig7_estimation', sf.plot_estimation, run,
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
        nodes=(stack_bench(block), setpoint_steps(VOLTAGE, [0.0], [voltage], block),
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
