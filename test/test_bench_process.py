"""
The ``bench`` started as its own process: with a ``duration`` it exits 0
once that run is complete and its blocks are delivered, unless ``exit_when_done`` is false;
a bench whose start a runner gates (``hold_start``) stays up for the runner to stop.
"""

import os
from pathlib import Path
import time

from de_interfaces.msg import SampleBlock
from support.processes import start
from support.processes import stop
from support.processes import wait_for
from rclpy.node import Node
from rclpy.qos import QoSProfile
from rclpy.qos import ReliabilityPolicy
import pytest

pytestmark = pytest.mark.ros

QOS = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE)
FS, BLOCK, BLOCKS = 1024.0, 32, 16
DURATION = BLOCKS * BLOCK / FS  # s sim


def test_a_bench_with_a_duration_exits_0_once_its_blocks_are_delivered(
        ros_context, namespace, tmp_path):
    probe = Node('probe', context=ros_context, namespace=namespace)
    blocks = []
    sub = probe.create_subscription(SampleBlock, 'voltage', blocks.append, QOS)
    from rclpy.executors import SingleThreadedExecutor
    executor = SingleThreadedExecutor(context=ros_context)
    executor.add_node(probe)
    log = open(tmp_path / 'rig.log', 'w+')
    bench = start('de_hw_sim', 'bench', namespace, log, f'duration:={DURATION}',
                  f'block_size:={BLOCK}', f'sample_rate:={FS}')
    controller = None
    try:
        # the bench starts once it has a commander: the controller comes after this subscriber
        # is matched to the bench, so the whole run is addressed to it
        deadline = time.monotonic() + 30.0
        while sub.get_publisher_count() == 0:
            assert time.monotonic() < deadline, Path(log.name).read_text()
            executor.spin_once(timeout_sec=0.05)
        controller = start('de_controllers', 'constant_command', namespace, log,
                           'voltage:=100.0')
        deadline = time.monotonic() + 60.0
        while bench.poll() is None and time.monotonic() < deadline:
            executor.spin_once(timeout_sec=0.05)
        code = bench.poll()
        text = Path(log.name).read_text()
        assert code == 0, f'bench still running or failed ({code}):\n{text[-3000:]}'
        assert 'run complete' in text, text[-3000:]
        end = time.monotonic() + 1.0
        while len(blocks) < BLOCKS and time.monotonic() < end:
            executor.spin_once(timeout_sec=0.05)
        # every block of the run reached this subscriber before the bench exited
        assert [b.first_index for b in blocks] == [k * BLOCK for k in range(BLOCKS)], text
    finally:
        stop(bench)
        if controller is not None:
            stop(controller)
        log.close()
        executor.shutdown()
        probe.destroy_node()


def test_a_bench_told_to_wait_or_gated_by_a_runner_stays_up_after_its_run(tmp_path):
    # Both at once, each bench and its commander in a namespace of their own: one told not to
    # exit when done, one whose start a runner gates (released by a parameter).
    rigs = {}
    try:
        for k, param in enumerate(['exit_when_done:=false', 'hold_start:=true']):
            namespace = f'/t{os.getpid()}_bench_stays_{k}'
            log = open(tmp_path / f'rig{k}.log', 'w+')
            bench = start('de_hw_sim', 'bench', namespace, log, f'duration:={DURATION}',
                          'lockstep:=false', param)
            controller = start('de_controllers', 'constant_command', namespace, log,
                               'voltage:=100.0')
            rigs[param] = (namespace, log, bench, controller)
        namespace, log, _, _ = rigs['hold_start:=true']  # the runner's start gate
        assert wait_for(lambda: 'waiting to start: hold_start' in Path(log.name).read_text(),
                        30.0, 0.1), Path(log.name).read_text()
        release = _set_parameter(namespace, 'hold_start', False)
        assert release, Path(log.name).read_text()
        deadline = time.monotonic() + 60.0
        for param, (_, log, bench, _) in rigs.items():
            while 'run complete' not in Path(log.name).read_text():
                assert bench.poll() is None, (param, Path(log.name).read_text())
                assert time.monotonic() < deadline, (param, Path(log.name).read_text())
                time.sleep(0.1)
        time.sleep(2.0)
        for param, (_, log, bench, _) in rigs.items():
            assert bench.poll() is None, (param, Path(log.name).read_text())  # still up
            assert stop(bench) == 0, param  # and Ctrl-C ends it cleanly
    finally:
        for _, log, bench, controller in rigs.values():
            stop(bench)
            stop(controller)
            log.close()


def _set_parameter(namespace, name, value) -> bool:
    """Set one parameter of the bench from a node of a private context."""
    import rclpy
    from rclpy.context import Context
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.parameter import Parameter
    from rclpy.parameter_client import AsyncParameterClient

    context = Context()
    rclpy.init(context=context)
    node = Node('releaser', context=context, namespace=namespace)
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(node)
    try:
        client = AsyncParameterClient(node, f'{namespace}/bench')
        deadline = time.monotonic() + 20.0
        while not client.services_are_ready() and time.monotonic() < deadline:
            executor.spin_once(timeout_sec=0.05)
        future = client.set_parameters([Parameter(name, value=value)])
        while not future.done() and time.monotonic() < deadline:
            executor.spin_once(timeout_sec=0.05)
        return future.done() and future.result().results[0].successful
    finally:
        executor.shutdown()
        node.destroy_node()
        rclpy.try_shutdown(context=context)
