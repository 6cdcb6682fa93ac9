"""The estimator nodes' start lines name the node once."""

import pytest

from de_self_sensing.ekf_estimator_node import EkfEstimatorNode

pytestmark = pytest.mark.ros


@pytest.mark.parametrize('feedback', ['estimate', 'sensor'])
def test_ekf_start_line_does_not_repeat_the_node_name(ros_context, namespace, capfd, feedback):
    from rclpy.parameter import Parameter

    node = EkfEstimatorNode(context=ros_context, namespace=namespace,
                            parameter_overrides=[Parameter('feedback', value=feedback)])
    node.destroy_node()
    err = capfd.readouterr().err
    start = [line for line in err.splitlines() if f'feedback {feedback}' in line]
    assert len(start) == 1, err
    # rcutils prefixes the logger name ('[ns.ekf_estimator]: '); the message must not repeat it
    assert 'ekf_estimator]: feedback' in start[0], start[0]
    assert start[0].count('ekf_estimator') == 1, start[0]
