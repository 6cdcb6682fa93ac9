"""
A recorded run drives a live graph again: ``de_bag play`` replays a bag's topics with the QoS
the recorder saw offered and with their recorded timing (scaled by ``--rate``) or in lockstep
with an answering topic.

One short open-loop tube run (bench, fft_estimator, PI in open loop, setpoint waveform) is
recorded through the runner; its ``voltage`` and ``current`` are replayed, from a
``de_bag play`` process, into a fresh ``fft_estimator`` in this process, whose capacitance
must be the recorded one. Every replay goes into a namespace of its own.
"""

import subprocess
import sys
import time

import numpy as np
import pytest
from rclpy.node import Node
from rclpy.qos import QoSProfile
from rclpy.qos import ReliabilityPolicy
import yaml

from de_bringup.analysis.series import read_series
from de_rosbag.opening import closing_bag
from de_bringup.graph.runner import run
from de_bringup.graph.spec import RunSpec
from de_bringup.scenarios.tube import open_loop_nodes
from de_interfaces.msg import CapacitanceEstimate
from de_interfaces.msg import Setpoint
from de_node_common.qos import SETPOINT_QOS
from de_self_sensing.fft_estimator_node import FftEstimatorNode
from support.processes import finish
from support.processes import launch
from rosgraph_msgs.msg import Clock as ClockMsg

pytestmark = pytest.mark.ros
DURATION = 2.0  # s of sim time: 64 blocks of 32 samples at 1024 Hz
DEEP = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE)


@pytest.fixture(scope='module')
def open_loop_bag(tmp_path_factory):
    """A recorded open-loop tube run: 0-2 kV sine at 0.05 Hz, the paper's estimator."""
    bag = tmp_path_factory.mktemp('play') / 'open_loop'
    result = run(RunSpec(nodes=open_loop_nodes('sine', 0.05), duration=DURATION, bag=bag),
                 log=lambda _: None)
    assert not result.interrupted and result.counts['/capacitance'] > 50
    return bag


def recorded_qos(bag):
    info = yaml.safe_load((bag / 'metadata.yaml').read_text())['rosbag2_bagfile_information']
    return {t['topic_metadata']['name']: t['topic_metadata']['offered_qos_profiles']
            for t in info['topics_with_message_count']}


def test_the_recorder_keeps_what_each_publisher_offered(open_loop_bag):
    qos = recorded_qos(open_loop_bag)
    # one publisher each: the setpoint source publishes transient-local (late controllers get
    # the setpoints published before them), the bench's samples are volatile
    assert [(p['reliability'], p['durability']) for p in qos['/setpoint']] == [
        ('reliable', 'transient_local')]
    for topic in ('/voltage', '/current', '/capacitance', '/command', '/truth', '/clock'):
        assert [(p['reliability'], p['durability']) for p in qos[topic]] == [
            ('reliable', 'volatile')], topic
    assert qos['/load'] == []  # nobody published a load: no offer to keep


def play(bag, namespace, *args):
    return subprocess.Popen(
        [sys.executable, '-m', 'de_bringup.tools.de_bag', 'play', str(bag), '--namespace',
         namespace, '--wait', '20', *args],
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)


def spin_while_all(graph, players, timeout=60.0):
    """
    Spin until every player of ``players`` (label -> (process, done)) has exited and its
    ``done()``; returns label -> the player's output.
    """
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline and any(
            proc.poll() is None or not done() for proc, done in players.values()):
        if any(proc.poll() for proc, _ in players.values()):  # failed: nothing more will come
            break
        graph.executor.spin_once(timeout_sec=0.01)
    outs = {}
    for label, (proc, _) in players.items():
        if proc.poll() is None:
            proc.kill()
        outs[label] = proc.communicate(timeout=10)[0]
    for label, (proc, _) in players.items():
        assert proc.returncode == 0, (label, outs[label])
    return outs


def spin_while(graph, proc, done, timeout=60.0):
    """Spin until ``proc`` has exited and ``done()``; returns the player's output."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline and (proc.poll() is None or not done()):
        if proc.poll():  # failed: nothing more will come
            break
        graph.executor.spin_once(timeout_sec=0.01)
    if proc.poll() is None:
        proc.kill()
    out = proc.communicate(timeout=10)[0]
    assert proc.returncode == 0, out
    return out


def test_a_replayed_run_drives_a_fresh_estimator_to_the_recorded_capacitance(
        open_loop_bag, ros_graph, namespace):
    # Two replays at once, each into a fresh estimator in a namespace of its own: one with the
    # recorded timing at twice the speed (and the bag's clock), one in lockstep with the
    # estimator's answers.
    recorded = read_series(open_loop_bag, 'capacitance', ['last_index', 'capacitance'])
    with closing_bag(open_loop_bag) as reader:
        conns = [c for c in reader.connections if c.topic == '/voltage']
        block_times = sorted({t for _, t, _ in reader.messages(connections=conns)})
    ctx = ros_graph.context
    replays = {}
    for label, pacing in (('rate', ['--rate', '2', '--clock']),
                          ('lockstep', ['--lockstep', 'capacitance'])):
        ns = f'{namespace}_{label}'
        ros_graph.add(FftEstimatorNode(context=ctx, namespace=ns))
        probe = ros_graph.add(Node('play_probe', context=ctx, namespace=ns))
        live, arrivals, clock = {}, [], []

        def on_estimate(msg, live=live, arrivals=arrivals):
            live[msg.last_index] = msg.capacitance
            arrivals.append(time.monotonic())

        probe.create_subscription(CapacitanceEstimate, 'capacitance', on_estimate, DEEP)
        probe.create_subscription(ClockMsg, f'{ns}/clock', lambda m, clock=clock: clock.append(
            m.clock.sec * 1_000_000_000 + m.clock.nanosec), DEEP)
        replays[label] = (play(open_loop_bag, ns, '--topics', 'voltage', 'current', *pacing),
                          live, arrivals, clock)
    outs = spin_while_all(ros_graph, {label: (proc, lambda live=live: len(live) >= len(
        recorded['last_index'])) for label, (proc, live, _, _) in replays.items()})

    for label, (_, live, arrivals, clock) in replays.items():
        out = outs[label]
        # the same windows give the same estimates, index by index
        assert sorted(live) == [int(i) for i in recorded['last_index']], (label, out)
        np.testing.assert_allclose([live[int(i)] for i in recorded['last_index']],
                                   recorded['capacitance'], rtol=1e-12, atol=0.0,
                                   err_msg=label)
        assert 'no answer' not in out, (label, out)
    _, _, arrivals, clock = replays['rate']
    # the recorded timing, twice as fast: 2 s of blocks over about 1 s of wall time
    span = (block_times[-1] - block_times[0]) * 1e-9
    assert arrivals[-1] - arrivals[0] >= 0.9 * span / 2.0
    assert clock == block_times  # --clock: the bag's time, once per block


def test_setpoints_are_replayed_transient_local_so_controllers_match_them(
        open_loop_bag, ros_graph, namespace):
    recorded = read_series(open_loop_bag, 'setpoint', ['value'])['value']
    probe = ros_graph.add(Node('controller_probe', context=ros_graph.context,
                               namespace=namespace))
    got = []
    # a controller's setpoint subscription: reliable and transient-local, which a volatile
    # publisher (what a replay without the recorded QoS offers) never matches
    sub = probe.create_subscription(Setpoint, 'setpoint', lambda m: got.append(m.value),
                                    SETPOINT_QOS)
    proc = play(open_loop_bag, namespace, '--topics', 'setpoint', '--rate', '20')
    out = spin_while(ros_graph, proc, lambda: len(got) >= len(recorded))
    assert 'no subscriber' not in out, out
    assert got == list(recorded)
    assert sub.get_publisher_count() == 0  # the player is gone


def test_bad_play_arguments_are_one_line_each(open_loop_bag, tmp_path):
    cases = [(['--topics', 'nope'], 'no topic /nope'),
             (['--rate', '0'], 'rate'),
             (['--rate', 'nan'], 'rate'),
             (['--lockstep', 'voltage'], 'lockstep'),
             (['--namespace', 'a b'], 'namespace')]
    # each a process of its own, all started at once
    started = [launch('de_bag', 'play', bag, *args)
               for bag, args in [*((open_loop_bag, args) for args, _ in cases),
                                 (tmp_path / 'none', [])]]
    done = [(out.returncode, out.stderr) for out in map(finish, started)]
    for (args, expected), (code, err) in zip(cases, done):
        assert code != 0, args
        lines = err.strip().splitlines()
        assert len(lines) == 1 and expected in lines[0], (args, err)
    code, err = done[-1]
    assert code == 1 and 'no such bag' in err
