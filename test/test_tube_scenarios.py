"""
Tube scenarios (000_5ecb031110125d4a.txt) through the real graph, against the paper.

The calibration run (0.05 Hz sine, 0-2 kV, 80 s sim) fits the sensing model; then, with
that model in the estimator, the Table II validation run at the calibration frequency and
the tube Eq. 12 closed loop run at full length (bench + fft_estimator + pi_controller +
setpoint_waveform + recorder, lockstep, ~10 s wall in all). Tolerances are stated at each
assertion; where our number misses the issue's target the tolerance says by how much and the
README's results section explains why. The tube Eq. 12 runs are judged as ``de_scenario``
judges them, by the checks in their ``result.json``, and those checks are held to the paper's
number and the issue's tolerances written here.
"""

import dataclasses
import json
import math

import pytest

from de_bringup.graph.spec import NodeSpec
from de_bringup.scenarios.run import get_scenario
from de_bringup.scenarios.run import run_scenario

pytestmark = pytest.mark.ros

# "Self-sensing of Dielectric Tubular Actuator and Its Validation in Feedback Control"
# (papers/000_5ecb031110125d4a.txt), Sec. IV, on the multi-sine reference of tube Eq. 12:
# "The average tracking error is around 1.19%".
PAPER_TUBE_EQ12_ERROR_PERCENT = 1.19
# The standards of the issue for tube Eq. 12: the paper's method (static cubic, single-loop
# PI) within 2.5 x the paper's number, a known gap (RESULTS.md); the improved chain at most
# 1.0 %, below the paper.
PAPER_METHOD_TOLERANCE = 2.5
IMPROVED_CHAIN_LIMIT_PERCENT = 1.0


def _run(name, tmp_path, calibration=None):
    """Run a scenario; returns its bag and its result.json as written."""
    scenario = get_scenario(name)
    bag = tmp_path / name
    result, document = run_scenario(scenario, bag=bag, calibration=calibration,
                                    log=lambda _: None)
    assert not result.interrupted
    on_disk = json.loads((bag / 'result.json').read_text())
    assert on_disk['metrics'] == document['metrics']  # exact: JSON keeps a float's repr
    assert on_disk['checks'] == document['checks']
    return bag, on_disk


def _error_check(name):
    """The scenario's check on error_percent, as ``(low, high)``."""
    rule = next(c for c in get_scenario(name).checks if c.metric == 'error_percent')
    return rule.low, rule.high


@pytest.fixture(scope='module')
def calibration(tmp_path_factory, tube_calibration_run):
    # the session's calibration run (test/conftest.py), judged here; later runs go to tmp
    bag, document = tube_calibration_run
    assert document['scenario'] == 'tube_calibration'
    return tmp_path_factory.mktemp('tube'), bag / 'calibration.yaml', document['metrics']


def test_calibration_fits_the_cubic_within_two_percent(calibration):
    _, cal_file, m = calibration
    assert m['fit_error_percent'] <= 2.0  # the Table II target at 0.05 Hz
    # the 0-2 kV sine spans about 0.5 mm (the paper's 0.2-0.6 mm references lie inside)
    assert 0.4 <= m['displacement_range_mm'] <= 0.8
    assert 'model_coefficients' in cal_file.read_text()


def test_table_ii_at_the_calibration_frequency(calibration):
    tmp, cal_file, _ = calibration
    bag, document = _run('tube_open_sine_0.05', tmp, cal_file)
    err = document['metrics']['error_percent']
    # Paper 0.96 %; issue target <= 2 %. Measured 0.69 % (fresh noise, seed 1).
    assert err <= 2.0
    assert (bag / 'signals.png').stat().st_size > 10_000


@pytest.fixture(scope='module')
def eq12_paper_method(calibration):
    tmp, cal_file, _ = calibration
    return _run('tube_closed_eq12', tmp, cal_file)[1]


def test_tube_eq12_paper_method_tracks_within_its_tolerance(eq12_paper_method):
    document = eq12_paper_method
    m = document['metrics']
    assert document['paper']['error_percent'] == PAPER_TUBE_EQ12_ERROR_PERCENT
    # The paper's method (static cubic, single-loop PI). Paper 1.19 %: measured 2.50 %, a
    # known gap (the self-sensed displacement sits ~3 um below the laser at the closed loop's
    # 1.1-1.6 kV: creep that the 0.05 Hz calibration cannot see). Judged by the scenario's
    # check, which must be the tolerance: 2.5 x the paper, 2.98 %.
    assert _error_check('tube_closed_eq12') == (
        -math.inf, PAPER_METHOD_TOLERANCE * PAPER_TUBE_EQ12_ERROR_PERCENT)
    assert document['checks']['error_percent'], m['error_percent']
    # the loop tracks its own estimate closely: the self-sensing error is most of the error
    assert m['self_sensing_error_percent'] <= (
        PAPER_METHOD_TOLERANCE * PAPER_TUBE_EQ12_ERROR_PERCENT)
    assert m['real_time_factor'] > 1.0  # lockstep runs faster than real time


@pytest.fixture(scope='module')
def multisine_calibration(tmp_path_factory):
    tmp = tmp_path_factory.mktemp('tube_improved')
    bag, document = _run('tube_calibration_multisine', tmp)
    return tmp, bag / 'calibration.yaml', document['metrics']


def test_multisine_calibration_fits_the_rate_aware_model(multisine_calibration):
    _, cal_file, m = multisine_calibration
    text = cal_file.read_text()
    assert 'sensing_model: dynamic' in text and 'model_lowpass_times' in text
    assert 'feed_forward' in text  # the PI's static inverse comes from the same file
    # better than the paper's cubic on its own 0.05 Hz sine (0.68 %), on a harder drive
    assert m['fit_error_percent'] <= 1.0
    assert 0.2 <= m['time_constant_1_s'] < m['time_constant_2_s'] <= 100.0


def test_improved_chain_beats_the_paper_on_tube_eq12(multisine_calibration):
    tmp, cal_file, _ = multisine_calibration
    _, document = _run('tube_improved_eq12', tmp, cal_file)
    m = document['metrics']
    assert document['paper']['error_percent'] == PAPER_TUBE_EQ12_ERROR_PERCENT
    # The target for the improved chain: <= 1.0 % (paper 1.19 %), the scenario's
    # check. Measured 0.81 % (seeds 1-3 on the replica: 0.80-0.86 %).
    assert _error_check('tube_improved_eq12') == (-math.inf, IMPROVED_CHAIN_LIMIT_PERCENT)
    assert document['checks']['error_percent'], m['error_percent']
    # the literal reading, also below the paper
    assert m['paper_reading_percent'] <= PAPER_TUBE_EQ12_ERROR_PERCENT


def _short_sine(cal_file, tmp, name, *, preview=True, feed_forward=True):
    """tube_improved_sine for 40 s, with preview and / or feed-forward switched off."""
    scenario = get_scenario('tube_improved_sine')
    nodes = []
    for node in scenario.nodes:
        params = dict(node.parameters)
        if node.executable == 'pi_controller' and not preview:
            params['preview'] = 0.0
        nodes.append(NodeSpec(node.executable, params))
    calibrated = scenario.calibrated if feed_forward else ('fft_estimator',)
    scenario = dataclasses.replace(scenario, name=name, nodes=tuple(nodes), duration=40.0,
                                   calibrated=calibrated)
    bag = tmp / name
    _, document = run_scenario(scenario, bag=bag, calibration=cal_file, log=lambda _: None)
    return document['metrics']['error_percent']


def test_feed_forward_and_preview_each_lower_the_tracking_error(multisine_calibration):
    tmp, cal_file, _ = multisine_calibration
    both = _short_sine(cal_file, tmp, 'both')
    no_preview = _short_sine(cal_file, tmp, 'no_preview', preview=False)
    no_feed_forward = _short_sine(cal_file, tmp, 'no_ff', feed_forward=False)
    # replica: 0.76 % with both, 0.92 % without preview, 4.4 % without feed-forward
    assert both < no_preview
    assert both < no_feed_forward
    assert both <= 3.0  # Table III sine, paper 3.0 %


def test_the_ros_free_replica_gives_the_graph_numbers(calibration, eq12_paper_method):
    """de_identify and de_tune sweep on tube_loop: it must be the graph, to every digit."""
    from de_bringup.analysis.tube import fit_calibration
    from de_bringup.analysis.tube import tracking_error
    from de_bringup.replica.tube_loop import LoopSpec
    from de_bringup.replica.tube_loop import run_loop
    from de_controllers.waveforms import MultiSine
    from de_controllers.waveforms import PeriodicWaveform

    _, _, graph_cal = calibration
    cal_run = run_loop(LoopSpec(setpoint=PeriodicWaveform('sine', 0.0, 2000.0, 0.05).value,
                                duration=80.0, seed=0))
    cal = fit_calibration(cal_run, 20.0)
    assert cal.fit_error == pytest.approx(graph_cal['fit_error_percent'], rel=1e-9)
    run = run_loop(LoopSpec(setpoint=MultiSine().value, duration=120.0, feedback='estimate',
                            seed=1, model=cal.model))
    assert tracking_error(run, 20.0) == pytest.approx(
        eq12_paper_method['metrics']['error_percent'], rel=1e-9)
