"""
The Fig. 7 strain-error budget (stack paper) on a ROS-free replica of ``stack_fig7``.

2.2 kV held open loop, a 2 N tension from 0.3 to 0.6 s, the EKF (or a variant) on the
samples; the noise levels the bench node does not expose are set here. Also the loaded
strain by Table 1's static model (Eq. 19 with Eq. 3, 4, 7). Notes: docs/STACK.md.
"""

from __future__ import annotations

import dataclasses
import math

from de_hw_sim.bench_model import Command
from de_hw_sim.stack_bench import StackFlybackBench
from de_hw_sim.stack_bench import StackFlybackBenchConfig
from de_models.stack import static_strain_at_voltage
from de_models.stack import StackParameters
from de_node_common.codes import MODE_VOLTAGE
import numpy as np

from de_bringup.analysis import stack as sa
from de_self_sensing.charge_state_ekf import ChargeStateConfig
from de_self_sensing.charge_state_ekf import ChargeStateEkf
from de_self_sensing.ekf_filters import CompiledEkf
from de_self_sensing.ekf_config import EkfConfig
from de_self_sensing.ekf_filters import UnrolledEkf
from de_self_sensing.ekf_zeta_schedule import ScheduledZetaEkf
from de_self_sensing.ekf_zeta_schedule import ZetaSchedule
from de_self_sensing.ekf_filters import make_ekf

FS = 20000.0  # Hz, f_DSP (Section 5.1)
BLOCK = 20  # samples per block, as stack_fig7


@dataclasses.dataclass(frozen=True)
class Fig7Case:
    """One row of the budget: the bench's noise levels and the EKF's zeta above 5 uAs."""

    name: str  # the row's label.
    voltage_noise: float = 2.0  # V RMS (bench default 2 V).
    current_noise: float = 2.0e-6  # A RMS (bench default 2 uA).
    displacement_noise: float = 0.5e-6  # laser, m RMS (bench default 0.5 um).
    force_noise: float = 5.0e-3  # load cell, N RMS (bench default 5 mN).
    # the EKF's zeta above 5 uAs (stack_fig7: 1; stack_fig7_zeta_low: 1e-3).
    zeta_high: float = 1.0
    # None: the paper's EKF (:func:`de_self_sensing.ekf_filters.make_ekf`); else zeta_high switched
    # by the output misfit (:class:`de_self_sensing.ekf_zeta_schedule.ScheduledZetaEkf`) with this
    # schedule.
    schedule: ZetaSchedule | None = None
    # if set, the five-state EKF with the charge as a state
    # (:class:`de_self_sensing.charge_state_ekf.ChargeStateEkf`) with these settings.
    charge_state: ChargeStateConfig | None = None


CASES = (
    Fig7Case('nominal (stack_fig7)'),
    Fig7Case('no current noise', current_noise=0.0),
    Fig7Case('no voltage noise', voltage_noise=0.0),
    Fig7Case('no laser noise', displacement_noise=0.0),
    Fig7Case('no noise at all', voltage_noise=0.0, current_noise=0.0, displacement_noise=0.0,
             force_noise=0.0),
    Fig7Case('zeta_high 1e-3 (stack_fig7_zeta_low)', zeta_high=1.0e-3),
    Fig7Case('zeta_high 1e-3, no noise at all', voltage_noise=0.0, current_noise=0.0,
             displacement_noise=0.0, force_noise=0.0, zeta_high=1.0e-3),
    Fig7Case('zeta by the misfit, steady 1e-3', schedule=ZetaSchedule(zeta_steady=1.0e-3)),
    Fig7Case('zeta by the misfit, steady 1e-5', schedule=ZetaSchedule(zeta_steady=1.0e-5)),
    Fig7Case('zeta by the misfit 1e-5, no current noise', current_noise=0.0,
             schedule=ZetaSchedule(zeta_steady=1.0e-5)),
    Fig7Case('charge state (5-state EKF)', charge_state=ChargeStateConfig()),
    Fig7Case('charge state, no current noise', current_noise=0.0,
             charge_state=ChargeStateConfig()),
    Fig7Case('charge state, no noise at all', voltage_noise=0.0, current_noise=0.0,
             displacement_noise=0.0, force_noise=0.0, charge_state=ChargeStateConfig()),
)
# the rows of ``de_stack_diagnostics fig7 --seeds``: the paper's filter and the variants
SEED_CASES = tuple(CASES[k] for k in (0, 5, 7, 8, 10))


def make_estimator(case: Fig7Case
                   ) -> CompiledEkf | UnrolledEkf | ScheduledZetaEkf | ChargeStateEkf:
    """The estimator of a case: the paper's EKF, it with the scheduled zeta, or the
    charge-state EKF."""
    config = EkfConfig(sample_rate=FS, zeta_high=case.zeta_high)
    if case.charge_state is not None:
        return ChargeStateEkf(config, case.charge_state)
    if case.schedule is None:
        return make_ekf(config, implementation='auto')
    return ScheduledZetaEkf(config, case.schedule, implementation='auto')


def run_fig7(case: Fig7Case, *, seed: int = 0, duration: float = 0.9, voltage: float = 2200.0,
             load: tuple[float, float, float] = (0.3, 0.6, 2.0),
             voltage_steps: tuple[tuple[float, float], ...] = ()) -> sa.StackRun:
    """
    The Fig. 7 loop (``voltage`` or ``voltage_steps`` (s, V), ``load`` (on s, off s, N)): truth and
    estimate at each block's end.
    """
    bench = StackFlybackBench(StackFlybackBenchConfig(
        voltage_noise=case.voltage_noise, current_noise=case.current_noise,
        displacement_noise=case.displacement_noise, force_noise=case.force_noise, seed=seed))
    ekf = make_estimator(case)
    on, off, force = load
    blocks = math.ceil(duration * FS / BLOCK - 1e-9)
    truth = {k: np.empty(blocks) for k in ('t', 'energy', 'strain', 'force', 'voltage_p',
                                           'charge')}
    estimate = {k: np.empty(blocks) for k in ('t', 'energy', 'strain', 'load_force', 'charge')}
    hold = Command(mode=MODE_VOLTAGE, voltage=voltage)
    for b in range(blocks):
        start = b * BLOCK / FS
        # the /clock tick of the previous block's end reached the load profile before it
        applied = force if on < start + 1e-12 <= off else 0.0
        if voltage_steps:
            held = [v for t, v in voltage_steps if t < start - BLOCK / FS + 1e-12]
            hold = Command(mode=MODE_VOLTAGE, voltage=held[-1]) if held else Command()
        out = bench.simulate_block(hold if b else Command(), BLOCK, applied)
        est = ekf.step_block(out.voltage, out.current)
        t = ((b + 1) * BLOCK - 1) / FS
        tr = out.truth
        for series, values in ((truth, (t, tr.energy, tr.strain, tr.force, tr.voltage_p,
                                        tr.charge)),
                               (estimate, (t, est.energy, est.strain, est.load_force,
                                           est.charge))):
            for key, value in zip(series, values):
                series[key][b] = value
    empty = {'t': np.empty(0)}
    return sa.StackRun(truth=truth, estimate=estimate, command=empty, setpoint=empty)


def loaded_window(load_on: float = 0.3, load_off: float = 0.6) -> tuple[float, float]:
    """The window stack_fig7 judges the loaded strain in: the last third of the load, s."""
    return load_off - (load_off - load_on) / 3, load_off


def budget_row(run: sa.StackRun) -> dict[str, float]:
    """
    The loaded-window numbers of one run, %: strain and estimate, strain error (mean |error| /
    mean eps) with its bias and spread, charge error (Eq. 10), load-force error, and the
    unloaded strain error (0.2-0.3 s).
    """
    t0, t1 = loaded_window()
    e = sa.estimation_errors(run, t0, t1)
    unloaded = sa.estimation_errors(run, 0.3 * 2 / 3, 0.3)['strain_error']
    w = (run.truth['t'] >= t0 - 1e-12) & (run.truth['t'] <= t1 + 1e-12)
    error = run.estimate['strain'][w] - run.truth['strain'][w]
    q = run.truth['charge'][w]
    return {'strain_loaded': e['strain'], 'strain_estimate_loaded': e['strain_estimate'],
            'strain_error_loaded': e['strain_error'],
            'strain_bias_loaded': (e['strain_estimate'] - e['strain']) / e['strain'] * 100.0,
            'strain_spread_loaded': float(np.std(error)) / abs(float(np.mean(
                run.truth['strain'][w]))) * 100.0,
            'charge_error_loaded': float(np.mean(run.estimate['charge'][w] - q)
                                         / np.mean(q)) * 100.0,
            'force_error_loaded': e['force_error'], 'strain_error_unloaded': unloaded}


FIG6_STEPS = ((0.0, 1500.0), (0.3, 2500.0), (0.6, 2000.0))  # s, V: as stack_fig6


def fig6_error(case: Fig7Case, *, seed: int = 0, duration: float = 0.9) -> float:
    """
    The Fig. 6 no-load strain error of a case, %: the largest over the three voltage steps of
    mean |eps_hat - eps| / mean eps over the last 40 % of each step (the stack_fig6 metric).
    """
    run = run_fig7(case, seed=seed, duration=duration, load=(0.0, 0.0, 0.0),
                   voltage_steps=FIG6_STEPS)
    ends = [t for t, _ in FIG6_STEPS[1:]] + [duration]
    return max(sa.estimation_errors(run, t1 - 0.4 * (t1 - t0), t1)['strain_error']
               for (t0, _), t1 in zip(FIG6_STEPS, ends))


def table1_loaded_strain(voltage: float = 2200.0, load: float = 2.0) -> dict[str, float]:
    """
    Table 1's static strain unloaded and under ``load`` at ``voltage`` (stack Eq. 19), %, and
    the load that would leave the paper's figure's 1.1 % (N).
    """
    from scipy.optimize import brentq

    cfg = StackParameters()
    unloaded = static_strain_at_voltage(voltage, 0.0, cfg) * 100.0
    loaded = static_strain_at_voltage(voltage, load, cfg) * 100.0
    figure_load = brentq(lambda f: static_strain_at_voltage(voltage, f, cfg) - 0.011, 0.0, load)
    return {'unloaded': unloaded, 'loaded': loaded, 'load_for_1.1': figure_load}
