"""
Hostile command lines and a killed runner: one line and a non-zero exit, a warning,
or nothing left running, never a traceback.

Every executable is run as a user runs it, from its installed path, in its own process.
"""

import json
import os
from pathlib import Path
import signal
import time

import pytest

from support.processes import de_run
from support.processes import executable
from support.processes import launch
from support.processes import run
from support.processes import start
from support.processes import stop
from support.processes import tool
from support.processes import wait_for

pytestmark = pytest.mark.ros

NODES = {
    'bench': 'de_hw_sim', 'fft_estimator': 'de_self_sensing', 'ekf_estimator': 'de_self_sensing',
    'pi_controller': 'de_controllers', 'smc_controller': 'de_controllers',
    'setpoint_waveform': 'de_controllers', 'constant_command': 'de_controllers',
    'load_profile': 'de_bringup', 'recorder': 'de_bringup',
}


def assert_one_line(out, prefix, code):
    lines = out.stderr.strip().splitlines()
    assert out.returncode == code, out.stderr
    assert 'Traceback' not in out.stderr and len(lines) == 1, out.stderr
    assert lines[0].startswith(prefix), lines[0]


@pytest.fixture(scope='module')
def files(tmp_path_factory):
    root = tmp_path_factory.mktemp('cli')
    (root / 'garbage.yaml').write_text('garbage: [unclosed\n  : :\n')
    (root / 'binary.yaml').write_bytes(bytes(range(256)) * 2)
    (root / 'a_file').write_text('not a folder\n')
    return root


def _bad_argument(files, kind):
    return {'missing': ['--params-file', str(files / 'missing.yaml')],
            'garbage': ['--params-file', str(files / 'garbage.yaml')],
            'binary': ['--params-file', str(files / 'binary.yaml')],
            'no_assignment': ['-p', 'x']}[kind]


# Every node, each with one of the two faults (the same run_node code refuses both), to keep
# the test short: a binary parameter file, or -p without :=.
NODE_FAULTS = [(node, ('binary', 'no_assignment')[k % 2]) for k, node in enumerate(sorted(NODES))]


@pytest.mark.parametrize('node, kind', NODE_FAULTS)
def test_every_node_refuses_an_unparsable_command_line_in_one_line(files, node, kind):
    exe = executable(NODES[node], node)
    out = run([exe, '--ros-args', *_bad_argument(files, kind)])
    assert_one_line(out, f'{exe}: refused to start: ', 2)


@pytest.mark.parametrize('kind', ['missing', 'garbage'])
def test_a_missing_or_garbage_params_file_is_one_line(files, kind):
    exe = executable('de_controllers', 'pi_controller')
    out = run([exe, '--ros-args', *_bad_argument(files, kind)])
    assert_one_line(out, f'{exe}: refused to start: ', 2)
    assert 'params file' in out.stderr


def test_recorder_refuses_a_bad_topic_name_and_leaves_no_bag(tmp_path):
    exe = executable('de_bringup', 'recorder')
    bag = tmp_path / 'bag'
    out = run([exe, '--ros-args', '-p', "topics:=['a b']", '-p', f'bag:={bag}'])
    assert_one_line(out, f'{exe}: refused to start: topics: ', 2)
    assert not bag.exists() and list(tmp_path.iterdir()) == []


def _wait_for_line(proc, log, text, timeout=20.0):
    """The lines ``proc`` wrote to ``log`` once one holds ``text`` (None if none came)."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        lines = Path(log).read_text().splitlines()
        if any(text in line for line in lines):
            return lines
        if proc.poll() is not None:
            return None
        time.sleep(0.05)
    return None


def test_a_misspelled_node_parameter_is_a_warning_with_the_nearest_name(namespace, tmp_path):
    log = tmp_path / 'node.log'
    with open(log, 'w') as out:
        proc = start('de_controllers', 'constant_command', namespace, out, 'voltag:=10.0',
                     'zzzz:=1')
    try:
        lines = _wait_for_line(proc, log, "'zzzz'")
    finally:
        stop(proc)
    assert lines is not None
    warnings = [line for line in lines if 'is not declared' in line]
    assert len(warnings) == 2, lines
    assert "'voltag'" in warnings[0] and "did you mean 'voltage'?" in warnings[0]
    assert 'WARN' in warnings[0] and 'did you mean' not in warnings[1]


@pytest.mark.parametrize('chosen', [None, 'SUBNET'])
def test_a_node_says_which_discovery_range_it_uses_and_defaults_to_localhost(
        namespace, chosen, tmp_path):
    env = os.environ.copy()
    env.pop('ROS_AUTOMATIC_DISCOVERY_RANGE', None)
    if chosen:
        env['ROS_AUTOMATIC_DISCOVERY_RANGE'] = chosen
    log = tmp_path / 'node.log'
    with open(log, 'w') as out:
        proc = start('de_controllers', 'constant_command', namespace, out, env=env)
    try:
        lines = _wait_for_line(proc, log, 'DDS discovery range')
    finally:
        stop(proc)
    assert lines is not None
    said = [line for line in lines if 'DDS discovery range' in line]
    assert len(said) == 1
    if chosen:
        assert 'SUBNET (ROS_AUTOMATIC_DISCOVERY_RANGE from the environment' in said[0]
    else:
        assert 'LOCALHOST: this host only by default' in said[0]


DE_RUN_BAD = [
    (['-p', 'bench:seed=[1, a]'], 'a list must hold one type'),
    (['--bag', '/sys/de_run_x'], 'cannot create the bag'),
    (['--bag', '{files}/a_file/bag'], 'cannot create the bag'),
    (['--namespace', 'a b'], "namespace: Invalid namespace '/a b'"),
    (['--topics', 'a b'], "topics: Invalid topic name 'a b'"),
    (['--params-file', 'bench:{files}/binary.yaml'], 'not a text (YAML) file'),
    (['--params-file', 'bench:{files}/garbage.yaml'], 'params file'),
    # was: read until memory ran out; now bounded
    (['--params-file', 'bench:/dev/zero'], 'larger than 1 MiB, not read'),
]


@pytest.mark.parametrize('args, message', DE_RUN_BAD, ids=[' '.join(a) for a, _ in DE_RUN_BAD])
def test_de_run_refuses_bad_input_in_one_line(files, args, message):
    args = [a.replace('{files}', str(files)) for a in args]
    out = de_run('bench', 'constant_command', '--duration', '0.1', *args)
    assert_one_line(out, 'de_run: error: ', 1)
    assert message in out.stderr


def test_de_run_reads_exponents_in_a_list_as_numbers_and_warns_of_a_misspelled_name(
        namespace, tmp_path):
    # YAML 1.1 reads 1e3 and 1.0e9 as strings: the load profile's float lists were refused
    # as STRING_ARRAY. The misspelled seed is a warning naming the parameter meant.
    # (run in tmp_path: its default bag, bags/run_*, is not written into the checkout)
    out = de_run('bench', 'constant_command', 'load_profile', '--namespace', namespace,
                 '--duration', '0.1', '-p', 'load_profile:step_times=[1e3, 1.0e9]',
                 '-p', 'load_profile:step_values=[0, 1.5]', '-p', 'bench:seeed=3', cwd=tmp_path)
    assert out.returncode == 0, out.stderr
    assert 'Traceback' not in out.stderr
    assert ("warning: parameter 'seeed' is not declared by " f'{namespace}/bench'
            " and has no effect: did you mean 'seed'?") in out.stdout


def test_de_setpoint_refuses_a_bad_namespace_in_one_line():
    out = tool('de_setpoint', '0.1', '--namespace', 'a b', '--wait', '0.1')
    assert_one_line(out, "de_setpoint: error: --namespace: Invalid namespace '/a b'", 1)


def _alive(pid):
    try:
        state = Path(f'/proc/{pid}/stat').read_text().rsplit(')', 1)[1].split()[0]
    except (OSError, IndexError):
        return False
    return state != 'Z'


def test_sigkill_of_the_runner_ends_every_child_and_nothing_drives_the_tube(
        tmp_path, ros_context, namespace):
    from rclpy.node import Node

    log = open(tmp_path / 'run.log', 'w+')
    runner = launch('de_run', 'bench', 'constant_command', '--separate-processes', '--namespace',
                    namespace, '-p', 'bench:transducer=tube', '-p', 'bench:power_stage=hva',
                    '-p', 'constant_command:voltage=1500.0', '--duration', '100000', log=log)
    probe = Node('probe', context=ros_context, namespace=namespace)
    pids = []
    try:
        deadline = time.monotonic() + 30.0
        while 'bench released' not in Path(log.name).read_text():
            assert time.monotonic() < deadline and runner.poll() is None, \
                Path(log.name).read_text()
            time.sleep(0.1)
        pids = [int(line.rsplit('pid ', 1)[1].rstrip(')'))
                for line in Path(log.name).read_text().splitlines()
                if line.startswith('started ')]
        assert len(pids) == 2 and all(_alive(p) for p in pids)
        # the runner saw its commander; this process's probe discovers it on its own time
        assert wait_for(lambda: probe.count_publishers(f'{namespace}/command') == 1, 10.0, 0.1)
        runner.send_signal(signal.SIGKILL)
        runner.wait(timeout=10)
        assert wait_for(lambda: not any(_alive(p) for p in pids), 10.0, 0.1), \
            'children outlived the runner'
        # and the graph says so: no bench, no commander left on the rig's topics
        assert wait_for(lambda: probe.count_publishers(f'{namespace}/command') == 0
                        and probe.count_publishers(f'{namespace}/voltage') == 0, 10.0, 0.1)
    finally:
        probe.destroy_node()
        if runner.poll() is None:
            runner.kill()
            runner.wait()
        for pid in pids:  # only the runner's children, by their pid
            if _alive(pid):
                os.kill(pid, signal.SIGKILL)


@pytest.mark.parametrize('scenario', ['stack_fig8_3pc_ekf', 'tube_closed_eq12'])
def test_ctrl_c_early_in_a_scenario_keeps_the_partial_bag_unjudged_and_exits_130(
        tmp_path, scenario):
    # was: Ctrl-C 1.2-2.2 s into a scenario evaluated the partial bag: a traceback and
    # exit 1. (tube_closed_eq12 runs its calibration first: interrupted in that one.)
    log = tmp_path / 'scenario.log'
    bag = tmp_path / 'bag'
    with open(log, 'w') as out:
        proc = launch('de_scenario', scenario, '--bag', bag, log=out,
                      env={**os.environ, 'PYTHONUNBUFFERED': '1'})
    try:
        assert _wait_for_line(proc, log, 'bench released', timeout=60.0) is not None, \
            Path(log).read_text()[-2000:]
        proc.send_signal(signal.SIGINT)
        assert proc.wait(timeout=60) == 130, Path(log).read_text()[-2000:]
    finally:
        stop(proc)
    text = Path(log).read_text()
    assert 'Traceback' not in text
    assert 'interrupted at ' in text and 'its partial bag is kept, not evaluated' in text
    judged = bag if scenario.startswith('stack') else Path(f'{bag}_calibration')
    document = json.loads((judged / 'result.json').read_text())
    assert document['interrupted'] is True and document['metrics'] == {}
    assert (judged / 'metadata.yaml').is_file()  # the bag itself is complete
