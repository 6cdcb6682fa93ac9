"""
``de_topic``, ``de_param`` and ``de_node`` (``./de topic|param|node``) against a live rig: our
bench (rc load, real time, 1024 Hz, 32 samples: 32 blocks/s) and a ``pi_controller``
(open loop: it answers each ``voltage`` block with the VOLTAGE setpoint in force), each a
process of its own in a namespace, as ``ros2 run`` starts them. Each verb's output is
checked; a parameter change is applied and one refused as the node decides; a dump is a
``--params-file`` the node starts with; bad input is one line and exit 1.
"""

import os
import subprocess

import pytest

from support.processes import executable
from support.processes import finish as done
from support.processes import launch
from support.processes import stop

pytestmark = pytest.mark.ros

RATE, BLOCK = 1024.0, 32


def start(args, log=subprocess.DEVNULL):
    return subprocess.Popen(args, stdout=log, stderr=subprocess.STDOUT, env=os.environ.copy())


def cli(tool, *args):
    """Start ``de_TOOL ARGS`` (it runs beside the others); :func:`done` collects it."""
    return launch(f'de_{tool}', *args)


def run(tool, *args):
    return done(cli(tool, *args))


def pi_controller(namespace, *ros_args):
    return start([executable('de_controllers', 'pi_controller'), '--ros-args', '-r',
                  f'__ns:={namespace}', '-p', 'feedback:=none', *ros_args])


@pytest.fixture(scope='module')
def rig():
    """The namespace of a running bench and pi_controller (two processes)."""
    namespace = f'/t{os.getpid()}_cli'
    procs = [start([executable('de_hw_sim', 'bench'), '--ros-args', '-r', f'__ns:={namespace}',
                    '-p', 'lockstep:=false', '-p', 'commander:=pi_controller',
                    '-p', f'sample_rate:={RATE}', '-p', f'block_size:={BLOCK}']),
             pi_controller(namespace)]
    try:
        # the bench starts once its commander is up: the rig runs when a block is heard
        ready = run('topic', 'echo', '--once', f'{namespace}/voltage', '--spin-time', '30',
                    '--timeout', '30')
        assert ready.returncode == 0, ready.stderr
        yield namespace
    finally:
        for proc in procs:
            stop(proc)


@pytest.fixture(scope='module')
def seen(rig):
    """The reading verbs, all at once against the rig: name -> completed process."""
    ns = rig
    pi = f'{ns}/pi_controller'
    calls = {
        'node list': ('node', 'list'),
        'node info': ('node', 'info', 'pi_controller', '--ros-args', '-r', f'__ns:={ns}'),
        'topic list': ('topic', 'list', '-t'),
        'topic info': ('topic', 'info', 'setpoint', '--ros-args', '-r', f'__ns:={ns}'),
        'topic info -v': ('topic', 'info', '-v', f'{ns}/setpoint'),
        'echo': ('topic', 'echo', '--once', f'{ns}/voltage'),
        'echo no-arr': ('topic', 'echo', '--once', '--no-arr', f'{ns}/voltage'),
        'echo field': ('topic', 'echo', '--times', '2', '--field', 'sample_rate',
                       f'{ns}/voltage'),
        'bw': ('topic', 'bw', f'{ns}/voltage', '--times', '2'),
        'param list': ('param', 'list', pi),
        'param get': ('param', 'get', pi, 'feedback'),
        'describe': ('param', 'describe', pi, 'kp', 'feedback'),
        'unknown topic': ('topic', 'echo', f'{ns}/no_such_topic', '--spin-time', '1'),
        'unknown node': ('param', 'get', f'{ns}/no_such_node', 'kp', '--timeout', '1'),
        'bad field': ('topic', 'pub', '--once', f'{ns}/setpoint', 'de_interfaces/msg/Setpoint',
                      '{volts: 1.0}'),
        'bad type': ('topic', 'pub', '--once', f'{ns}/setpoint', 'de_interfaces/msg/Nothing'),
    }
    procs = {name: cli(*args) for name, args in calls.items()}
    return {name: done(proc) for name, proc in procs.items()}


def one_error_line(out, tool):
    assert out.returncode == 1, (out.stdout, out.stderr)
    assert 'Traceback' not in out.stderr
    lines = out.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith(f'de_{tool}: error: '), out.stderr
    return lines[0]


def test_node_list_and_info_show_the_rig(seen, rig):
    out = seen['node list']
    assert out.returncode == 0, out.stderr
    assert {f'{rig}/bench', f'{rig}/pi_controller'} <= set(out.stdout.split()), out.stdout
    assert not [n for n in out.stdout.split() if '/_' in n]  # hidden nodes (ours) left out
    info = seen['node info'].stdout
    assert info.startswith(f'{rig}/pi_controller\n  Subscribers:\n'), info
    subscribers, rest = info.split('  Publishers:\n')
    publishers, servers = rest.split('  Service Servers:\n')
    assert f'    {rig}/voltage: de_interfaces/msg/SampleBlock' in subscribers
    assert f'    {rig}/setpoint: de_interfaces/msg/Setpoint' in subscribers
    assert f'    {rig}/command: de_interfaces/msg/ActuatorCommand' in publishers
    assert f'    {rig}/pi_controller/set_parameters: rcl_interfaces/srv/SetParameters' in servers


def test_topic_list_and_info(seen, rig):
    listed = seen['topic list'].stdout.splitlines()
    assert f'{rig}/voltage [de_interfaces/msg/SampleBlock]' in listed, listed
    assert f'{rig}/setpoint [de_interfaces/msg/Setpoint]' in listed
    assert seen['topic info'].stdout.splitlines() == [
        'Type: de_interfaces/msg/Setpoint', 'Publisher count: 0',
        'Subscription count: 1']  # the controller's
    verbose = seen['topic info -v'].stdout
    assert 'Node name: pi_controller' in verbose and f'Node namespace: {rig}' in verbose
    assert 'Endpoint type: SUBSCRIPTION' in verbose and 'Durability: TRANSIENT_LOCAL' in verbose


def test_echo_prints_yaml_documents(seen):
    import yaml

    out = seen['echo']
    assert out.returncode == 0, out.stderr
    assert out.stdout.endswith('---\n') and out.stdout.count('---\n') == 1
    block = yaml.safe_load(out.stdout.removesuffix('---\n'))
    assert list(block) == ['header', 'first_index', 'sample_rate', 'data']
    assert block['sample_rate'] == RATE and len(block['data']) == BLOCK
    assert block['first_index'] % BLOCK == 0
    short = yaml.safe_load(seen['echo no-arr'].stdout.removesuffix('---\n'))
    assert short['data'] == f'<sequence type: double, length: {BLOCK}>'
    assert seen['echo field'].stdout == '1024.0\n---\n1024.0\n---\n'


def test_bw_reports_the_serialized_size(seen, rig):
    lines = seen['bw'].stdout.splitlines()
    assert lines[0] == f'Subscribed to [{rig}/voltage]' and len(lines) == 5, lines
    assert ' messages' in lines[3] and lines[4].startswith('\tMessage size mean: ')
    # 32 doubles, a header and the index: 300 bytes each, 32 times a second (9.6 KB/s; a
    # loaded host delays some blocks of the second report's 2 s)
    assert lines[4] == '\tMessage size mean: 300 B min: 300 B max: 300 B', lines
    rate, unit = lines[3].split('/s')[0].split()
    assert unit == 'KB' and 6.0 < float(rate) < 13.0, lines


def test_hz_measures_the_block_rate_in_real_time(rig):
    proc = subprocess.Popen([executable('de_bringup', 'de_topic'), 'hz', 'voltage', '--window',
                             '64', '--ros-args', '-r', f'__ns:={rig}'], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, env=os.environ.copy())
    try:
        report = None
        for line in proc.stdout:  # until a report over the whole window (2 s of blocks)
            if line.startswith('average rate: '):
                report = [line]
            elif report and 'window: ' in line:
                report.append(line)
                if int(line.split('window: ')[1]) == 64:
                    break
    finally:
        stop(proc)
    assert report, proc.stderr.read()
    rate = float(report[0].split(': ')[1])
    assert abs(rate - RATE / BLOCK) <= 0.05 * RATE / BLOCK, report


def test_pub_once_reaches_the_controller(rig):
    out = run('topic', 'pub', '--once', 'setpoint', 'de_interfaces/msg/Setpoint',
              '{quantity: 2, value: 123.0}', '--qos-durability', 'transient_local',
              '--ros-args', '-r', f'__ns:={rig}')
    assert out.returncode == 0, out.stderr
    assert out.stdout.startswith('publisher: beginning loop\npublishing #1: '
                                 'de_interfaces.msg.Setpoint('), out.stdout
    echo = cli('topic', 'echo', f'{rig}/command', '--field', 'voltage', '--timeout', '10')
    try:
        values = []
        for line in echo.stdout:  # the controller's commands, until it commands 123 V
            if line.strip() not in ('---', ''):
                values.append(float(line))
                if values[-1] == 123.0:
                    break
    finally:
        stop(echo)
    assert values and values[-1] == 123.0, (values, echo.stderr.read())


def test_param_list_get_describe(seen):
    names = seen['param list'].stdout.splitlines()
    assert {'  kp', '  ki', '  output_max', '  feedback'} <= set(names), names
    assert seen['param get'].stdout == 'String value is: none\n'
    described = seen['describe'].stdout
    assert 'Parameter name: kp\n  Type: double\n  Description: proportional gain' in described
    assert 'Parameter name: feedback\n  Type: string\n' in described
    assert 'Read only: true' in described.split('Parameter name: feedback')[1]


def test_param_set_is_applied_or_refused_as_the_node_decides(rig):
    pi = f'{rig}/pi_controller'
    sets = [cli('param', 'set', pi, 'kp', '2.5e6'),
            cli('param', 'set', pi, 'output_max', '-5.0'),  # below output_min (0 V)
            cli('param', 'set', pi, 'feedback', 'sensor')]  # read-only
    applied, refused, read_only = (done(proc) for proc in sets)
    assert (applied.returncode, applied.stdout) == (0, 'Set parameter successful\n'), \
        applied.stderr
    assert refused.returncode == 1 and 'Traceback' not in refused.stderr
    assert refused.stderr.startswith('Setting parameter failed: PI parameters: ')
    assert 'output_max' in refused.stderr and len(refused.stderr.splitlines()) == 1
    assert read_only.returncode == 1 and 'read-only' in read_only.stderr
    out = run('param', 'get', pi, 'kp', 'output_max', 'feedback', '--hide-type')
    assert out.stdout.splitlines() == ['kp:', '2500000.0', 'output_max:', '2000.0',
                                       'feedback:', 'none'], out.stderr


def test_a_dump_is_a_params_file_the_node_starts_with(tmp_path):
    namespace = f'/t{os.getpid()}_cli_dump'
    pi = f'{namespace}/pi_controller'
    node = pi_controller(namespace)
    try:
        out = run('param', 'set', pi, 'kp', '1234.5', 'output_max', '1500.0')
        assert out.stdout.splitlines() == ['Set parameter kp successful',
                                           'Set parameter output_max successful'], out.stderr
        dump = tmp_path / 'pi.yaml'
        out = run('param', 'dump', pi, '--output', dump)
        assert out.returncode == 0, out.stderr
    finally:
        stop(node)
    import yaml

    content = yaml.safe_load(dump.read_text())
    assert list(content) == [pi] and content[pi]['ros__parameters']['kp'] == 1234.5
    node = pi_controller(namespace, '--params-file', str(dump))
    try:
        out = run('param', 'get', pi, 'kp', 'output_max', 'feedback')
        assert out.stdout.splitlines() == ['kp:', 'Double value is: 1234.5', 'output_max:',
                                           'Double value is: 1500.0', 'feedback:',
                                           'String value is: none'], out.stderr
        changes = tmp_path / 'changes.yaml'
        changes.write_text('/**:\n  ros__parameters:\n    ki: 1000.0\n'
                           f'{pi}:\n  ros__parameters:\n    kp: 999.0\n    preview: 0.5\n')
        out = run('param', 'load', pi, changes)
        assert out.returncode == 1  # preview is read-only: refused, said, the rest applied
        assert out.stdout.splitlines()[:2] == ['Set parameter ki successful',
                                               'Set parameter kp successful'], out.stdout
        assert out.stdout.splitlines()[2].startswith('Set parameter preview failed: ')
    finally:
        stop(node)


def test_bad_input_is_one_line_and_exit_1(seen, rig):
    assert f'{rig}/no_such_topic' in one_error_line(seen['unknown topic'], 'topic')
    assert 'not found' in one_error_line(seen['unknown node'], 'param')
    assert "no field 'volts'" in one_error_line(seen['bad field'], 'topic')
    assert 'Nothing' in one_error_line(seen['bad type'], 'topic')


def test_yaml_values_fill_a_message_and_print_back():
    """pub's YAML -> message -> echo's YAML, without a rig (rosidl_runtime_py's formats)."""
    from builtin_interfaces.msg import Time
    from de_interfaces.msg import SampleBlock

    from de_bringup.roscli.common import CliError
    from de_bringup.roscli.common import set_fields
    from de_bringup.roscli.common import to_plain

    block = SampleBlock()
    set_fields(block, {'header': 'auto', 'first_index': 64, 'sample_rate': 1024,
                       'data': [1, 2.5]}, lambda: Time(sec=7, nanosec=8))
    assert to_plain(block) == {'header': {'stamp': {'sec': 7, 'nanosec': 8}, 'frame_id': ''},
                               'first_index': 64, 'sample_rate': 1024.0, 'data': [1.0, 2.5]}
    assert to_plain(block, truncate=1)['data'] == [1.0, '...']
    assert to_plain(block, no_arr=True)['data'] == '<sequence type: double, length: 2>'
    for bad in ({'first_index': 1.5}, {'data': 3.0}, {'rate': 1.0}):
        with pytest.raises(CliError):
            set_fields(SampleBlock(), bad, Time)


def test_params_file_entries_nest_and_flatten(tmp_path):
    from de_bringup.roscli.param import file_parameters
    from de_bringup.roscli.param import flat
    from de_bringup.roscli.param import nested
    from de_bringup.roscli.param import parameter_value

    names = {'kp': 1.0, 'qos_overrides./voltage.depth': 5}
    assert nested(names) == {'kp': 1.0, 'qos_overrides': {'/voltage': {'depth': 5}}}
    assert flat(nested(names)) == names
    path = tmp_path / 'p.yaml'
    path.write_text('/**:\n  ros__parameters: {kp: 1.0, ki: 2.0}\n'
                    'ns/pi:\n  ros__parameters: {kp: 3.0}\n')
    assert file_parameters(path, '/ns/pi', True) == {'kp': 3.0, 'ki': 2.0}
    assert file_parameters(path, '/ns/pi', False) == {'kp': 3.0}
    assert parameter_value('2.5e6').double_value == 2.5e6  # YAML 1.1 reads a string
    assert parameter_value('sensor').string_value == 'sensor'
