"""
``de_run`` checks the composed graph before it releases the bench.

``bench fft_estimator pi_controller setpoint_waveform`` without a calibration crawled at 0.03x
real time (the PI waited for a displacement the estimator, with no sensing model, never
publishes) with a warning per block and nothing naming the cause. Such a graph is refused in
one line that names the missing ``--params-file``; a publisher outside the run counts.
"""

import os
import time

import pytest

from de_bringup.graph.spec import NodeSpec
from de_bringup.graph.spec import RunSpec
from support.processes import finish
from support.processes import launch

pytestmark = pytest.mark.ros

TUBE = ['-p', 'bench:transducer=tube', '-p', 'bench:power_stage=hva']


@pytest.fixture(scope='module')
def refusals():
    """
    The two refused graphs, each a de_run of its own in a namespace of its own, started at
    once: name -> (completed process, namespace, wall s until it exited).
    """
    t0 = time.monotonic()
    started = {
        'pi': launch('de_run', 'bench', 'fft_estimator', 'pi_controller', 'setpoint_waveform',
                     *TUBE, '--namespace', f'/t{os.getpid()}_check_pi', '--duration', '2'),
        'clock': launch('de_run', 'bench', 'constant_command', 'load_profile', '--realtime',
                        '--namespace', f'/t{os.getpid()}_check_clock', '--duration', '2')}
    done = {}
    for name, proc in started.items():
        out = finish(proc, timeout=60)
        done[name] = (out, f'/t{os.getpid()}_check_{name}', time.monotonic() - t0)
    return done


def test_an_estimate_feedback_pi_without_a_sensing_model_is_refused_naming_the_params_file(
        refusals):
    out, namespace, wall = refusals['pi']
    assert out.returncode == 1, out.stderr
    assert wall < 20.0  # it crawled for 64 lockstep timeouts before
    errors = [line for line in out.stderr.splitlines() if line.startswith('de_run: error:')]
    assert len(errors) == 1, out.stderr
    assert f'{namespace}/pi_controller subscribes {namespace}/strain' in errors[0]
    assert '--params-file fft_estimator:' in errors[0]
    assert 'no command answered' not in out.stderr and 'Traceback' not in out.stderr


def test_a_clock_timed_node_on_a_real_time_bench_is_refused(refusals):
    out, namespace, _ = refusals['clock']
    assert out.returncode == 1, out.stderr
    error = out.stderr.strip().splitlines()[-1]
    assert error.startswith('de_run: error: the graph cannot run: '
                            f'{namespace}/load_profile subscribes /clock'), error
    assert 'real-time bench publishes no /clock' in error


def test_a_publisher_outside_the_run_satisfies_the_check(ros_context, namespace):
    # bench + pi_controller in the run, the estimate from a node started by hand
    from de_interfaces.msg import StrainEstimate
    from rclpy.node import Node

    from de_bringup.graph.runner import run

    outside = Node('hand_started_estimator', namespace=namespace, context=ros_context)
    outside.create_publisher(StrainEstimate, 'strain', 10)
    try:
        result = run(RunSpec(nodes=(NodeSpec('bench', {'transducer': 'tube',
                                                       'power_stage': 'hva'}),
                                    NodeSpec('pi_controller')),
                             duration=0.03, namespace=namespace), log=lambda _: None)
    finally:
        outside.destroy_node()
    assert result.sim_time >= 0.03


def test_setpoints_loads_and_commands_may_come_later():
    from de_bringup.graph.graph_check import graph_problems

    spec = RunSpec(nodes=(NodeSpec('bench'),), duration=1.0)
    subscriptions = [('/bench', '/command'), ('/bench', '/load'),
                     ('/pi_controller', '/setpoint'), ('/pi_controller', '/strain')]
    problems = graph_problems(spec, subscriptions, set(), lambda topic: False)
    assert len(problems) == 1 and problems[0].startswith('/pi_controller subscribes /strain')
    assert graph_problems(spec, subscriptions, {'/strain'}, lambda topic: False) == []
