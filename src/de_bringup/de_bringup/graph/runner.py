"""
The run loop: compose a run's nodes, release the bench, run to the end, record.

Nodes run in one process on one executor or one process each; the recorder and a monitor in the
runner's. The bench is held (``hold_start``) until the recorder hears every publisher and the graph
check passes. A lockstep run ends when ``/clock`` reaches ``duration``, a real-time one at the end
of the newest ``voltage`` block. Invariants: every controller commands its safe output before any
node is destroyed; the bag is closed in every case (docs/RUNNING.md, "The runner").
"""

from __future__ import annotations

import math
import time
from typing import Callable

import rclpy
from rclpy.context import Context
from rclpy.exceptions import NameValidationException
from rclpy.exceptions import ParameterException
from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.parameter_client import AsyncParameterClient
from rclpy.signals import SignalHandlerOptions

from de_bringup.graph.children import Children
from de_bringup.graph.ending import BenchStatus
from de_bringup.graph.ending import collect_health
from de_bringup.graph.ending import command_safe_outputs
from de_bringup.graph.external_bench import ExternalBenchError
from de_bringup.graph.external_bench import find_bench
from de_bringup.graph.external_bench import judge_bench
from de_bringup.graph.graph_check import check_graph
from de_bringup.graph.health import BlockGaps
from de_bringup.graph.parameters import as_overrides
from de_bringup.graph.parameters import converting
from de_bringup.graph.parameters import node_fqn
from de_bringup.graph.parameters import node_parameters
from de_bringup.graph.progress import Monitor
from de_bringup.graph.progress import progress_line
from de_bringup.graph.spec import check_bag_path
from de_bringup.graph.spec import COMMANDING
from de_bringup.graph.spec import node_class
from de_bringup.graph.spec import RunError
from de_bringup.graph.spec import RunInterrupted
from de_bringup.graph.spec import RunResult
from de_bringup.graph.spec import RunSpec
from de_bringup.nodes.recorder_node import RecorderNode
from de_node_common.node_main import default_discovery
from de_node_common.node_main import make_executor
from de_node_common.node_main import one_line_error
from de_node_common.node_main import StopSignals
from de_node_common.node_main import unknown_parameter_warnings
from de_node_common.scheduling import raise_priority
from de_node_common.status import DIAGNOSTICS_TOPIC
from de_node_common.topics import CLOCK
from de_node_common.topics import CONTRACT


def run(spec: RunSpec, *, log: Callable[[str], None] = print,
        progress_every: float = 2.0,
        on_progress: Callable[[float, float], None] | None = None) -> RunResult:
    """
    Run ``spec`` to its end and return what happened; the bag is closed in every case.

    :param progress_every: wall s between progress lines (0: none); ``on_progress(sim s, wall s)``
        is called at each.
    :raises RunError: the run could not start or did not complete.
    """
    context = Context()
    log(default_discovery())  # before init, and before the children inherit the environment
    if not spec.lockstep and spec.scheduling != 'none':
        # before init and before any child: the middleware's threads and the children inherit it
        log(raise_priority(spec.scheduling))
    # Signals only set a flag (see de_node_common.node_main.StopSignals): the run loop ends
    # itself, so Ctrl-C never lands inside an rclpy call.
    rclpy.init(context=context, signal_handler_options=SignalHandlerOptions.NO)
    stop = StopSignals().install()
    executor = make_executor(context)
    kwargs = {'context': context}
    if spec.namespace:
        kwargs['namespace'] = spec.namespace
    nodes: list[Node] = []
    recorder = None
    children = None
    interrupted = False
    rigs = spec.rig_namespaces()
    if spec.lockstep:
        monitor = Monitor(tuple(spec.clock_topic(rig) for rig in rigs), context=context)
    else:  # a real-time bench publishes no /clock
        monitor = Monitor(tuple(f'{rig}/voltage' for rig in rigs), blocks=True,
                          context=context)
    nodes.append(monitor)
    built: list[Node] = []  # the run's nodes in this process
    t_start = None
    origin = 0.0  # bench time at which the run starts (an external bench may run already)
    status = None
    health = None
    ending = 'run failed'

    def spin() -> None:
        if stop.requested:
            raise RunInterrupted
        executor.spin_once(timeout_sec=0.05)

    try:
        if spec.bag is not None:
            check_bag_path(spec.bag)  # before any node starts
        if spec.separate_processes:
            children = Children(spec, log)
        else:
            for rig in rigs:
                rig_kwargs = kwargs
                if spec.rigs:
                    rig_kwargs = {**kwargs, 'namespace': rig,
                                  'cli_args': ['--ros-args', '-r',
                                               f'/clock:={spec.clock_topic(rig)}']}
                for node in spec.nodes:
                    try:
                        nodes.append(converting(node_class(node.executable))(
                            parameter_overrides=as_overrides(node_parameters(spec, node)),
                            **rig_kwargs))
                    except (ParameterException, ValueError, NameValidationException,
                            _rclpy.RCLError) as err:
                        raise RunError(f'{node.executable}: refused its parameters: '
                                       f'{one_line_error(err)}') from None
                    built.append(nodes[-1])
                    if rig == rigs[0]:  # (one process per node: each child warns itself)
                        for line in unknown_parameter_warnings(nodes[-1]):
                            log(f'warning: {line}')
        for node in nodes:
            executor.add_node(node)
        bench_names = [(rig.rstrip('/') + '/bench') if rig else '/bench' for rig in rigs]
        if spec.external_bench:
            bench = external_bench(spin, monitor, spec, log)
            bench_names = [bench.node] if bench.held else []
        if not spec.lockstep and not spec.rigs:  # the bench's health, for one rig
            status = BenchStatus(monitor, bench.node if spec.external_bench
                                 else bench_names[0])
        check_graph(executor, monitor, spec, built, children, stop)  # before the bag exists
        if spec.bag is not None:
            # In real time the bench publishes no /clock: receive stamps are system time.
            rec_params = {'bag': str(spec.bag), 'storage': spec.storage,
                          'stamps': 'sim' if spec.lockstep else 'system',
                          'segment_duration': float(spec.segment_duration)}
            if spec.topics is not None:
                rec_params['topics'] = list(spec.topics)
            elif not spec.lockstep:
                rec_params['topics'] = [*(t for t in CONTRACT if t != CLOCK), DIAGNOSTICS_TOPIC]
            try:
                recorder = RecorderNode(parameter_overrides=as_overrides(rec_params), **kwargs)
            except (ParameterException, ValueError) as err:
                raise RunError(f'recorder: {one_line_error(err)}') from None
            nodes.append(recorder)
            executor.add_node(recorder)

        release_benches(executor, monitor, recorder, bench_names, children, log, stop)
        if status is not None and spec.external_bench and not bench_names:
            status.wait_fresh(spin)  # the run starts where the bench's counters are known
        t_start = time.monotonic()
        if spec.external_bench and not bench_names:  # running already, or started by itself
            origin = monitor.sim_time
            log(f'recording the external bench {bench.node} from bench time {origin:g} s'
                + (' (started with hold_start:=true it is recorded from its first block)'
                   if origin > 0.0 and 'hold_start' in bench.parameters else ''))
        for gaps in monitor.gaps.values():
            gaps.reset_counts()
        if status is not None:
            status.mark_start(counted_before=spec.external_bench and not bench_names)
        last_report = t_start
        while monitor.sim_time - origin < spec.duration - 1e-9:
            if stop.requested:
                raise RunInterrupted
            executor.spin_once(timeout_sec=0.05)
            now = time.monotonic()
            if children is not None:
                children.check()
            if recorder is not None and recorder.stopped:
                raise RunError(recording_stopped(recorder, monitor.sim_time))
            if now - monitor.last_progress > spec.stall_timeout:
                msg = (f'run stalled: no {"/clock" if spec.lockstep else "voltage block"} for '
                       f'{spec.stall_timeout:g} s at sim time {monitor.sim_time:.3f} s')
                raise RunError(msg)
            if progress_every and now - last_report >= progress_every:
                last_report = now
                log(progress_line(monitor.sim_time - origin, spec.duration, now - t_start,
                                  lockstep=spec.lockstep))
                if on_progress is not None:
                    on_progress(monitor.sim_time - origin, now - t_start)
        wall = time.monotonic() - t_start
        ending = 'run complete'
        sim = monitor.sim_time - origin
        if recorder is not None:
            # an external bench goes on publishing: what is in flight, not until it is quiet
            drain_recorder(executor, recorder, limit=1.0 if spec.external_bench else 10.0)
    except RunInterrupted:
        interrupted = True
        ending = 'run interrupted'
        wall = time.monotonic() - t_start if t_start else 0.0
        sim = monitor.sim_time - origin
        log('interrupted: closing the bag')
    finally:
        def spin_quietly() -> None:
            executor.spin_once(timeout_sec=0.02)

        if status is not None and t_start is not None and ending != 'run failed':
            # (the controllers still command meanwhile: their going safe is after the run)
            health = collect_health(spin_quietly, status,
                                    lambda: BlockGaps.total(monitor.gaps.values()),
                                    sim / wall if wall > 0.0 else math.nan,
                                    runs_on=spec.external_bench)
            log(health.line())
        # A bench that goes on (external, real time): the bag holds the safe commands. A
        # composed lockstep bench has ended: they come after the bag, which the scenarios judge.
        recorded_safe = spec.external_bench or not spec.lockstep
        if recorded_safe:
            command_safe_outputs(built, ending, spin_quietly, log)
        stop.restore()
        if children is not None:
            children.stop()
        counts = {}
        if recorder is not None:
            recorder.close()
            counts = recorder.counts
        if not recorded_safe:
            command_safe_outputs(built, ending, spin_quietly, log)
        for node in reversed(nodes):
            executor.remove_node(node)
            node.destroy_node()
        executor.shutdown()
        rclpy.try_shutdown(context=context)
    if recorder is not None and recorder.stopped:  # the disk filled while draining or closing
        raise RunError(recording_stopped(recorder, monitor.sim_time))
    return RunResult(sim_time=sim, wall_time=wall, counts=counts,
                     bag=spec.bag, interrupted=interrupted, health=health)


def external_bench(spin, monitor, spec: RunSpec, log: Callable[[str], None]):
    """The bench already running in the namespace, waited for and judged; its warnings logged."""
    controllers = [n.executable for n in spec.nodes if n.executable in COMMANDING]
    controller = node_fqn(controllers[0], spec.namespace) if len(controllers) == 1 else None
    try:
        bench = find_bench(spin, monitor, spec.namespace, lockstep=spec.lockstep,
                           timeout=spec.bench_timeout)
        warnings = judge_bench(bench, lockstep=spec.lockstep, controller=controller)
    except ExternalBenchError as err:
        raise RunError(str(err)) from None
    for line in warnings:
        log(f'warning: {line}')
    log(f'external bench: {bench.node}'
        + (' (held: released once the recorder is connected)' if bench.held else ''))
    return bench


def recording_stopped(recorder, sim_time: float) -> str:
    """One line: the recorder's storage failed, the run ends (de_run exits 1)."""
    return f'the recording stopped at sim time {sim_time:.3f} s: {recorder.stopped}'


def release_benches(executor, monitor, recorder, bench_names, children, log, stop,
                   timeout: float = 20.0) -> None:
    """Once the recorder hears every publisher and the ratings, set hold_start false."""
    clients = [AsyncParameterClient(monitor, name) for name in bench_names]
    deadline = time.monotonic() + timeout
    while True:
        if stop.requested:
            raise RunInterrupted
        executor.spin_once(timeout_sec=0.05)
        if children is not None:
            children.check()
        if all(c.services_are_ready() for c in clients) and (recorder is None or (
                recorder.matched() and (not clients or recorder.ask_the_bench())
                and all(monitor.count_publishers(t) > 0 for t in monitor.topics))):
            break
        if time.monotonic() > deadline:
            msg = f'the graph did not come up within {timeout:g} s (is the bench running?)'
            raise RunError(msg)
    # Let discovery settle so that late subscriptions are matched too.
    settle = time.monotonic() + 0.3
    while time.monotonic() < settle:
        executor.spin_once(timeout_sec=0.02)
    futures = [c.set_parameters([Parameter('hold_start', value=False)]) for c in clients]
    while not all(f.done() for f in futures):
        if stop.requested:
            raise RunInterrupted
        executor.spin_once(timeout_sec=0.05)
        if time.monotonic() > deadline + 5.0:
            msg = 'the bench did not answer the start request'
            raise RunError(msg)
    for future in futures:
        result = future.result()
        if not result.results[0].successful:
            msg = f'the bench refused to start: {result.results[0].reason}'
            raise RunError(msg)
    if futures:
        log('bench released' if len(futures) == 1 else f'{len(futures)} benches released')


def drain_recorder(executor, recorder, quiet: float = 0.3, limit: float = 10.0) -> None:
    """Spin until the recorder received nothing new but setpoints for ``quiet`` s."""
    def total() -> int:
        return sum(n for topic, n in recorder.counts.items()
                   if topic.rsplit('/', 1)[-1] != 'setpoint')

    last = total()
    t_quiet = time.monotonic()
    deadline = t_quiet + limit
    while time.monotonic() - t_quiet < quiet and time.monotonic() < deadline:
        executor.spin_once(timeout_sec=0.02)
        if total() != last:
            last = total()
            t_quiet = time.monotonic()

