"""
What ``de_run`` makes of parameter values, parameter files and names (no ROS graph): every
value a ROS parameter can hold, in the type the user meant, or a one-line RunError.
"""

import os
import signal
import subprocess
import sys

import pytest

from de_bringup.graph.parameters import load_params_file
from de_bringup.graph.spec import NodeSpec
from de_bringup.graph.children import parent_death_preexec
from de_bringup.graph.parameters import parse_value
from de_bringup.graph.spec import RunError
from de_bringup.graph.spec import RunSpec


@pytest.mark.parametrize('text, value', [
    ('1e7', 1e7),                     # YAML 1.1 reads these as strings
    ('[1.0e9]', [1e9]),
    ('[1e-3, 2e-3]', [1e-3, 2e-3]),
    ('[0, 2.5]', [0.0, 2.5]),         # integers among floats: a float list
    ('[1, 2]', [1, 2]),
    ('[a, b]', ['a', 'b']),
    ('[true, false]', [True, False]),
    ('tube', 'tube'),
])
def test_values_are_read_as_the_types_meant(text, value):
    got = parse_value(text)
    assert got == value
    if isinstance(value, list):
        assert [type(v) for v in got] == [type(v) for v in value]
    else:
        assert type(got) is type(value)


@pytest.mark.parametrize('text, message', [
    ('[1, a]', 'one type'),
    ('[true, 1]', 'one type'),
    ('[1, [2]]', 'bool, numbers or strings only'),
    ('{a: 1}', 'a bool, number, string or list'),
    ('null', 'a bool, number, string or list'),
    ('[1', 'not a YAML value'),
])
def test_values_no_parameter_can_hold_are_refused_in_one_line(text, message):
    with pytest.raises(RunError, match=message) as info:
        parse_value(text)
    assert '\n' not in str(info.value)


def test_a_node_spec_with_a_mixed_list_is_refused():
    with pytest.raises(RunError, match='bench: parameter seed: .*one type'):
        NodeSpec('bench', {'seed': [1, 'a']})


@pytest.mark.parametrize('content, message', [
    (b'\x00\xff\xfe binary \x80\x81', 'not a text'),
    (b'garbage: [unclosed\n  : :\n', 'params file'),
    (b'bench:\n  ros__parameters:\n    seed: [1, a]\n', 'seed: a list must hold one type'),
    (b'bench:\n  ros__parameters: [1, 2]\n', 'ros__parameters is not a mapping'),
    (b'1: 2\n', 'parameter name 1 is not a name'),
])
def test_a_bad_params_file_is_one_line(tmp_path, content, message):
    path = tmp_path / 'p.yaml'
    path.write_bytes(content)
    with pytest.raises(RunError, match=message) as info:
        load_params_file(path, 'bench')
    assert '\n' not in str(info.value) and str(path) in str(info.value)


def test_a_missing_params_file_is_one_line(tmp_path):
    with pytest.raises(RunError, match='No such file or directory'):
        load_params_file(tmp_path / 'missing.yaml', 'bench')


def test_params_file_values_and_nested_names(tmp_path):
    path = tmp_path / 'p.yaml'
    path.write_text('/**:\n  ros__parameters:\n    a: {b: 1.0e9}\n'
                    'bench:\n  ros__parameters:\n    c: [0, 1.5]\n')
    assert load_params_file(path, 'bench') == {'a.b': 1e9, 'c': [0.0, 1.5]}


@pytest.mark.parametrize('kwargs, message', [
    ({'namespace': 'a b'}, "namespace: Invalid namespace '/a b'"),
    ({'namespace': '/act1/'}, 'must not end with'),
    ({'rigs': ('/a b',)}, 'Invalid namespace'),
    ({'topics': ('a b',)}, "topics: Invalid topic name 'a b'"),
])
def test_bad_names_are_refused_before_anything_starts(kwargs, message):
    with pytest.raises(RunError, match=message) as info:
        RunSpec(nodes=(NodeSpec('bench'),), duration=1.0, **kwargs)
    assert '\n' not in str(info.value)


def test_relative_absolute_and_private_names_pass():
    spec = RunSpec(nodes=(NodeSpec('bench'),), duration=1.0, namespace='act1',
                   topics=('voltage', '/clock', '~/x'))
    assert spec.rig_namespaces() == ('act1',) and spec.topics == ('voltage', '/clock', '~/x')


@pytest.mark.skipif(not sys.platform.startswith('linux'), reason='prctl is Linux only')
def test_a_child_started_with_the_runners_preexec_gets_sigterm_when_its_parent_dies(tmp_path):
    # A parent (python) starts a sleeping child the way de_run does, prints its pid, and is
    # SIGKILLed; the child must not outlive it.
    code = (
        'import subprocess, sys, time\n'
        'from de_bringup.graph.children import parent_death_preexec\n'
        "child = subprocess.Popen(['sleep', '60'], preexec_fn=parent_death_preexec())\n"
        'print(child.pid, flush=True)\n'
        'time.sleep(60)\n')
    parent = subprocess.Popen([sys.executable, '-c', code], stdout=subprocess.PIPE, text=True,
                              env=os.environ.copy())
    child = None
    try:
        child = int(parent.stdout.readline())
        parent.send_signal(signal.SIGKILL)
        parent.wait(timeout=10)
        assert _gone_within(child, 5.0)
    finally:
        if parent.poll() is None:
            parent.kill()
        if child is not None and not _gone_within(child, 0.0):
            os.kill(child, signal.SIGKILL)
    assert parent_death_preexec() is not None


def _gone_within(pid, timeout):
    import time
    deadline = time.monotonic() + timeout
    while True:
        try:
            with open(f'/proc/{pid}/stat') as handle:
                if handle.read().rsplit(')', 1)[1].split()[0] == 'Z':
                    return True
        except OSError:
            return True
        if time.monotonic() >= deadline:
            return False
        time.sleep(0.05)


def spec_of(argv):
    from de_bringup.graph.de_run import build_arg_parser
    from de_bringup.graph.de_run import spec_from_args

    return spec_from_args(build_arg_parser().parse_args(argv))


def test_no_bench_node_with_a_namespace_is_a_run_against_an_external_bench():
    spec = spec_of(['constant_command', '--namespace', '/act2', '--duration', '1'])
    assert spec.external_bench and spec.bench_timeout == 10.0
    spec = spec_of(['constant_command', '--external-bench', '--bench-timeout', '3',
                    '--realtime', '--duration', '1'])
    assert spec.external_bench and spec.bench_timeout == 3.0 and not spec.lockstep
    assert not spec_of(['bench', 'constant_command', '--duration', '1']).external_bench


@pytest.mark.parametrize('argv, message', [
    (['constant_command', '--duration', '1'], 'exactly one bench node, or --external-bench'),
    (['bench', 'constant_command', '--external-bench', '--duration', '1'],
     'an external bench and a bench node contradict'),
    (['constant_command', '--external-bench', '--bench-timeout', '0', '--duration', '1'],
     'bench timeout must be a finite wall time > 0 s'),
])
def test_a_bench_that_is_neither_composed_nor_external_is_refused_in_one_line(argv, message):
    with pytest.raises(RunError, match=message) as info:
        spec_of(argv)
    assert '\n' not in str(info.value)
