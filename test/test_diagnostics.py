"""
Every node of a running rig reports on ``/diagnostics``; ``de_diag`` prints one row per node
of the rig's namespace (level, message, counters) and exits 1 in one line when none reports.
"""

import os
import subprocess
import time

import pytest

from support.processes import executable

pytestmark = pytest.mark.ros



def de_diag(*args):
    return subprocess.run([executable('de_bringup', 'de_diag'), *args], capture_output=True,
                          text=True, timeout=60, env=os.environ.copy())


def test_a_running_rig_reports_one_row_per_node(namespace, tmp_path):
    rig = subprocess.Popen(
        [executable('de_bringup', 'de_run'), 'bench', 'constant_command', '--realtime',
         '--duration', '30', '--namespace', namespace, '--bag', str(tmp_path / 'run'),
         '-p', 'constant_command:voltage=100.0'],
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, env=os.environ.copy())
    try:
        deadline, rows = time.monotonic() + 60, {}
        def reported():  # both nodes, the bench with its block counters (after its start)
            return {'bench', 'recorder'} <= rows.keys() and any(
                field.startswith('watchdog_trips=') for field in rows['bench'])

        while time.monotonic() < deadline and not reported():
            done = de_diag('--namespace', namespace, '--wait', '2')
            rows = {line.split()[0].rsplit('/', 1)[-1]: line.split()
                    for line in done.stdout.splitlines()[1:]}
        assert reported(), done.stdout + done.stderr
        assert rows['bench'][1] == 'OK' and rows['recorder'][1] == 'OK', done.stdout
        assert done.stdout.splitlines()[0].split() == ['node', 'level', 'message', 'counters']
    finally:
        rig.terminate()
        rig.wait(timeout=30)


def test_no_rig_is_one_line_and_exit_1():
    done = de_diag('--namespace', '/nobody_here', '--wait', '1')
    assert done.returncode == 1
    assert done.stderr.strip().count('\n') == 0 and 'no node under /nobody_here/' in done.stderr
