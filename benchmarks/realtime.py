"""
The real-time harness: the tube loop with the bench in real time (``lockstep: false``) in one
process; latency from a block's publish to the arrival of its answering command at the
bench, and missed deadlines, beside the smoke loop in real time.
"""

from __future__ import annotations

import os
import time

import numpy as np

from benchmarks.report import row
from benchmarks.report import Row
from benchmarks.session import BenchmarkSession
from benchmarks.session import smoke_nodes
from benchmarks.session import TUBE_BLOCK
from benchmarks.session import TUBE_FS
from de_bringup.graph.spec import node_class
from de_bringup.graph.spec import NodeSpec
from de_bringup.graph.spec import RunError


def realtime_loop(nodes: tuple[NodeSpec, ...], duration: float, namespace: str,
                  settle: float = 0.5) -> dict:
    """
    Run ``nodes`` in one process with the bench in real time for ``duration`` s (its
    ``lockstep``, ``duration``, ``hold_start`` set here; a waveform on the system clock), released
    ``settle`` s after the start; returns ``latencies`` (s per answered block), ``missed``,
    ``blocks``.
    """
    import rclpy
    from rclpy.context import Context
    from rclpy.parameter import Parameter
    from rclpy.signals import SignalHandlerOptions

    from de_hw_sim.lockstep import BlockTiming
    from de_node_common.node_main import make_executor

    context = Context()
    rclpy.init(context=context, signal_handler_options=SignalHandlerOptions.NO)
    executor = make_executor(context)
    built = []
    try:
        for spec in nodes:
            params = dict(spec.parameters)
            if spec.executable == 'bench':
                params.update(lockstep=False, duration=float(duration), hold_start=True)
            if spec.executable == 'setpoint_waveform':
                params['clock'] = 'system'
            built.append(node_class(spec.executable)(
                parameter_overrides=[Parameter(k, value=v) for k, v in params.items()],
                context=context, namespace=namespace))
        bench = next(n for n, s in zip(built, nodes) if s.executable == 'bench')
        bench.timing = timing = BlockTiming()
        for node in built:
            executor.add_node(node)
        deadline = time.monotonic() + 20.0
        while not (bench._pub_voltage.get_subscription_count() > 0
                   and bench._sub_command.get_publisher_count() > 0):
            executor.spin_once(timeout_sec=0.02)
            if time.monotonic() > deadline:
                raise RunError('real-time graph did not connect within 20 s')
        end_settle = time.monotonic() + settle
        while time.monotonic() < end_settle:
            executor.spin_once(timeout_sec=0.02)
        bench.set_parameters([Parameter('hold_start', value=False)])
        deadline = time.monotonic() + duration * 3 + 30.0
        while not bench.finished:
            executor.spin_once(timeout_sec=0.05)
            if time.monotonic() > deadline:
                raise RunError('real-time run did not finish')
        drain = time.monotonic() + 0.3
        while time.monotonic() < drain:
            executor.spin_once(timeout_sec=0.02)
    finally:
        for node in reversed(built):
            executor.remove_node(node)
            node.destroy_node()
        executor.shutdown()
        rclpy.try_shutdown(context=context)
    lasts = sorted(timing.published)
    block = lasts[1] - lasts[0] if len(lasts) > 1 else 1  # samples
    latencies, missed, missed_blocks = [], 0, []
    for last in lasts:
        answered = timing.answered.get(last)
        # the next block's start; after the last block, one block period after its own
        next_start = timing.started.get(last + block,
                                        timing.started[last] + block / bench_rate(nodes))
        if answered is None or answered > next_start:
            missed += 1
            missed_blocks.append(last // block)
        if answered is not None:
            latencies.append(answered - timing.published[last])
    return {'latencies': np.asarray(latencies), 'missed': missed, 'blocks': len(lasts),
            'missed_blocks': missed_blocks}


def bench_rate(nodes: tuple[NodeSpec, ...]) -> float:
    """The bench's sample rate in ``nodes``, Hz."""
    bench = next(n for n in nodes if n.executable == 'bench')
    return float(bench.parameters.get('sample_rate', 1024.0))


def measure_realtime(session: BenchmarkSession) -> list[Row]:
    """Latency (median, p99) and missed deadlines of the tube loop in real time."""
    duration = 5.0 if session.quick else 60.0
    stats = {}
    for tag, nodes in (('smoke', smoke_nodes(TUBE_FS, TUBE_BLOCK)), ('tube', session.tube_loop())):
        session.log(f'realtime_{tag}: {duration:g} s in real time, one process ...')
        stats[tag] = realtime_loop(nodes, duration, f'/rt_{tag}_{os.getpid()}')
        lat = stats[tag]['latencies']
        session.log(f'realtime_{tag}: {stats[tag]["blocks"]} blocks, median latency '
                    f'{np.median(lat) * 1e3:.3g} ms, {stats[tag]["missed"]} missed')
    rows = []
    for stat, q in (('median', 50.0), ('p99', 99.0)):
        value, base = (float(np.percentile(stats[t]['latencies'], q)) * 1e3
                       for t in ('tube', 'smoke'))
        rows.append(row(f'realtime_latency_{stat}', value, 'ms', base,
                        f'smoke loop in real time, {stat}',
                        note='bench publish -> answering command at the bench'))
    tube, smoke = stats['tube'], stats['smoke']
    rows.append(row('realtime_missed_deadlines', tube['missed'], 'blocks', tube['blocks'],
                    'blocks of the run', high=0.0, on='value',
                    note=f'missed blocks {tube["missed_blocks"][:10]}; smoke loop: '
                         f'{smoke["missed"]} of {smoke["blocks"]} '
                         f'{smoke["missed_blocks"][:10]}; {duration:g} s, 31.25 ms blocks'))
    return rows
