"""de_setpoint sends one setpoint to a subscriber in the given namespace, or refuses."""

import os
from pathlib import Path
import subprocess
import sys

from de_interfaces.msg import Setpoint
import pytest
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node

from de_node_common.qos import SETPOINT_QOS

pytestmark = pytest.mark.ros
TOOL = Path(__file__).resolve().parents[3] / 'install/de_bringup/lib/de_bringup/de_setpoint'


def test_sends_one_setpoint(ros_context, namespace, spin_until):
    probe = Node('controller', context=ros_context, namespace=namespace)
    got = []
    probe.create_subscription(Setpoint, 'setpoint', got.append, SETPOINT_QOS)
    executor = SingleThreadedExecutor(context=ros_context)
    executor.add_node(probe)
    try:
        proc = subprocess.Popen([sys.executable, str(TOOL), '0.4e-3', '--at', '1.5',
                                 '--namespace', namespace, '--wait', '20'],
                                stdout=subprocess.PIPE, text=True, env=os.environ.copy())
        assert spin_until(executor, lambda: len(got) == 1, timeout=30.0)
        out, _ = proc.communicate(timeout=30)
        assert proc.returncode == 0, out
        assert got[0].value == 0.4e-3 and got[0].quantity == Setpoint.DISPLACEMENT
        assert got[0].header.stamp.sec == 1 and got[0].header.stamp.nanosec == 500_000_000
    finally:
        executor.shutdown()
        probe.destroy_node()


@pytest.mark.parametrize('args, match', [
    (['nan'], 'not finite'),
    (['1.0', '--at', '-2'], '--at must be'),
    (['1.0', '--wait', '0.2', '--namespace', '/nobody_here'], 'nobody subscribes'),
])
def test_refuses_without_sending(args, match):
    proc = subprocess.run([sys.executable, str(TOOL), *args], capture_output=True, text=True,
                          timeout=60, env=os.environ.copy())
    assert proc.returncode == 1
    assert match in proc.stderr and 'Traceback' not in proc.stderr
