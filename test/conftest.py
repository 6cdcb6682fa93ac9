"""Fixtures shared by the tests of test/ (the root conftest.py has the ROS setup)."""

import pytest


@pytest.fixture(scope='session')
def tube_calibration_file(tmp_path_factory):
    """
    The sensing-model file of one ``tube_calibration`` run (80 s sim), made once per session
    for the tests that need a calibrated tube loop but do not judge the calibration itself
    (test_tube_scenarios does, on a run of its own).
    """
    from de_bringup.scenarios.run import get_scenario
    from de_bringup.scenarios.run import run_scenario

    bag = tmp_path_factory.mktemp('tube_calibration') / 'bag'
    result, _ = run_scenario(get_scenario('tube_calibration'), bag=bag, log=lambda _: None)
    assert not result.interrupted
    return bag / 'calibration.yaml'
