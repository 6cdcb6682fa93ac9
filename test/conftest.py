"""Fixtures shared by the tests of test/ (the root conftest.py has the ROS setup)."""

import json

import pytest


@pytest.fixture(scope='session')
def tube_calibration_run(tmp_path_factory):
    """One ``tube_calibration`` run (80 s sim) per session, read only: (bag, result.json)."""
    from de_bringup.scenarios.run import get_scenario
    from de_bringup.scenarios.run import run_scenario

    bag = tmp_path_factory.mktemp('tube_calibration') / 'tube_calibration'
    result, _ = run_scenario(get_scenario('tube_calibration'), bag=bag, log=lambda _: None)
    assert not result.interrupted
    return bag, json.loads((bag / 'result.json').read_text())


@pytest.fixture(scope='session')
def tube_calibration_file(tube_calibration_run):
    """The sensing-model file (fft_estimator parameters) of :func:`tube_calibration_run`."""
    bag, _ = tube_calibration_run
    return bag / 'calibration.yaml'
