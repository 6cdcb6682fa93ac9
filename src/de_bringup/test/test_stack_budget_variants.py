"""The Fig. 7 estimator variants on the ROS-free replica, and where the paper's numbers sit."""

import pytest

from de_bringup.replica import stack_budget as sb
from de_bringup.scenarios.stack import SCENARIOS
from de_self_sensing.ekf_zeta_schedule import ZetaSchedule


def test_the_replica_gives_the_graphs_fig6_error():
    """stack_fig6 (the node graph, seed 0, n = 2490): strain_error_max 2.6716359558779614 %."""
    # rel 1e-9: recorded on one machine; numpy's AVX-512 / AVX2 / baseline kernels and glibc's
    # non-FMA libm give it within 1.1e-14 (the last bits of a few libm calls per sample)
    assert sb.fig6_error(sb.CASES[0]) == pytest.approx(2.6716359558779614, rel=1e-9)


def test_the_scheduled_zeta_leaves_only_the_current_noise_under_load():
    """Without the current's noise (stack Eq. 10's random walk) the variant is within 1 %."""
    quiet = sb.Fig7Case('no current noise', current_noise=0.0,
                        schedule=ZetaSchedule(zeta_steady=1.0e-5))
    row = sb.budget_row(sb.run_fig7(quiet))
    assert row['strain_error_loaded'] < 1.0
    paper = sb.budget_row(sb.run_fig7(sb.Fig7Case('paper, no current noise',
                                                  current_noise=0.0)))
    assert paper['strain_error_loaded'] > 3.0


def test_the_charge_state_brings_stack_fig7_within_1_percent_at_seed_0():
    """The five-state EKF on stack_fig7's noise (seed 0): 0.62 % against the paper EKF's 4.56 %."""
    case = next(c for c in sb.CASES if c.name == 'charge state (5-state EKF)')
    row = sb.budget_row(sb.run_fig7(case))
    assert row['strain_error_loaded'] < 1.0
    assert row['strain_error_unloaded'] < 1.0
    assert abs(row['charge_error_loaded']) < 0.01  # % of q: the random walk held
    assert row['force_error_loaded'] < 4.0
    assert sb.fig6_error(case) < sb.fig6_error(sb.CASES[0])  # Fig. 6 not worse


def test_the_papers_loaded_numbers_belong_to_the_sensor_based_filter():
    """Stack paper line 372: <= 1 % / <= 4 % under the load are the sensor-based filter's."""
    sensor, self_sensing = SCENARIOS['stack_fig7_sensor'](), SCENARIOS['stack_fig7']()
    assert sensor.paper['strain_error_loaded'] == 1.0
    assert sensor.paper['force_error_loaded'] == 4.0
    assert 'strain_error_loaded' not in self_sensing.paper
    assert 'force_error_loaded' not in self_sensing.paper
    assert SCENARIOS['stack_fig7_zeta_low']().paper['strain_error_released'] == 1.0
    estimator = next(n for n in sensor.nodes if n.executable == 'ekf_estimator')
    assert estimator.parameters['feedback'] == 'sensor'
