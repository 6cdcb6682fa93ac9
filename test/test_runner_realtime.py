"""
``de_run`` in real time and on a slow lockstep graph.

Real time: ``-p bench:lockstep=false`` was overridden by the runner (a 40 s run finished in
1.8 s); it is honoured now, and ``--realtime`` says the same. The bag is stamped in system time
and the progress is shown against the wall clock. A slow lockstep run printed ``real-time factor
0.0`` and one warning per unanswered block; it shows two significant digits and an ETA, and
the bench's timeout warning is one line with a count.
"""

import os
import time

import pytest

from support.processes import de_run

pytestmark = pytest.mark.ros


def bag_stamps(bag):
    """topic -> receive stamps (ns) of a bag."""
    from de_rosbag.opening import closing_bag

    stamps = {}
    with closing_bag(bag) as reader:
        for connection, stamp, _ in reader.messages():
            stamps.setdefault(connection.topic, []).append(stamp)
    return stamps


@pytest.mark.parametrize('how', [['-p', 'bench:lockstep=false'], ['--realtime']],
                         ids=['lockstep_false', 'realtime_flag'])
def test_a_real_time_run_takes_its_duration_in_wall_time_and_the_bag_is_in_system_time(
        tmp_path, namespace, how):
    bag = tmp_path / 'rt'
    t0 = time.time_ns()
    out = de_run('bench', 'constant_command', 'setpoint_waveform', *how, '--namespace',
                 namespace, '-p', 'constant_command:voltage=50.0',
                 '-p', 'setpoint_waveform:shape=sine', '-p', 'setpoint_waveform:frequency=1.0',
                 '--duration', '3', '--bag', str(bag))
    t1 = time.time_ns()
    assert out.returncode == 0, out.stderr
    wall = float(out.stdout.split(' s sim in ')[1].split(' s wall')[0])
    assert 2.9 <= wall <= 6.0, out.stdout  # forced lockstep: 0.05 s
    # and it ends with the run: the waveform that goes on publishing does not hold the
    # recorder's drain to its 10 s limit
    assert (t1 - t0) * 1e-9 < wall + 7.0
    # progress against the wall clock
    assert any(line.startswith('wall ') and 'bench at' in line
               for line in out.stdout.splitlines()), out.stdout
    stamps = bag_stamps(bag)
    assert f'{namespace}/voltage' in stamps and '/clock' not in stamps
    every = [s for topic in stamps.values() for s in topic]
    assert t0 <= min(every) and max(every) <= t1  # system time, not sim time from 0
    # the waveform follows the system clock, not a /clock that never comes: setpoints
    # all through the run, not only the first 0.25 s batch
    setpoints = sorted(stamps[f'{namespace}/setpoint'])
    assert (setpoints[-1] - setpoints[0]) * 1e-9 >= 2.0


def test_a_real_time_run_raises_its_scheduling_and_says_so(namespace):
    # the rig's process, its threads and children at SCHED_FIFO where permitted (else a lower
    # niceness, else as started), so a program starting on the host does not delay the loop
    out = de_run('bench', 'constant_command', '--realtime', '--namespace', namespace,
                 '--duration', '0.5')
    assert out.returncode == 0, out.stderr
    line = next(ln for ln in out.stdout.splitlines() if ln.startswith('scheduling: '))
    if os.geteuid() == 0:
        assert line == 'scheduling: SCHED_FIFO priority 10 for all threads'
    quiet = de_run('bench', 'constant_command', '--realtime', '--namespace', namespace,
                   '--duration', '0.5', '--scheduling', 'none')
    assert quiet.returncode == 0 and 'scheduling: ' not in quiet.stdout, quiet.stdout


def test_realtime_and_lockstep_true_contradict():
    out = de_run('bench', 'constant_command', '--realtime', '-p', 'bench:lockstep=true',
                 '--duration', '1')
    assert out.returncode == 1
    assert out.stderr.strip().splitlines()[-1].startswith(
        'de_run: error: realtime and bench:lockstep=true contradict')


@pytest.fixture(scope='module')
def slow_lockstep_run(tmp_path_factory):
    """
    A lockstep bench whose commander never answers: each block waits lockstep_timeout (1 s),
    a real-time factor of about 0.03. Returns the runner's lines and the process's stderr.
    """
    import rclpy
    from rclpy.context import Context
    from rclpy.node import Node

    from de_bringup.graph.spec import NodeSpec
    from de_bringup.graph.runner import run
    from de_bringup.graph.spec import RunSpec
    from de_interfaces.msg import ActuatorCommand

    namespace = f'/slow{os.getpid()}'
    context = Context()
    rclpy.init(context=context)
    silent = Node('silent_controller', namespace=namespace, context=context)
    silent.create_publisher(ActuatorCommand, 'command', 10)  # the bench's commander, mute
    stderr = tmp_path_factory.mktemp('slow') / 'stderr.txt'
    lines = []
    saved = os.dup(2)
    try:
        with open(stderr, 'w') as handle:
            os.dup2(handle.fileno(), 2)  # the bench's rcutils log lines
            # 6 blocks of 1/32 s, 5 of them after a 1 s timeout
            result = run(RunSpec(nodes=(NodeSpec('bench', {'lockstep_timeout': 1.0,
                                                           'safe_after_timeouts': 100}),),
                                 duration=0.16, namespace=namespace),
                         log=lines.append, progress_every=1.0)
    finally:
        os.dup2(saved, 2)
        os.close(saved)
        silent.destroy_node()
        rclpy.try_shutdown(context=context)
    return result, lines, stderr.read_text()


def test_progress_of_a_slow_run_has_two_significant_digits_and_an_eta(slow_lockstep_run):
    result, lines, _ = slow_lockstep_run
    assert 0.01 < result.real_time_factor < 0.05
    progress = [line for line in lines if line.startswith('sim ')]
    assert progress, lines
    later = [line for line in progress if ' 0.000 /' not in line]
    assert later, progress
    for line in later:
        factor = line.split('real-time factor ')[1].split()[0]
        assert factor != '0.0' and len(factor.lstrip('0.')) >= 2, line  # e.g. 0.031
        assert 0.01 < float(factor) < 0.05, line
        assert 'ETA ' in line and 'ETA unknown' not in line, line


def test_the_lockstep_timeout_warning_is_one_line_with_a_count(slow_lockstep_run):
    result, _, stderr = slow_lockstep_run
    warnings = [line for line in stderr.splitlines() if 'no command answered block' in line]
    assert len(warnings) == 1, warnings  # 5 timeouts: one line each before
    assert '(1 lockstep timeout(s) so far' in warnings[0]
    assert 'run complete: 6 blocks' in stderr and '5 timeout(s)' in stderr
