"""
Shortened stack scenarios (001_ecc4d4a109eb0710.txt) through the real graph, against the paper.

Each test runs bench + ekf_estimator + a controller + a setpoint source (+ load_profile) in
lockstep on the real middleware, records a bag and judges it with the scenario's own
``evaluate``. Runs are shortened (tens of ms at 1-sample blocks, 0.3 s at 1 ms blocks) so the
module stays under about a minute; the tolerances against the paper are stated at each
assertion.
"""

import json

import pytest

from de_bringup.scenarios.run import run_scenario
from de_bringup.scenarios.stack import SCENARIOS
from de_bringup.scenarios.stack_energy import fig8_energy_steps
from de_bringup.scenarios.stack_estimation import fig7_load_step
from de_bringup.scenarios.stack_feedforward import fig13_force_steps
from de_bringup.scenarios.stack_feedforward import fig14_force_under_strain_step

pytestmark = pytest.mark.ros

# Fig. 8 shortened (blocked, as the paper): 6.75 mJ (1.5 kV) at 0, 12 mJ (2 kV) from 12 ms,
# judged over 22-30 ms.
SHORT8 = {'duration': 0.03, 'window': (0.022, 0.03), 'steps': (0.0, 0.012),
          'energies': (6.75e-3, 12.0e-3)}


def _run(scenario, tmp_path):
    bag = tmp_path / scenario.name
    result, document = run_scenario(scenario, bag=bag, log=lambda _: None)
    assert not result.interrupted
    on_disk = json.loads((bag / 'result.json').read_text())
    assert on_disk['scenario'] == scenario.name
    return bag, document['metrics']


@pytest.fixture(scope='module')
def fig8_runs(tmp_path_factory):
    tmp = tmp_path_factory.mktemp('fig8')
    return {c: _run(fig8_energy_steps(c, 'ekf', **SHORT8), tmp) for c in ('2pc8', '3pc')}


def test_fig8_self_sensing_two_point_spread_is_of_the_papers_order(fig8_runs):
    bag, m = fig8_runs['2pc8']
    assert m['blocks_unanswered'] == 0  # lockstep: one command per block
    # Paper (Section 5.3): 0.3 mJ self-sensing at 8 A. Tolerance: the same order, a factor 5
    # either way (our converter parameters L_m, n are fitted, not the paper's hardware).
    assert 0.3 / 5 <= m['energy_std'] <= 0.3 * 5
    # "setpoints adjusted within a few ms": 6.75 -> 12 mJ at 8 A within 5 ms
    assert m['settling_time_2'] <= 5.0
    # the estimate the controller used follows the true energy closely
    assert abs(m['energy_mean_error']) <= 0.2
    assert (bag / 'fig8_2pc8_ekf.png').stat().st_size > 10_000


def test_fig8_three_point_switches_far_less_than_two_point(fig8_runs):
    _, m2 = fig8_runs['2pc8']
    _, m3 = fig8_runs['3pc']
    assert m2['switching_frequency'] > 1000.0  # 2PC chatters at steady state
    # Paper: the 3PC cuts the switching frequency by 30 % (self-sensing) to > 80 %
    # (sensor-based); we require at least the self-sensing 30 %.
    assert m3['switching_frequency'] <= 0.7 * m2['switching_frequency']
    # and it keeps the energy within its hysteresis band delta_S(4 A) = 0.19 mJ (+ a packet)
    assert abs(m3['energy_mean_error']) <= 0.19 + 0.2
    assert m3['settling_time_2'] <= 5.0


def test_fig7_load_step_estimated_as_in_the_paper(tmp_path):
    bag, m = _run(fig7_load_step(duration=0.3, load_on=0.1, load_off=0.2), tmp_path)
    # Paper: about 1.9 % unloaded (our voltage 2.2 kV is chosen for it); +- 0.15 %.
    assert abs(m['strain_unloaded'] - 1.9) <= 0.15
    # Paper 1.1 % loaded; Table 1's model gives 0.68 % at 2 N (MODEL_NOTES.md): we check the
    # model's value, +- 0.1 %.
    assert abs(m['strain_loaded'] - 0.68) <= 0.1
    # Paper: |err_F| <= 4 % with zeta = 1 above 5 uAs.
    assert m['force_error_loaded'] <= 4.0
    # Paper: |err_eps| <= 1 %; tolerance 2x (the mean absolute error relative to the strain
    # includes the estimate's noise, 2 V on the probe).
    assert m['strain_error_unloaded'] <= 2.0
    assert m['force_estimate_loaded'] == pytest.approx(2.0, abs=0.1)
    # zeta = 1 above 5 uAs: the load estimate follows the step (90 %) within 20 ms
    assert m['force_rise_time'] <= 20.0
    assert (bag / 'fig7_estimation.png').stat().st_size > 10_000


def test_fig7_charge_state_estimates_the_loaded_strain_within_1_percent(tmp_path):
    # The node's estimator_variant charge_state, the full 0.9 s run: its error floor
    # is the current's random walk gathered while the load is found, so the 0.3 s run above
    # (judged 33 ms after the step) is not the claim (2.9 % there).
    bag, m = _run(SCENARIOS['stack_fig7_charge_state'](), tmp_path)
    assert bag.name == 'stack_fig7_charge_state'
    assert abs(m['strain_loaded'] - 0.68) <= 0.1  # the same bench as above
    # the target under the load (the paper's filter: 4.56 % on this seed); the ROS-free
    # replica of this run gives 0.62 % (de_stack_diagnostics fig7, seed 0)
    assert m['strain_error_loaded'] <= 1.0
    assert m['strain_error_unloaded'] <= 1.0
    assert m['force_error_loaded'] <= 4.0
    assert m['force_estimate_loaded'] == pytest.approx(2.0, abs=0.1)
    assert m['force_rise_time'] <= 20.0


def test_fig7_sensor_based_checks_the_force_only():
    # its strain is the laser reading: a strain error against the laser is 0 by construction
    sensor = SCENARIOS['stack_fig7_sensor']()
    assert [c.metric for c in sensor.checks] == ['force_error_loaded']
    assert 'by construction' in sensor.description
    self_sensing = SCENARIOS['stack_fig7_charge_state']()
    assert {c.metric for c in self_sensing.checks} >= {'strain_error_unloaded',
                                                       'strain_error_loaded'}


def test_fig13_force_feed_forward_on_the_blocked_stack(tmp_path):
    # shortened: 1.4 N at 0, 2.5 N from 12 ms, judged over 22-30 ms, 3PC, self-sensing
    bag, m = _run(fig13_force_steps('3pc', 'ekf', duration=0.03, window=(0.022, 0.03),
                         steps=(0.0, 0.012), forces=(1.4, 2.5)), tmp_path)
    assert m['blocks_unanswered'] == 0
    # "comparable to Fig. 8": the step within 0.05 N (0.2 mJ of Fig. 8) within 6 ms (5.55 ms
    # with the converter identified from Fig. 9, n = 2490, which charges with 3.1 W where the
    # n = 2000 the former 5 ms was set for charged with 3.8 W)
    assert m['settling_time_2'] <= 6.0
    # stack Eq. (21) at eps = 0 holds the load cell's force within 0.1 N (4 %) of the setpoint
    assert abs(m['force_mean_error']) <= 0.1
    # the EKF, which does not know the stack is blocked, keeps its strain near 0
    assert abs(m['strain_estimate_mean']) <= 0.05
    assert (bag / 'fig13_3pc_ekf.png').stat().st_size > 10_000


def test_fig14_force_control_compensates_a_one_percent_strain_step(tmp_path):
    # shortened: 2 N held, the drive steps the strain to 1 % at 20 ms, 30 ms after it
    bag, m = _run(fig14_force_under_strain_step('ekf', duration=0.05, step=(0.02, 0.01)), tmp_path)
    assert m['blocks_unanswered'] == 0
    assert m['force_before'] == pytest.approx(2.0, abs=0.1)
    assert m['strain_after'] == pytest.approx(1.0, abs=0.01)  # the drive arrived (%)
    # the step relieves the force at first (elastic tension of 1 %: 1.6 N) ...
    assert m['force_dip'] >= 0.3
    # ... and stack Eq. (21) with the estimated strain restores it: back within 0.1 N within
    # 20 ms (paper: "comparable to" Fig. 12's 15 ms)
    assert m['recovery_time'] <= 20.0
    assert abs(m['force_error_after']) <= 0.1
    assert (bag / 'fig14_3pc_ekf.png').stat().st_size > 10_000
