"""
Faults survived: a controller process killed mid-run in real time, two rigs side by side.

Real processes on the real middleware: the bench in this process, the controller started from
its installed executable and killed with SIGKILL.

The SIGKILL test runs in a pytest process of its own: Fast DDS leaves the killed process's
shared-memory ports behind, and the process that shared them can crash when it later releases
them (seen twice in ~6 full runs, always in the test process, after this test had passed;
docs/SAFETY.md); the wrapper took such a crash after a pass as a warning. The session now runs
DDS without shared memory (root conftest.py), which takes that crash away: the wrapper fails on
any exit but 0, and the isolation stays as a fence, so that a crash cannot take the rest of the
suite with it.
"""

import os
from pathlib import Path
import signal
import subprocess
import sys
import time

from de_interfaces.msg import BenchTruth
import numpy as np
import pytest
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter

from de_bringup.analysis.series import read_series
from de_bringup.nodes.recorder_node import RecorderNode
from de_hw_sim.bench_node import BenchNode
from de_node_common.qos import DATA_QOS
from de_node_common.stamps import stamp_ns
from support.processes import executable

pytestmark = pytest.mark.ros


ISOLATED = 'DE_TEST_ISOLATED'


def test_killed_controller_leaves_the_tube_at_zero_volts_within_two_blocks(tmp_path):
    """The test below, in a pytest process of its own (module docstring)."""
    if os.environ.get(ISOLATED) == '1':
        pytest.skip('the isolated run is the body itself')
    body = f'{__file__}::test_killed_controller_body'
    done = subprocess.run(
        [sys.executable, '-m', 'pytest', body, '-q', '-p', 'no:cacheprovider',
         '--basetemp', str(tmp_path / 'isolated')],
        env={**os.environ, ISOLATED: '1'}, capture_output=True, text=True, timeout=300,
        cwd=Path(__file__).resolve().parents[1])
    out = done.stdout + done.stderr
    # a crash at teardown failed nothing before the session left shared memory (docstring);
    # without it, any crash is a failure
    assert '1 passed' in out and done.returncode == 0, out[-3000:]


@pytest.mark.skipif(os.environ.get(ISOLATED) != '1',
                    reason='run by the test above in a process of its own')
def test_killed_controller_body(ros_context, namespace, spin_until, tmp_path):
    bench = BenchNode(context=ros_context, namespace=namespace, parameter_overrides=[
        Parameter('transducer', value='tube'), Parameter('power_stage', value='hva'),
        Parameter('lockstep', value=False), Parameter('probe_amplitude', value=0.0),
        Parameter('duration', value=30.0)])
    recorder = RecorderNode(context=ros_context, namespace=namespace, parameter_overrides=[
        Parameter('bag', value=str(tmp_path / 'bag')), Parameter('stamps', value='system')])
    probe = Node('probe', context=ros_context, namespace=namespace)
    truth = []
    probe.create_subscription(BenchTruth, 'truth', truth.append, DATA_QOS)
    executor = SingleThreadedExecutor(context=ros_context)
    for n in (bench, recorder, probe):
        executor.add_node(n)
    child = subprocess.Popen(
        [executable('de_controllers', 'constant_command'), '--ros-args', '-r',
         f'__ns:={namespace}', '-p', 'voltage:=1000.0'], env=os.environ.copy())
    period_ns = round(32 / 1024 * 1e9)  # the tube bench's block

    def keeping_up():
        # running at 1 kV (v_p reaches the command within a block or two) and in real time:
        # the newest truth's last sample lies within two blocks of now (a starting bench on a
        # busy host was 23 blocks behind and caught up in bursts: blocks of its past then
        # arrived after the kill and were counted as after it)
        return (len(truth) > 20 and truth[-1].voltage_p > 990.0
                and time.time_ns() - stamp_ns(truth[-1].header.stamp) < 2 * period_ns)

    try:
        assert spin_until(executor, keeping_up, timeout=30.0)
        t_kill = time.time_ns()  # the bench's stamps: system time of each block's last sample
        child.send_signal(signal.SIGKILL)
        child.wait(timeout=10)
        # What the tube saw after the kill, by the bench's sample clock: the block in flight,
        # then at most two more at 1 kV (the watchdog: 1.5 blocks of silence); every block
        # ending 4 blocks after the kill or later at 0 V, 16 of them here (>= 11 of those in
        # the recording, which may lack the last two: checked below)
        late = t_kill + 4 * period_ns
        assert spin_until(executor, lambda: stamp_ns(truth[-1].header.stamp)
                          >= late + 15 * period_ns, timeout=10.0)
        v_p = np.array([m.voltage_p for m in truth if stamp_ns(m.header.stamp) >= late])
        assert v_p.size >= 16 and np.all(np.abs(v_p) < 5.0), v_p[:6]
        assert bench.watchdog_trips >= 1  # (a slow child start-up may trip it once more)
        n_truth = len(truth)
    finally:
        if child.poll() is None:
            child.kill()
        executor.shutdown()
        recorder.close()
        for n in (probe, recorder, bench):
            n.destroy_node()
    # the recorder kept recording through the fault
    recorded = read_series(tmp_path / 'bag', f'{namespace}/truth', ['voltage_p'])['voltage_p']
    assert recorded.size >= n_truth - 2 and np.sum(np.abs(recorded) < 5.0) >= 10


def test_two_rigs_in_two_namespaces_do_not_hear_each_other(ros_context, namespace, spin_until):
    from de_controllers.constant_command_node import ConstantCommandNode

    rigs = {f'{namespace}/a': 100.0, f'{namespace}/b': 300.0}
    nodes, truth = [], {}
    probe = Node('probe', context=ros_context, namespace=namespace)
    for rig, volts in rigs.items():
        remap = ['--ros-args', '-r', f'/clock:={rig}/clock']
        nodes.append(BenchNode(context=ros_context, namespace=rig, cli_args=remap,
                               parameter_overrides=[Parameter('duration', value=1.0),
                                                    Parameter('rc_resistance', value=1e3)]))
        nodes.append(ConstantCommandNode(context=ros_context, namespace=rig, cli_args=remap,
                                         parameter_overrides=[Parameter('voltage', value=volts)]))
        truth[rig] = []
        probe.create_subscription(BenchTruth, f'{rig}/truth', truth[rig].append, DATA_QOS)
    executor = SingleThreadedExecutor(context=ros_context)
    for n in (*nodes, probe):
        executor.add_node(n)
    try:
        assert spin_until(executor, lambda: all(len(t) >= 32 for t in truth.values()),
                          timeout=30.0)
        for rig, volts in rigs.items():
            # each bench sees only its own controller, and settles at its own command
            assert probe.count_publishers(f'{rig}/command') == 1
            assert probe.count_publishers(f'{rig}/clock') == 1
            assert truth[rig][-1].voltage_p == pytest.approx(volts, rel=1e-6)
            assert [m.last_index for m in truth[rig]] == [32 * k + 31 for k in range(32)]
        assert probe.count_publishers('/clock') == 0  # no rig talks on the shared clock
    finally:
        executor.shutdown()
        for n in (probe, *nodes):
            n.destroy_node()
