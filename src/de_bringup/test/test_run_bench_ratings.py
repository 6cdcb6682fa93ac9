"""
The recorder keeps the identity and ratings of the node that publishes ``voltage``, whatever
its name (a lab's driver node), and those of them it declares (an RC or tube bench has no
``rated_energy``).
"""

import json

import pytest
from rclpy.parameter import Parameter

from de_bringup.nodes.recorder_node import RecorderNode
from de_hw_sim.bench_node import BenchNode
from de_rosbag.opening import bag_custom_data

pytestmark = pytest.mark.ros


def test_a_bench_of_another_name_gives_the_bag_the_ratings_it_declares(
        ros_graph, namespace, spin_until, tmp_path):
    ctx = ros_graph.context
    ros_graph.add(BenchNode(context=ctx, namespace=namespace,
                            cli_args=['--ros-args', '-r', '__node:=lab_driver'],
                            parameter_overrides=[Parameter('rated_voltage', value=800.0)]))
    bag = tmp_path / 'ratings'
    recorder = ros_graph.add(RecorderNode(
        context=ctx, namespace=namespace,
        parameter_overrides=[Parameter('bag', value=str(bag))]))
    assert spin_until(ros_graph.executor, recorder.ask_the_bench, timeout=20.0)
    assert recorder.bench_node() == f'{namespace}/lab_driver'
    recorder.close()
    assert json.loads(bag_custom_data(bag)['bench']) == {
        'transducer': 'rc', 'power_stage': 'ideal', 'sample_rate': 1024.0,
        'rated_voltage': 800.0}
