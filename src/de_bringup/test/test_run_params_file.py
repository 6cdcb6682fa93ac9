"""
``de_run --params-file`` reads a ROS 2 parameter file as ROS 2 does.

A ``/nowhere/constant_command`` section was applied to a root-namespace node: the runner had
its own key matching. The sections that apply are now those rcl applies to a node started with
``--ros-args --params-file`` (the node's full name, ``/*`` and ``/**``, later sections winning),
which each case here checks against a real rclpy node; a file with no section for the node is
refused; an integer given for a float parameter is converted by the runner, while the node
itself keeps ROS 2's strict typing.
"""

import pytest

from de_bringup.graph.de_run import build_arg_parser
from de_bringup.graph.parameters import load_params_file
from de_bringup.graph.spec import RunError
from de_bringup.graph.de_run import spec_from_args
from support.processes import de_run
from support.processes import executable
from support.processes import run

pytestmark = pytest.mark.ros

SECTIONS = ['/**', '/**/constant_command', 'constant_command', '/constant_command',
            '/nowhere/constant_command', '/*/constant_command', '/nowhere/*', '/nowhere/**',
            '/**/bench', '/a/**/constant_command']


def ros2_applies(context, path, namespace):
    """What rcl gives a constant_command node started with --ros-args --params-file path."""
    from rclpy.node import Node

    node = Node('constant_command', namespace=namespace, context=context,
                cli_args=['--ros-args', '--params-file', str(path)], use_global_arguments=False,
                automatically_declare_parameters_from_overrides=True)
    try:
        # (less the two rclpy declares itself)
        names = set(node.list_parameters([], 0).names) - {
            'use_sim_time', 'start_type_description_service'}
        return {name: node.get_parameter(name).value for name in names}
    finally:
        node.destroy_node()


@pytest.mark.parametrize('namespace', ['', '/nowhere', '/a/b'])
@pytest.mark.parametrize('section', SECTIONS)
def test_a_section_applies_where_ros2_applies_it(ros_context, tmp_path, section, namespace):
    path = tmp_path / 'p.yaml'
    path.write_text(f'{section}:\n  ros__parameters:\n    voltage: 5.0\n')
    assert load_params_file(path, 'constant_command', namespace) == \
        ros2_applies(ros_context, path, namespace)


@pytest.mark.parametrize('order', [('/**', 'constant_command'), ('constant_command', '/**')])
def test_later_sections_win_as_in_ros2(ros_context, tmp_path, order):
    path = tmp_path / 'p.yaml'
    path.write_text(''.join(f'{key}:\n  ros__parameters:\n    voltage: {i + 1}.0\n'
                            f'    power: {i}\n' for i, key in enumerate(order)))
    ours = load_params_file(path, 'constant_command')
    assert ours == ros2_applies(ros_context, path, '') == {'voltage': 2.0, 'power': 1}


def test_a_file_without_a_section_for_the_node_is_refused_in_one_line(tmp_path):
    path = tmp_path / 'p.yaml'
    path.write_text('/nowhere/constant_command:\n  ros__parameters:\n    voltage: 5.0\n')
    args = build_arg_parser().parse_args(
        ['bench', 'constant_command', '--duration', '1',
         '--params-file', f'constant_command:{path}'])
    with pytest.raises(RunError, match='no section of it is for /constant_command '
                                       r'\(it has /nowhere/constant_command') as info:
        spec_from_args(args)
    assert '\n' not in str(info.value)
    args.namespace = '/nowhere'
    spec = spec_from_args(args)
    assert dict(spec.nodes[1].parameters) == {'voltage': 5.0}


def test_an_integer_for_a_float_parameter_is_converted_by_the_runner(tmp_path, namespace):
    path = tmp_path / 'p.yaml'
    path.write_text('/**:\n  ros__parameters:\n    voltage: 100\n    voltag: 1.0\n')
    out = de_run('bench', 'constant_command', '--namespace', namespace, '--params-file',
                 f'constant_command:{path}', '-p', 'bench:lockstep_timeout=2', '--duration',
                 '0.1', timeout=60,
                 cwd=tmp_path)  # its default bag (bags/run_*) there, not in the checkout
    assert out.returncode == 0, out.stderr
    assert 'answering every voltage block with VOLTAGE 100 V' in out.stderr
    # a misspelled name in the file: a warning with the nearest declared name
    assert "parameter 'voltag' is not declared" in out.stdout
    assert "did you mean 'voltage'?" in out.stdout


def test_the_node_itself_keeps_strict_typing():
    out = run([executable('de_controllers', 'constant_command'), '--ros-args', '-p',
               'voltage:=100'], timeout=30)
    assert out.returncode == 2
    assert "expecting type 'DOUBLE'" in out.stderr
