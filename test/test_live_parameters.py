"""
Every parameter a node lets be set while it runs is applied while it runs (the SMC
took ``estimate_timeout`` live and kept the start value). The table below is the audit: each
live parameter, and the test that shows it applied; a node that grows a live parameter not in
it fails here until it is applied and listed, or declared read-only.
"""

import importlib

import pytest
from rclpy.parameter import Parameter

from de_bringup.graph.spec import NODE_REGISTRY

pytestmark = pytest.mark.ros

# node -> its live parameters (applied by its on-set callback; where it is tested)
LIVE = {
    'bench': {'lockstep_timeout', 'hold_start', 'exit_when_done'},  # test_bench_node/process
    'constant_command': {'mode', 'voltage', 'power', 'peak_current'},  # constant_command_node
    'ekf_estimator': {'measurement_noise', 'zeta_low', 'zeta_high', 'zeta_switch_charge',
                      'min_charge'},  # test_ekf_estimator_node, live changes validated
    'fft_estimator': set(),
    'load_profile': set(),
    'pi_controller': {'kp', 'ki', 'output_min', 'output_max', 'rate_limit', 'anti_windup',
                      'kaw', 'setpoint_weight'},  # test_pi_controller_node, live gain change
    'sample_stream': {'decimation'},  # test_sample_stream
    'setpoint_waveform': set(),
    'smc_controller': {'law', 'peak_current', 'peak_current_min', 'adaptive',
                       'magnetizing_inductance', 'hysteresis_increments', 'adapt_low',
                       'adapt_high', 'energy_max', 'omega_g', 'damping', 'switching_rate',
                       'voltage_max', 'strain_min', 'strain_max', 'force_max',
                       'estimate_timeout', 'feedforward_time',
                       'feedforward_strain_time'},  # test_smc_controller_node
}


def live_parameters(node):
    return {name for name in node._parameters
            if name != 'use_sim_time' and not node.describe_parameter(name).read_only}


@pytest.mark.parametrize('name', sorted(NODE_REGISTRY))
def test_every_live_parameter_is_one_the_node_applies(ros_context, namespace, name):
    module, cls = NODE_REGISTRY[name][1].split(':')
    node = getattr(importlib.import_module(module), cls)(context=ros_context,
                                                         namespace=namespace)
    try:
        assert live_parameters(node) == LIVE[name]
    finally:
        node.destroy_node()


def test_the_recorder_takes_nothing_live(ros_context, namespace, tmp_path):
    from de_bringup.nodes.recorder_node import RecorderNode

    node = RecorderNode(context=ros_context, namespace=namespace, parameter_overrides=[
        Parameter('bag', value=str(tmp_path / 'bag'))])
    try:
        assert live_parameters(node) == set()
    finally:
        node.close()
        node.destroy_node()
