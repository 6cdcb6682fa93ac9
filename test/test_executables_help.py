"""
``EXE --help`` of every node executable: it prints the node's parameters
with their types, defaults, units and ranges and exits 0, without starting the node.

Each executable is run from its installed path, as ``ros2 run`` runs it; the processes run side
by side (one module fixture starts them all), each checked by its own test.
"""

import os
import re
import subprocess

import pytest

from de_bringup.tools.de_docs import NODES
from support.processes import executable
from support.processes import finish

pytestmark = pytest.mark.ros

# Every node executable, as de_docs documents them: name -> (package, 'module:Class').
EXECUTABLES = {name: (package, target) for name, package, target in NODES}

# One parameter of each executable and what its entry must say: the unit, and the range or
# the default where the node gives one.
EXPECTED = {
    'bench': ('sample_rate', ['double', 'default 1024.0', 'range 1 .. 1e+07', 'Hz']),
    'fft_estimator': ('window', ['integer', 'default 64', 'range 4 .. 2048', 'samples']),
    'ekf_estimator': ('sample_rate', ['double', 'Hz']),
    'pi_controller': ('kp', ['double', 'V/m']),
    'smc_controller': ('peak_current', ['double', 'A']),
    'setpoint_waveform': ('frequency', ['double', 'Hz']),
    'constant_command': ('voltage', ['double', 'V']),
    'recorder': ('segment_duration', ['double', 'default 0.0', ' s ']),
    'load_profile': ('step_values', ['double array', 'N']),
    'sample_stream': ('decimation', ['integer', 'default 1', 'range 1 .. ']),
}


def run_help(name, flag='--help', cwd=None):
    """Start ``name FLAG`` (it runs beside the others); ``finish`` collects it."""
    package = EXECUTABLES[name][0]
    return subprocess.Popen([executable(package, name), flag], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, env=os.environ.copy(), cwd=cwd)


@pytest.fixture(scope='module')
def helps(tmp_path_factory):
    """
    Every executable's ``--help`` and the bench's ``-h``, started at once (each its own process,
    each in an empty directory of its own) and collected: name -> (completed process, its
    directory).
    """
    started = {}
    for name in sorted(EXECUTABLES):
        cwd = tmp_path_factory.mktemp(f'help_{name}')
        started[name] = (run_help(name, cwd=cwd), cwd)
    started['bench -h'] = (run_help('bench', flag='-h'), None)
    return {key: (finish(proc), cwd) for key, (proc, cwd) in started.items()}


def entries(text):
    """Parameter name -> its entry (head line and description) in a help text."""
    found = {}
    name = None
    for line in text.splitlines():
        head = re.match(r'^  ([\w.]+) \((.*)\)$', line)  # dotted names: ROS namespaces
        if head:
            name = head.group(1)
            found[name] = line
        elif name and line.startswith('      '):
            found[name] += ' ' + line.strip()
        else:
            name = None
    return found


def declared(name, context):
    """The parameters the node declares, built in-process (private context)."""
    import importlib

    module, cls = EXECUTABLES[name][1].split(':')
    node = getattr(importlib.import_module(module), cls)(context=context)
    try:
        return set(node.list_parameters([], 0).names)
    finally:
        node.destroy_node()


@pytest.mark.parametrize('name', sorted(EXECUTABLES))
def test_help_prints_every_parameter_with_its_unit_and_exits_0(name, ros_context, helps,
                                                              tmp_path, monkeypatch):
    out, cwd = helps[name]
    assert out.returncode == 0, out.stderr[-2000:]
    assert out.stdout.startswith(f'usage: {name} '), out.stdout[:500]
    assert 'Traceback' not in out.stderr, out.stderr
    found = entries(out.stdout)
    # every parameter the node declares, and nothing else
    monkeypatch.chdir(tmp_path)  # a recorder built to list its parameters opens a bag in cwd
    assert set(found) == declared(name, ros_context), out.stdout
    for entry in found.values():
        assert len(entry) > len(entry.split(')')[0]) + 3, f'no description: {entry}'
    param, words = EXPECTED[name]
    for word in words:
        assert word in found[param], found[param]
    # the node never ran: nothing written where it was started (a recorder makes a bag)
    assert list(cwd.iterdir()) == []


def test_bench_short_help_flag_and_read_only_marks(helps):
    out, _ = helps['bench -h']
    assert out.returncode == 0, out.stderr[-2000:]
    found = entries(out.stdout)
    assert 'read-only' in found['transducer'], found['transducer']
    assert 'read-only' not in found['lockstep_timeout'], found['lockstep_timeout']
    # the ROS arguments are named in the usage line
    assert '--ros-args' in out.stdout.splitlines()[0]
