"""
``de_setpoint`` to a real-time rig: each setpoint in the bag at the time it was sent.

A real-time tube loop (``de_run bench fft_estimator pi_controller --realtime``, recorded) gets
three setpoints from ``de_setpoint`` as a user sends them. A setpoint used to be stamped 0
("from the next estimate on"): the bag then held them at t = 0 beside data at 1.8e9 s, so
``de_bag plot`` drew a useless figure and ``de_bag csv`` could not say when they were sent.
Now each send exits 0 naming the controller and the recorder, and the bag holds each setpoint
stamped in system time while its send ran, on the time axis of the data (``de_bag plot``'s
series from the bag's start, ``de_bag csv``'s ``t``); the controller applies each within a few
blocks of its stamp. How long a send takes is measured by scripts/measure_setpoint_sends.py,
not asserted here.
"""

import os
import signal
import subprocess
import threading
import time

import numpy as np
import pytest

from de_bringup.analysis.series import plot_data
from de_bringup.analysis.series import read_series
from support.processes import executable
from support.processes import tool

pytestmark = pytest.mark.ros
BLOCK = 32 / 1024  # s, the tube bench's block


def test_each_setpoint_is_in_the_bag_at_its_send_time(tmp_path, namespace,
                                                      tube_calibration_file):
    bag = tmp_path / 'rt'
    run = subprocess.Popen(
        [executable('de_bringup', 'de_run'), 'bench', 'fft_estimator', 'pi_controller',
         '--realtime', '--duration', '600', '-p', 'bench:transducer=tube',
         '-p', 'bench:power_stage=hva', '--params-file',
         f'fft_estimator:{tube_calibration_file}', '--namespace', namespace, '--bag', str(bag)],
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, env=os.environ.copy())
    log, running = [], threading.Event()

    def follow():
        for line in run.stdout:
            log.append(line)
            if line.startswith('wall '):  # progress: the bench is released, the bag records
                running.set()

    threading.Thread(target=follow, daemon=True).start()
    sent = []
    try:
        assert running.wait(120.0), ''.join(log)
        for value in (0.3e-3, 0.5e-3, 0.2e-3):
            before = time.time()
            out = tool('de_setpoint', f'{value:g}', '--namespace', namespace, '--wait-for',
                       'pi_controller', 'recorder', timeout=60)
            after = time.time()
            assert out.returncode == 0, out.stderr
            assert 'system time' in out.stdout, out.stdout  # the base it stamped in
            assert f'{namespace}/pi_controller' in out.stdout, out.stdout
            assert f'{namespace}/recorder' in out.stdout, out.stdout
            sent.append((value, before, after))
    finally:
        run.send_signal(signal.SIGINT)
        code = run.wait(timeout=60)
    assert code in (0, 130), ''.join(log[-20:])
    topic = f'{namespace}/setpoint'
    recorded = read_series(bag, topic, ['value'])
    assert list(recorded['value']) == [value for value, _, _ in sent]
    for stamp, (value, before, after) in zip(recorded['t'], sent):
        # stamped while its send ran: the system time when it went out
        assert before <= stamp <= after, (value, before, stamp, after)
    # de_bag csv's t (the time it came into force) is that of the send, a few ms after its
    # stamp at most (the recorder's receive time)
    shown = read_series(bag, topic, ['value'], setpoints_in_force=True)
    assert np.all(shown['t'] - recorded['t'] < 0.5), shown['t'] - recorded['t']
    # de_bag plot: one time axis, the data and the setpoints both in system time
    data = plot_data(bag, [(topic, 'value'), (f'{namespace}/truth', 'displacement')])
    assert data.bag_time
    truth_t = data.series[1].t
    assert np.all((data.series[0].t > truth_t[0]) & (data.series[0].t < truth_t[-1]))
    # the controller applies each from its stamp on: the first command answering an estimate
    # stamped at or after it moves, within a few blocks (no offset of the wall clock)
    commands = read_series(bag, f'{namespace}/command', ['voltage'])
    for stamp in recorded['t']:
        before = commands['voltage'][commands['t'] < stamp]
        later = commands['t'] >= stamp
        moved = np.abs(commands['voltage'][later] - before[-1]) > 50.0
        assert moved.any()
        delay = commands['t'][later][np.argmax(moved)] - stamp
        assert delay <= 4 * BLOCK, delay
