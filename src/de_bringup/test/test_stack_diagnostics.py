"""The stack diagnostics: switching reduction, feedback error, Fig. 7 budget."""

import math

import numpy as np
import pytest

from de_bringup.analysis import stack as sa
from de_bringup.replica import stack_budget as sb
from de_bringup.tools import de_stack_diagnostics as diag


def _run(t, energy, estimate, power=None):
    empty = {'t': np.empty(0)}
    command = empty if power is None else {'t': t, 'power': np.asarray(power, float)}
    return sa.StackRun(truth={'t': t, 'energy': np.asarray(energy, float)},
                       estimate={'t': t, 'energy': np.asarray(estimate, float)},
                       command=command, setpoint=empty)


def test_switching_reduction_is_the_share_the_three_point_control_saves():
    assert sa.switching_reduction(5000.0, 1000.0) == pytest.approx(80.0)
    assert sa.switching_reduction(5500.0, 0.0) == 100.0  # never switched
    assert sa.switching_reduction(1000.0, 1300.0) == pytest.approx(-30.0)  # switched more
    assert math.isnan(sa.switching_reduction(0.0, 0.0))
    assert math.isnan(sa.switching_reduction(math.nan, 10.0))


def test_estimate_error_stats_measure_the_fed_back_error_not_the_signal():
    t = np.arange(200) / 20000.0
    truth = 12e-3 + 0.2e-3 * np.sin(2 * np.pi * 500 * t)  # the loop's own ripple
    error = np.where(np.arange(200) % 2 == 0, 3e-6, -1e-6)  # +-2 uJ about 1 uJ
    stats = sa.estimate_error_stats(_run(t, truth, truth + error), 'energy', 0.0, 1.0)
    assert stats['mean'] == pytest.approx(1e-6)
    assert stats['std'] == pytest.approx(2e-6)
    assert stats['p2p'] == pytest.approx(4e-6)
    with pytest.raises(ValueError):
        sa.estimate_error_stats(_run(t, truth, truth), 'energy', 1.0, 2.0)


def test_energy_per_sample_is_the_packet_of_a_decision_not_the_leakage():
    t = np.arange(8) / 20000.0
    # two decisions moving 80 uJ up, one 90 uJ down, leakage 0.05 uJ per sample between
    u = np.array([12.0, 12.08, 12.16, 12.15995, 12.06995, 12.0699, 12.06985, 12.0698]) * 1e-3
    assert sa.energy_per_sample(_run(t, u, u), 0.0, 1.0) == pytest.approx(
        (80e-6 + 80e-6 + 90e-6) / 3, rel=1e-6)
    assert math.isnan(sa.energy_per_sample(_run(t[3:], u[3:] * 0 + 12e-3, u[3:]), 0.0, 1.0))


def test_hysteresis_is_four_packets_at_the_peak_current():
    # Table 1: delta_S = 4 Delta U_max, Delta U_max = L_m I^2 / 2 with L_m = 6 uH
    assert diag.hysteresis(4.0) == pytest.approx(4 * 0.5 * 6e-6 * 16 * 1e6)  # 192 uJ
    assert diag.hysteresis(8.0) == pytest.approx(4 * diag.hysteresis(4.0))


def test_table1_loaded_strain_is_the_static_arithmetic():
    t1 = sb.table1_loaded_strain()
    assert t1['unloaded'] == pytest.approx(1.99, abs=0.01)  # the paper's ~1.9 %
    assert t1['loaded'] == pytest.approx(0.684, abs=0.005)  # Table 1 under 2 N: not 1.1 %
    assert 1.0 < t1['load_for_1.1'] < 2.0  # the figure's 1.1 % is a smaller load


def test_the_replica_gives_the_graphs_fig7_numbers():
    """stack_fig7 (the node graph, seed 0): strain_error_loaded 4.611165852312193 % (n = 2490)."""
    row = sb.budget_row(sb.run_fig7(sb.CASES[0]))
    # rel 1e-9: recorded on one machine; numpy's AVX-512 / AVX2 / baseline kernels and glibc's
    # non-FMA libm give them within 1.5e-14 (the last bits of a few libm calls per sample)
    assert row['strain_error_loaded'] == pytest.approx(4.611165852312193, rel=1e-9)
    assert row['strain_loaded'] == pytest.approx(0.6542785342420422, rel=1e-9)
    assert row['force_error_loaded'] == pytest.approx(2.326354656234587, rel=1e-9)


def test_without_noise_the_estimator_has_no_loaded_strain_error():
    """Bench and estimator share Table 1: the error is the noise's, not a model difference."""
    quiet = next(c for c in sb.CASES if c.name == 'no noise at all')
    row = sb.budget_row(sb.run_fig7(quiet))
    assert row['strain_error_loaded'] < 0.05
    # the current noise integrated by stack Eq. 10 is the loaded bias (seed 0: 2.9 %)
    nominal = sb.budget_row(sb.run_fig7(sb.CASES[0]))
    no_current = sb.budget_row(sb.run_fig7(next(c for c in sb.CASES
                                                if c.name == 'no current noise')))
    assert abs(nominal['strain_bias_loaded']) > 2.0 > 10 * abs(no_current['strain_bias_loaded'])
    assert abs(no_current['charge_error_loaded']) < 1e-6 < 0.01 < nominal['charge_error_loaded']
