"""
Estimates come from one claimed publisher: a second node's ``strain`` cannot take over a loop.

A lockstep tube rig in one process: the bench (tube on the HVA), a stand-in estimator that
answers each block with the bench's own displacement, the ``pi_controller`` and a constant
setpoint. An intruder publishes ``strain`` 100 s ahead at displacement 0, consistent stamps
that would resynchronise the stamp guard; the PI's commands must be those of the same run
without it, and the intruder's messages counted.
"""

from de_interfaces.msg import ActuatorCommand
from de_interfaces.msg import BenchTruth
from de_interfaces.msg import Setpoint
from de_interfaces.msg import StrainEstimate
import pytest
from rclpy.node import Node
from rclpy.parameter import Parameter

from de_controllers.pi_controller_node import PiControllerNode
from de_hw_sim.bench_node import BenchNode
from de_node_common.qos import DATA_QOS
from de_node_common.qos import SETPOINT_QOS

pytestmark = pytest.mark.ros

BLOCKS = 40
PERIOD_NS = 31_250_000  # 32 samples at 1024 Hz


def run_rig(graph, namespace, spin_until, intruder):
    """The PI's (last_index, voltage) of each block's answer, and its status counters."""
    ctx = graph.context
    bench = graph.add(BenchNode(context=ctx, namespace=namespace, parameter_overrides=[
        Parameter('transducer', value='tube'), Parameter('power_stage', value='hva'),
        Parameter('block_size', value=32), Parameter('seed', value=0),
        Parameter('duration', value=BLOCKS * 32 / 1024.0)]))
    pi = graph.add(PiControllerNode(context=ctx, namespace=namespace))
    est = graph.add(Node('estimator', context=ctx, namespace=namespace))
    pub_strain = est.create_publisher(StrainEstimate, 'strain', DATA_QOS)

    def estimate(truth: BenchTruth) -> None:  # the bench's laser as the "estimate"
        msg = StrainEstimate(last_index=truth.last_index, displacement=truth.displacement,
                             strain=truth.strain)
        msg.header.stamp = truth.header.stamp
        pub_strain.publish(msg)

    est.create_subscription(BenchTruth, 'truth', estimate, DATA_QOS)
    commands = []
    est.create_subscription(ActuatorCommand, 'command', commands.append, DATA_QOS)
    pub_sp = est.create_publisher(Setpoint, 'setpoint', SETPOINT_QOS)
    pub_sp.publish(Setpoint(quantity=Setpoint.DISPLACEMENT, value=0.4e-3))
    if intruder:
        rogue = graph.add(Node('intruder', context=ctx, namespace=namespace))
        pub = rogue.create_publisher(StrainEstimate, 'strain', DATA_QOS)
        sent = [0]

        def spoof() -> None:  # once the estimator is heard: 100 s ahead, displacement 0
            if not commands:
                return
            sent[0] += 1
            msg = StrainEstimate(last_index=32 * sent[0] + 31, displacement=0.0, strain=0.0)
            t = 100 * 10**9 + sent[0] * PERIOD_NS
            msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(t, 10**9)
            pub.publish(msg)

        rogue.create_timer(0.005, spoof)
    assert spin_until(graph.executor, lambda: bench.finished, timeout=60.0)
    spin_until(graph.executor, lambda: False, timeout=0.3)
    answers = [(c.last_index, c.voltage) for c in commands if (c.last_index + 1) % 32 == 0
               and c.last_index < 32 * BLOCKS]
    return answers, dict(pi.status.counts)


def test_a_spoofed_strain_stream_does_not_move_the_pi(ros_graph, namespace, spin_until):
    clean, _ = run_rig(ros_graph, namespace + '_clean', spin_until, intruder=False)
    spoofed, counts = run_rig(ros_graph, namespace + '_spoofed', spin_until, intruder=True)
    assert len(clean) >= BLOCKS - 1 and max(v for _, v in clean) > 100.0
    assert spoofed == clean
    assert counts.get('strain_ignored', 0) >= 5
    assert 'stamp_refused' not in counts and 'stamp_resync' not in counts
