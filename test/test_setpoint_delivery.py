"""
``de_setpoint`` delivers every setpoint to every subscriber it can see, or says it did not.

A live tube loop (bench tube/hva in lockstep, ``fft_estimator`` with a sensing model,
``pi_controller``) and a ``recorder`` run in this process; ``de_setpoint`` runs as the user runs
it, a process of its own, while the loop goes on. A setpoint was seen to reach the recorder
and never the controller, and three of seven reach the controller and not the bag: the tool
published when the first subscriber had matched and exited at once. Here each send must reach
both (the controller tracks it, the bag holds it) and the tool must name both; a node that
joins after the send gets it while the tool lingers (and the setpoint is the one given: value,
quantity, ``--at`` stamp); ``--wait-for`` waits for a named node; a setpoint the controller
refused is named and exits 1;
and a send nobody acknowledged exits 1.
"""

import signal
import subprocess
import time

from de_interfaces.msg import Setpoint
from de_interfaces.msg import StrainEstimate
import numpy as np
import pytest
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import DurabilityPolicy
from rclpy.qos import QoSProfile
from rclpy.qos import ReliabilityPolicy

from de_bringup.analysis.series import read_series
from de_bringup.nodes.recorder_node import RecorderNode
from de_controllers.pi_controller_node import PiControllerNode
from de_hw_sim.bench_node import BenchNode
from de_node_common.qos import DATA_QOS
from de_node_common.qos import SETPOINT_QOS
from de_self_sensing.fft_estimator_node import FftEstimatorNode
from support.processes import launch
from support.processes import start
from support.rigs import spin_while_running

pytestmark = pytest.mark.ros
# A linear sensing model around the tube's rest capacitance (0.6 mm per 20 pF), as in
# test_bad_inputs.py: the loop tracks its own estimate.
MODEL = [Parameter('model_coefficients', value=[2.8e-4, 3.0e-4, 0.0, 0.0]),
         Parameter('model_capacitance_ref', value=628e-12),
         Parameter('model_capacitance_scale', value=10e-12)]


def own_clock(namespace):
    """Node arguments that move ``/clock`` into ``namespace`` (no other run's clock here)."""
    return ['--ros-args', '-r', f'/clock:={namespace}/clock']


def finish(proc, graph, timeout=60.0):
    """Spin ``graph`` while the tool runs; returns (exit status, stdout, stderr)."""
    out, err = spin_while_running(proc, graph.executor, timeout)
    return proc.returncode, out, err


def spin_for(graph, seconds):
    deadline = time.monotonic() + seconds
    while time.monotonic() < deadline:
        graph.executor.spin_once(timeout_sec=0.01)


def test_every_setpoint_reaches_the_controller_and_the_recorder(ros_graph, namespace, tmp_path,
                                                                spin_until):
    # The loop in this process, the recorder started by hand in another one.
    ctx, args = ros_graph.context, own_clock(namespace)
    kw = {'context': ctx, 'namespace': namespace}
    bag = tmp_path / 'bag'
    recorder = start('de_bringup', 'recorder', namespace, subprocess.DEVNULL, f'bag:={bag}',
                     'stamps:=system', 'topics:=[setpoint]')
    try:
        bench = ros_graph.add(BenchNode(**kw, cli_args=args, parameter_overrides=[
            Parameter('transducer', value='tube'), Parameter('power_stage', value='hva'),
            Parameter('duration', value=3600.0), Parameter('lockstep_timeout', value=0.5)]))
        ros_graph.add(FftEstimatorNode(**kw, parameter_overrides=MODEL))
        ros_graph.add(PiControllerNode(**kw))
        strain = []
        probe = ros_graph.add(Node('probe', **kw))
        probe.create_subscription(StrainEstimate, 'strain', strain.append, DATA_QOS)
        assert spin_until(ros_graph.executor, lambda: len(strain) > 10
                          and probe.count_subscribers(f'{namespace}/setpoint') == 2, 30.0)
        sent = [0.5e-3, 0.3e-3]
        for k, value in enumerate(sent):
            # as a user sends them: plain (a step up), and naming the nodes that must have it
            # (a step down)
            named = ['--wait-for', 'pi_controller', 'recorder'] if k == 1 else []
            code, out, err = finish(launch('de_setpoint', value, '--namespace', namespace,
                                           *named), ros_graph)
            assert code == 0, err
            # the tool says who has it: the controller and the recorder, by name
            assert f'{namespace}/pi_controller' in out and f'{namespace}/recorder' in out, (out, err)
            # the loop tracks it: the self-sensed displacement settles at the setpoint
            mark = len(strain)
            assert spin_until(ros_graph.executor, lambda: len(strain) > mark + 200, 60.0)
            settled = np.array([m.displacement for m in strain[-32:]])
            assert abs(settled.mean() - value) < 0.02e-3, (value, settled.mean())
        assert bench.timeouts == 0
    finally:
        recorder.send_signal(signal.SIGINT)
        assert recorder.wait(timeout=20) == 0
    # and the bag holds every setpoint sent, in order
    assert list(read_series(bag, f'{namespace}/setpoint', ['value'])['value']) == sent


def test_a_subscriber_that_joins_after_the_send_gets_it(ros_graph, namespace, tmp_path,
                                                         spin_until):
    # The controller is there when the setpoint goes out; the recorder joins half a second
    # later (as a process discovered late does), while the tool lingers.
    kw = {'context': ros_graph.context, 'namespace': namespace}
    got = []
    probe = ros_graph.add(Node('pi_controller', **kw))
    probe.create_subscription(Setpoint, 'setpoint', got.append, SETPOINT_QOS)
    proc = launch('de_setpoint', '0.4e-3', '--at', '1.5', '--namespace', namespace, '--linger',
                  '3', '--wait', '20')
    assert spin_until(ros_graph.executor, lambda: got, timeout=30.0)
    # one setpoint, as given: the value, a displacement by default, applying from --at
    assert len(got) == 1 and got[0].value == 0.4e-3
    assert got[0].quantity == Setpoint.DISPLACEMENT
    assert got[0].header.stamp.sec == 1 and got[0].header.stamp.nanosec == 500_000_000
    spin_for(ros_graph, 0.5)
    recorder = ros_graph.add(RecorderNode(**kw, parameter_overrides=[
        Parameter('bag', value=str(tmp_path / 'bag')), Parameter('stamps', value='system'),
        Parameter('topics', value=['setpoint'])]))
    code, out, err = finish(proc, ros_graph)
    spin_for(ros_graph, 0.2)
    assert code == 0, err
    assert recorder.counts[f'{namespace}/setpoint'] == 1 and len(got) == 1
    assert f'{namespace}/recorder' in out and f'{namespace}/pi_controller' in out, out


def test_wait_for_waits_for_the_named_node(ros_graph, namespace, tmp_path, spin_until):
    # Someone else subscribes at once; the recorder named by --wait-for comes a second later.
    kw = {'context': ros_graph.context, 'namespace': namespace}
    got = []
    probe = ros_graph.add(Node('monitor', **kw))
    sub = probe.create_subscription(Setpoint, 'setpoint', got.append, SETPOINT_QOS)
    proc = launch('de_setpoint', '0.4e-3', '--namespace', namespace, '--wait', '30', '--linger',
                  '0', '--wait-for', 'recorder')
    assert spin_until(ros_graph.executor, lambda: sub.get_publisher_count() > 0, timeout=30.0)
    spin_for(ros_graph, 1.0)
    assert not got  # not sent before the named node is there
    recorder = ros_graph.add(RecorderNode(**kw, parameter_overrides=[
        Parameter('bag', value=str(tmp_path / 'bag')), Parameter('stamps', value='system'),
        Parameter('topics', value=['setpoint'])]))
    code, out, err = finish(proc, ros_graph)
    spin_for(ros_graph, 0.2)
    assert code == 0, err
    assert recorder.counts[f'{namespace}/setpoint'] == 1 and len(got) == 1
    assert f'{namespace}/recorder' in out and f'{namespace}/monitor' in out, out


def test_wait_for_a_node_that_never_comes_sends_nothing(ros_graph, namespace, spin_until):
    kw = {'context': ros_graph.context, 'namespace': namespace}
    got = []
    probe = ros_graph.add(Node('monitor', **kw))
    probe.create_subscription(Setpoint, 'setpoint', got.append, SETPOINT_QOS)
    code, out, err = finish(launch('de_setpoint', '0.4e-3', '--namespace', namespace, '--wait',
                                   '1.5', '--wait-for', 'pi_controller'), ros_graph)
    spin_for(ros_graph, 0.3)
    assert code == 1 and not got
    assert f'{namespace}/pi_controller' in err and 'not sent' in err, err
    assert len(err.strip().splitlines()) == 1 and 'Traceback' not in err


def test_a_send_nobody_acknowledged_exits_1(ros_graph, namespace, spin_until):
    # A best-effort subscriber matches a reliable publisher but never acknowledges: the tool
    # cannot know that anyone has the setpoint, and says so.
    kw = {'context': ros_graph.context, 'namespace': namespace}
    got = []
    probe = ros_graph.add(Node('viewer', **kw))
    probe.create_subscription(Setpoint, 'setpoint', got.append, QoSProfile(
        depth=10, reliability=ReliabilityPolicy.BEST_EFFORT,
        durability=DurabilityPolicy.VOLATILE))
    code, out, err = finish(launch('de_setpoint', '0.4e-3', '--namespace', namespace,
                                   '--linger', '0'), ros_graph)
    assert code == 1, out
    assert f'{namespace}/viewer' in err and 'best effort' in err, err


def test_a_setpoint_the_controller_refused_is_named_and_exits_1(ros_graph, namespace):
    # 5 cm is outside the PI's accepted 0 .. 1 cm: it acknowledges the message, refuses the
    # setpoint and counts it in its diagnostics; the tool says so instead of "received".
    controller = ros_graph.add(PiControllerNode(context=ros_graph.context, namespace=namespace))
    code, out, err = finish(launch('de_setpoint', '0.05', '--namespace', namespace, '--wait',
                                   '20', '--wait-for', 'pi_controller'), ros_graph)
    assert controller.status.counts.get('setpoint_refused') == 1
    assert code == 1, (out, err)
    assert f'{namespace}/pi_controller refused it' in err, err
    assert 'outside the accepted range' in err and 'Traceback' not in err, err
