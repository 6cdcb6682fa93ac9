"""
A driver that is not ours runs a paper scenario in real time: the stand-alone contract driver
(test/drivers) with its stand-in tube (``--plant tube``: its own capacitance law and mechanics,
none of our bench models) passes ``de_conform``, then ``de_scenario tube_closed_sine --realtime
--external-bench`` calibrates on it and runs Table III's sine, as a lab would on its own tube.
"""

import json
import os
from pathlib import Path
import signal
import subprocess
import sys

import pytest

from support.processes import executable

pytestmark = [pytest.mark.ros, pytest.mark.slow]

DRIVER = Path(__file__).resolve().parent / 'drivers' / 'contract_driver.py'
TUBE = ('--probe', '32:100', '--plant', 'tube', '--rated', '2100', '--watchdog', '0.1')



def start_driver(namespace, log):
    return subprocess.Popen([sys.executable, str(DRIVER), '--namespace', namespace, *TUBE],
                            stdout=log, stderr=subprocess.STDOUT, env=os.environ.copy())


def stop(driver):
    driver.send_signal(signal.SIGINT)
    driver.wait(timeout=10)


def test_a_lab_tube_driver_conforms_and_runs_table_iii_in_real_time(namespace, tmp_path):
    log = open(tmp_path / 'driver.log', 'w+')
    driver = start_driver(namespace, log)
    try:
        conform = subprocess.run(
            [executable('de_bringup', 'de_conform'), '--namespace', namespace,
             '--rated-voltage', '2100', '--probe', '32:100', '--duration-per-phase', '0.5',
             '--watchdog-limit', '0.2'],  # its own 0.1 s, plus a block and the tick
            capture_output=True, text=True, timeout=180)
    finally:
        stop(driver)
    assert conform.returncode == 0, conform.stdout + conform.stderr
    # Started afresh, as its first commander (the conformance check's node) is claimed for good.
    driver = start_driver(namespace, log)
    try:
        bag = tmp_path / 'table_iii'
        run = subprocess.run(
            [executable('de_bringup', 'de_scenario'), 'tube_closed_sine', '--realtime',
             '--external-bench', '--namespace', namespace, '--bag', str(bag)],
            capture_output=True, text=True, timeout=600)
    finally:
        stop(driver)
        log.close()
    text = run.stdout + run.stderr
    assert run.returncode == 0, text[-3000:]
    calibration = json.loads((Path(f'{bag}_calibration') / 'result.json').read_text())
    assert calibration['metrics']['fit_error_percent'] < 2.0, calibration
    result = json.loads((bag / 'result.json').read_text())
    # The scenario's own check (1.5 x the paper's 3 %), on a plant it was not tuned for.
    assert result['metrics']['error_percent'] < 4.5, result['metrics']
    assert result['realtime_health']['lost_blocks'] == 0, result['realtime_health']
    assert (bag / 'signals.png').stat().st_size > 0
    assert 'real-time health:' in text
