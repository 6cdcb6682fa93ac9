"""
``de_run`` against a bench it did not start (``--external-bench``, or no bench node and a
namespace): our ``bench`` executable started as a process of its own, in real time and in
lockstep, and a driver that is not ours (a few lines here, with a gap in its stream and a
status of its own). The run waits for the bench's topics, records a bag, prints the summary
and, in real time, the health line; a missing bench is one line and exit 1 within the timeout,
and a real-time loop that lost blocks exits 3 unless its fallbacks are tolerated.
"""

import os
from pathlib import Path
import signal
import subprocess
import sys
import time

import pytest

from support.processes import de_run
from support.processes import finish
from support.processes import launch
from support.processes import start
from support.processes import stop

pytestmark = pytest.mark.ros

RC_RATE, RC_BLOCK = 1024.0, 32


def bag_messages(bag, topic):
    """The deserialised messages of ``topic`` in a bag."""
    from de_rosbag.opening import closing_bag

    with closing_bag(bag) as reader:
        connections = [c for c in reader.connections if c.topic == topic]
        return [reader.deserialize(raw, c.msgtype)
                for c, _, raw in reader.messages(connections=connections)]


@pytest.fixture(scope='module')
def external_runs(tmp_path_factory):
    """
    Our bench started by hand, three ways, each with a de_run against it (all at once):
    real time and started by itself once its commander is up, lockstep and held
    (``hold_start``) for the runner, and lockstep naming another commander. Returns
    name -> (completed de_run, namespace, bag, bench log text, bench still up after the run).
    """
    tmp = tmp_path_factory.mktemp('external')
    pid = os.getpid()
    setups = {
        'realtime': (['lockstep:=false', 'commander:=constant_command'],
                     ['--realtime', '--external-bench', '--tolerate-fallbacks']),
        'held': (['hold_start:=true'], []),  # lockstep; external implied by the namespace
        'other_commander': (['hold_start:=true', 'commander:=pi_controller'],
                            ['--external-bench']),
        'other_mode': (['lockstep:=false', 'commander:=constant_command'],
                       ['--external-bench']),  # a real-time bench, a lockstep run
    }
    benches, runs, logs = {}, {}, {}
    try:
        for name, (bench_params, _) in setups.items():
            logs[name] = open(tmp / f'{name}.log', 'w+')
            benches[name] = start('de_hw_sim', 'bench', f'/t{pid}_ext_{name}', logs[name],
                                  *bench_params, f'sample_rate:={RC_RATE}',
                                  f'block_size:={RC_BLOCK}')
        for name, (_, run_args) in setups.items():
            runs[name] = launch('de_run', 'constant_command', '-p',
                                'constant_command:voltage=50.0', '--namespace',
                                f'/t{pid}_ext_{name}', '--duration', '2', '--bag', tmp / name,
                                *run_args)
        done = {}
        for name, proc in runs.items():
            out = finish(proc)
            up = benches[name].poll() is None
            done[name] = (out, f'/t{pid}_ext_{name}', tmp / name,
                          Path(logs[name].name).read_text(), up)
        return done
    finally:
        for proc in runs.values():
            if proc.poll() is None:
                proc.kill()
        for proc in benches.values():
            stop(proc)
        for log in logs.values():
            log.close()


def test_a_run_against_a_running_real_time_bench_records_it_and_says_its_health(
        external_runs):
    out, namespace, bag, bench_log, still_up = external_runs['realtime']
    assert out.returncode == 0, out.stdout + out.stderr
    assert f'external bench: {namespace}/bench' in out.stdout
    assert 'recording the external bench' in out.stdout  # it had started by itself
    health = [line for line in out.stdout.splitlines() if line.startswith('real-time health:')]
    assert len(health) == 1, out.stdout
    assert ', 0 lost block(s)' in health[0], health  # the runner's own count
    assert 'unknown' not in health[0], health  # the bench's report came
    # from a report of the bench at the start to its first after the 2 s (32 blocks per s),
    # which comes within its period of 1 s
    blocks = int(health[0].split('real-time health: ')[1].split(' blocks')[0])
    assert 60 <= blocks <= 64 + 2 * 32 + 4, health
    voltage = bag_messages(bag, f'{namespace}/voltage')
    commands = bag_messages(bag, f'{namespace}/command')
    # 2 s of real time at 32 blocks per second, and the commands of the composed controller
    assert len(voltage) >= 48 and len(commands) > 0, (len(voltage), len(commands))
    assert any(abs(c.voltage - 50.0) < 1e-9 for c in commands)
    assert 'Traceback' not in out.stderr
    assert still_up, bench_log  # an external bench is not the runner's to stop


def safe_output_or_skip():
    """The safe command's ``last_index``, or skip where the controllers cannot command it."""
    from de_controllers.constant_command_node import ConstantCommandNode

    if not hasattr(ConstantCommandNode, 'command_safe_output'):
        pytest.skip('the controllers have no command_safe_output here')
    from de_node_common.safe_output import SAFE_LAST_INDEX

    return SAFE_LAST_INDEX


def test_the_composed_controller_leaves_the_external_bench_at_0_v(external_runs):
    safe_index = safe_output_or_skip()
    out, namespace, bag, _, _ = external_runs['realtime']
    last = bag_messages(bag, f'{namespace}/command')[-1]
    assert (last.voltage, last.last_index) == (0.0, safe_index), last  # the safe command


def test_ctrl_c_of_a_run_against_an_external_bench_leaves_it_at_0_v(tmp_path, namespace):
    safe_index = safe_output_or_skip()
    with open(tmp_path / 'bench.log', 'w+') as log:
        bench = start('de_hw_sim', 'bench', namespace, log, 'lockstep:=false',
                      'commander:=constant_command')
        try:
            run = launch('de_run', 'constant_command', '-p', 'constant_command:voltage=50.0',
                         '--realtime', '--namespace', namespace, '--duration', '60', '--bag',
                         tmp_path / 'bag')
            for line in run.stdout:
                if line.startswith('wall '):  # the run is under way
                    break
            run.send_signal(signal.SIGINT)
            out = finish(run, timeout=30)
        finally:
            stop(bench)
    assert out.returncode == 130, out.stderr
    commands = bag_messages(tmp_path / 'bag', f'{namespace}/command')
    assert any(abs(c.voltage - 50.0) < 1e-9 for c in commands)
    assert (commands[-1].voltage, commands[-1].last_index) == (0.0, safe_index)


def test_a_held_lockstep_bench_is_released_and_recorded_from_its_first_block(external_runs):
    out, namespace, bag, bench_log, _ = external_runs['held']
    assert out.returncode == 0, out.stdout + out.stderr
    assert 'bench released' in out.stdout, out.stdout
    assert 'real-time health' not in out.stdout  # lockstep: no health line
    voltage = bag_messages(bag, f'{namespace}/voltage')
    blocks = round(2.0 * RC_RATE / RC_BLOCK)
    assert [b.first_index for b in voltage[:blocks]] == [k * RC_BLOCK for k in range(blocks)]
    assert bag_messages(bag, '/clock')
    assert 'starting' in bench_log


def test_a_bench_taking_commands_from_another_node_is_refused_in_one_line(external_runs):
    out, namespace, bag, _, _ = external_runs['other_commander']
    assert out.returncode == 1, out.stdout + out.stderr
    errors = [line for line in out.stderr.splitlines() if line.startswith('de_run: error:')]
    assert errors == [f'de_run: error: the external bench {namespace}/bench takes commands '
                      f'from {namespace}/pi_controller only (its commander) and would ignore '
                      f'{namespace}/constant_command: start it with '
                      'commander:=constant_command'], out.stderr
    assert not bag.exists() and 'Traceback' not in out.stderr


def test_a_bench_in_the_other_time_mode_is_refused_in_one_line(external_runs):
    out, namespace, _, _, _ = external_runs['other_mode']
    assert out.returncode == 1, out.stdout + out.stderr
    assert out.stderr.strip().splitlines()[-1] == (
        f'de_run: error: the external bench {namespace}/bench runs in real time (lockstep '
        'false): give --realtime')


def test_no_bench_is_one_line_and_exit_1_within_the_timeout(namespace):
    t0 = time.monotonic()
    out = de_run('constant_command', '--external-bench', '--namespace', namespace,
                 '--bench-timeout', '2', '--duration', '1')
    wall = time.monotonic() - t0
    assert out.returncode == 1, out.stdout + out.stderr
    assert out.stderr.strip().splitlines()[-1] == (
        f'de_run: error: no external bench in {namespace} within 2 s: nothing publishes '
        f'{namespace}/voltage, {namespace}/current, {namespace}/truth, /clock (start the '
        'bench first, in this namespace and ROS_DOMAIN_ID, or give --bench-timeout)')
    assert wall < 2.0 + 10.0  # the process's start and the wait, not the graph's 20 s
    assert 'Traceback' not in out.stderr


# A driver that is not ours: voltage, current and truth blocks paced by the wall clock, one
# block in 16 never sent, and a report of its own on /diagnostics as the contract asks: named by
# its full name, counters as whole-number strings (no watchdog), beside a value that is no count.
GAPPY_DRIVER = r'''
import sys, time
import rclpy
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from de_interfaces.msg import BenchTruth, SampleBlock
from de_node_common.qos import DATA_QOS

rclpy.init()
node = Node('gappy_driver', namespace=sys.argv[1])
pubs = [node.create_publisher(SampleBlock, t, DATA_QOS) for t in ('voltage', 'current')]
truth = node.create_publisher(BenchTruth, 'truth', DATA_QOS)
status = node.create_publisher(DiagnosticArray, '/diagnostics', 10)
fs, n, start, sent = 1024.0, 32, time.monotonic(), [0, 0]

def tick():
    k = sent[0]
    sent[0] += 1
    if k % 16 == 15:
        return
    sent[1] += 1
    for pub, value in zip(pubs, (10.0, 1e-6)):
        msg = SampleBlock(first_index=k * n, sample_rate=fs, data=[value] * n)
        pub.publish(msg)
    truth.publish(BenchTruth(last_index=k * n + n - 1))
    if sent[1] % 32 == 0:
        status.publish(DiagnosticArray(status=[DiagnosticStatus(
            name=node.get_fully_qualified_name(), message='ok', values=[
                KeyValue(key='blocks', value=str(sent[1])),
                KeyValue(key='temperature', value='41.5')])]))

node.create_timer(n / fs, tick)
print('driver up', flush=True)
try:
    rclpy.spin(node)
except (KeyboardInterrupt, ExternalShutdownException):
    pass
'''


def test_a_real_time_loop_that_lost_blocks_exits_3_unless_tolerated(tmp_path, namespace):
    driver = subprocess.Popen([sys.executable, '-c', GAPPY_DRIVER, namespace],
                              stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                              env=os.environ.copy())
    try:
        runs = {flag: launch('de_run', 'constant_command', '--realtime', '--namespace', namespace,
                             '--duration', '2', *flag)
                for flag in [(), ('--tolerate-fallbacks',)]}
        done = {flag: finish(proc) for flag, proc in runs.items()}
    finally:
        stop(driver)
    for flag, out in done.items():
        health = [line for line in out.stdout.splitlines()
                  if line.startswith('real-time health:')]
        assert len(health) == 1, out.stdout + out.stderr
        lost = int(health[0].split(' lost block(s)')[0].rsplit(' ', 1)[-1])
        assert lost >= 3, health  # 2 s at 32 blocks/s, one in 16 lost
        # the driver's report counts blocks but no watchdog: zero trips, not unknown
        assert '0 watchdog trip(s)' in health[0], health
        assert 'temperature' not in health[0], health  # 41.5 is no count
        # a driver without our parameters: the runner cannot see its commander
        assert 'warning: the external bench' in out.stdout, out.stdout
        assert 'commander:=constant_command' in out.stdout
    assert done[()].returncode == 3, done[()].stdout + done[()].stderr
    assert done[()].stderr.strip().splitlines()[-1].startswith(
        'de_run: the real-time loop fell back: ')
    assert done[('--tolerate-fallbacks',)].returncode == 0, done[('--tolerate-fallbacks',)]
