"""
The runner (``de_run``): compose nodes, run them to a sim-time end in lockstep, record a bag.

There is no ``ros2 launch`` here, so this is the launch file. It builds the given nodes with
their parameters in one process on one executor (rclpy's ``EventsExecutor``, see
``de_node_common.node_main.make_executor``; the ``MultiThreadedExecutor`` of this rclpy build
stalls), or starts one process per node (``--separate-processes``); in
both cases the recorder and a small monitor live in the runner's process. The bench is held
(``hold_start``) until the recorder is connected to every publisher, then released; the run
ends when ``/clock`` reaches the bench's ``duration``, after the recorder has drained.

Several rigs in one graph (``RunSpec.rigs``, e.g. ``('/act1', '/act2')``): every node of the
run is started once per rig, in that rig's namespace, and every node of a rig gets the remap
rule ``/clock:=<rig>/clock``. Each lockstep bench is its own time base: the rigs advance at
their own pace (a rig waits only for its own controller), so one absolute ``/clock`` fed by
several benches would interleave times that jump back and forth, and a rig's sim-time
consumers (``setpoint_waveform``, the monitor) must follow its own bench. The remap gives each
rig its clock without a line of node code changing; the contract's absolute ``/clock`` stays
what a single rig (every ``de_run`` and scenario, unchanged) and real hardware use. (The
other choice, one bench publishing ``/clock`` for all, would pace every rig's setpoints by
one rig's progress: not repeatable.) The run ends when the slowest rig reaches the duration;
``RunResult.sim_time`` is that rig's time. Several rigs do not record yet: the recorder
stamps by the message on ``/clock`` exactly, which a remapped clock is not.

Real time (``--realtime``, or the bench's ``lockstep: false``): the bench paces itself to the
wall clock and publishes no ``/clock``, so the runner follows the end of the newest ``voltage``
block instead, the recorder stamps in system time (and records no ``/clock``), a
``setpoint_waveform`` runs on the system clock unless told otherwise, and progress is shown
against the wall clock. At the end of a real-time run of one rig the runner prints the loop's
health in one line (blocks, late blocks, watchdog trips, blocks at the safe command from the
bench's ``~/status``, and the blocks it found missing from ``voltage``; unknown what no one
reported) and keeps it in ``RunResult.health`` (:mod:`de_bringup.graph.health`).

An external bench (``RunSpec.external_bench``): no bench node is composed; the runner waits
for the bench's topics in the namespace, releases it if it is held, and counts the duration
from where the bench is when the run starts (:mod:`de_bringup.graph.external_bench`). As the
run ends, every composed node that has ``command_safe_output`` commands the safe output before
any node is destroyed (:mod:`de_bringup.graph.ending`): an external bench outlives the run.

The graph is checked before the bench is released: a topic a node of the run subscribes to
that nothing publishes (``strain`` from an ``fft_estimator`` without a sensing model, ``/clock``
from a real-time bench) refuses the run in one line naming the cause; ``setpoint``, ``load``
and ``command`` may come later (``de_setpoint``, a controller started by hand: the bench waits
for its commander itself).

Parameters: ``--params-file`` sections are read by rclpy's parser and matched as ROS 2 does (the
node's full name, ``/**`` and ``/*`` wildcards, later sections win); an integer given for a
parameter the node declares as a float is given to it as that float (the nodes keep ROS 2's
strict typing, the runner converts, in one process).

Rigs on the command line (``--rigs N``): N copies of the rig, ``<namespace>/rig1`` ..
``rigN``, in one process and one graph as above (not recorded), or with ``--rig-processes``
each in a ``de_run`` child of its own, on a DDS domain of its own, with a bag each
(:mod:`de_bringup.graph.rig_processes`). A ``--params-file`` section applies to the rigs whose
node names it matches (``/rig2/bench``: rig 2 only), so rigs in processes may differ; rigs in
one process share their parameters.

Exit status: 0 on success, 1 when the run failed (a node refused its parameters, a child
process died, the run stalled, no external bench came), 3 when a real-time loop fell back to
the safe command or lost blocks (unless ``--tolerate-fallbacks``), 130 on Ctrl-C; the bag is
closed and complete in every case.

Children die with the runner: each child process is started with the Linux parent-death
signal set to SIGTERM (``prctl(PR_SET_PDEATHSIG)``, kept across the exec), so a SIGKILLed
runner leaves no bench or controller behind; each stops as on Ctrl-C (``node_main``). The
runner, like every node, keeps DDS discovery on localhost unless ``ROS_AUTOMATIC_DISCOVERY_RANGE``
is set (one log line at start), and warns about a parameter no node of the run declares.
"""

from __future__ import annotations

import argparse
import ctypes
import dataclasses
import importlib
import math
import os
from pathlib import Path
import re
import signal
import subprocess
import sys
import tempfile
import time
from typing import Callable

from de_interfaces.msg import SampleBlock
import rclpy
from rclpy.context import Context
from rclpy.exceptions import NameValidationException
from rclpy.exceptions import ParameterException
from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.parameter import parameter_dict_from_yaml_file
from rclpy.parameter_client import AsyncParameterClient
from rclpy.signals import SignalHandlerOptions
from rclpy.validate_namespace import validate_namespace
from rclpy.validate_topic_name import validate_topic_name
from rosgraph_msgs.msg import Clock as ClockMsg
import yaml

from de_bringup.graph.ending import BenchStatus
from de_bringup.graph.ending import collect_health
from de_bringup.graph.ending import command_safe_outputs
from de_bringup.graph.external_bench import ExternalBenchError
from de_bringup.graph.external_bench import find_bench
from de_bringup.graph.external_bench import judge_bench
from de_bringup.graph.health import BlockGaps
from de_bringup.graph.health import EXIT_FALLBACK
from de_bringup.graph.health import RealtimeHealth
from de_bringup.nodes.recorder_node import RecorderNode
from de_node_common.node_main import default_discovery
from de_node_common.scheduling import POLICIES
from de_node_common.scheduling import raise_priority
from de_node_common.node_main import make_executor
from de_node_common.node_main import one_line_error
from de_node_common.node_main import StopSignals
from de_node_common.node_main import unknown_parameter_warnings
from de_node_common.qos import CLOCK_QOS
from de_node_common.qos import SAMPLE_INPUT_QOS
from de_node_common.topics import CLOCK
from de_node_common.topics import CONTRACT

# Executable name -> (package, 'module:NodeClass'): the nodes the runner can compose.
NODE_REGISTRY = {
    'bench': ('de_hw_sim', 'de_hw_sim.bench_node:BenchNode'),
    'constant_command': ('de_controllers',
                         'de_controllers.constant_command_node:ConstantCommandNode'),
    'fft_estimator': ('de_self_sensing', 'de_self_sensing.fft_estimator_node:FftEstimatorNode'),
    'ekf_estimator': ('de_self_sensing', 'de_self_sensing.ekf_estimator_node:EkfEstimatorNode'),
    'pi_controller': ('de_controllers', 'de_controllers.pi_controller_node:PiControllerNode'),
    'smc_controller': ('de_controllers', 'de_controllers.smc_controller_node:SmcControllerNode'),
    'setpoint_waveform': ('de_controllers',
                          'de_controllers.setpoint_waveform_node:SetpointWaveformNode'),
    'load_profile': ('de_bringup', 'de_bringup.nodes.load_profile_node:LoadProfileNode'),
    'sample_stream': ('de_bringup', 'de_bringup.nodes.sample_stream_node:SampleStreamNode'),
}


class RunError(Exception):
    """A run could not be set up or did not complete; the message is one line."""


class RunInterrupted(Exception):
    """SIGINT or SIGTERM arrived during a run (the run loop, not a signal handler, raises it)."""


@dataclasses.dataclass(frozen=True)
class NodeSpec:
    """
    One node of a run.

    :param executable: a key of ``NODE_REGISTRY``.
    :param parameters: parameter overrides, name -> value.
    """

    executable: str
    parameters: dict = dataclasses.field(default_factory=dict)

    def __post_init__(self) -> None:
        if self.executable not in NODE_REGISTRY:
            msg = f'unknown node {self.executable!r} (known: {", ".join(sorted(NODE_REGISTRY))})'
            raise RunError(msg)
        for name, value in self.parameters.items():
            if not isinstance(name, str) or not name:
                raise RunError(f'{self.executable}: parameter name {name!r} is not a name')
            problem = _value_problem(value)
            if problem:
                raise RunError(f'{self.executable}: parameter {name}: {problem}')


@dataclasses.dataclass(frozen=True)
class RunSpec:
    """
    What to run.

    :param nodes: the nodes; exactly one must be the ``bench`` (none with ``external_bench``).
    :param duration: sim time to run, s (> 0).
    :param bag: bag directory to write, or None for no recording.
    :param storage: ``mcap`` or ``sqlite3``.
    :param segment_duration: s of sim time per bag segment, the most a SIGKILL of the
        recorder loses (0: one storage file; :mod:`de_bringup.bag.storage`).
    :param topics: topics to record (None: the contract's topics).
    :param namespace: namespace of every node (``''``: none).
    :param rigs: namespaces of several rigs that each run all of ``nodes``, with ``/clock``
        remapped to ``<rig>/clock`` (module docstring); empty: one rig in ``namespace``.
    :param separate_processes: one process per node instead of one process for all.
    :param stall_timeout: wall seconds without sim-time progress before the run fails.
    :param realtime: the bench paces itself to the wall clock (``lockstep: false``); the
        bench's own ``lockstep: false`` means the same (module docstring).
    :param external_bench: no bench node is composed: the bench runs already in
        ``namespace`` (:mod:`de_bringup.graph.external_bench`).
    :param bench_timeout: wall s to wait for an external bench's topics.
    :param scheduling: real time: the runner process's scheduling, inherited by every thread
        and child it starts (:mod:`de_node_common.scheduling`: ``fifo``, ``nice``, ``none``);
        ``de_run`` asks ``fifo``, a caller in its own process (a test) gets ``none``.
    """

    nodes: tuple[NodeSpec, ...]
    duration: float
    bag: Path | None = None
    storage: str = 'mcap'
    segment_duration: float = 0.0
    topics: tuple[str, ...] | None = None
    namespace: str = ''
    rigs: tuple[str, ...] = ()
    separate_processes: bool = False
    stall_timeout: float = 30.0
    realtime: bool = False
    external_bench: bool = False
    bench_timeout: float = 10.0
    scheduling: str = 'none'

    def __post_init__(self) -> None:
        benches = sum(n.executable == 'bench' for n in self.nodes)
        if self.external_bench:
            if benches:
                msg = ('an external bench and a bench node contradict each other: drop bench '
                       'from the nodes, or --external-bench')
                raise RunError(msg)
            if self.rigs:
                raise RunError('an external bench is one rig: give --namespace, not rigs')
            if not (math.isfinite(self.bench_timeout) and self.bench_timeout > 0.0):
                msg = f'bench timeout must be a finite wall time > 0 s, got {self.bench_timeout}'
                raise RunError(msg)
        elif benches != 1:
            msg = ('a run needs exactly one bench node, or --external-bench (or no bench node '
                   'and --namespace) for a bench running outside it')
            raise RunError(msg)
        if self.realtime and self._bench_lockstep() is True:
            msg = 'realtime and bench:lockstep=true contradict each other: give one of them'
            raise RunError(msg)
        # Every node of an executable has that executable's name: twice is two nodes of one
        # name in one namespace, e.g. two controllers answering each block (issue 11).
        twice = sorted({n.executable for n in self.nodes
                        if sum(m.executable == n.executable for m in self.nodes) > 1})
        if twice:
            msg = (f'{", ".join(twice)} given twice: two nodes of one name in one namespace '
                   '(two controllers would both command the bench); give each node once')
            raise RunError(msg)
        if not (math.isfinite(self.duration) and self.duration > 0.0):
            msg = f'duration must be a finite sim time > 0 s, got {self.duration}'
            raise RunError(msg)
        for ns in (self.namespace, *self.rigs):
            _check_namespace(ns)
        for topic in self.topics or ():
            try:
                validate_topic_name(topic)
            except NameValidationException as err:
                raise RunError(f'topics: {one_line_error(err)}') from None
        if self.rigs:
            if self.namespace:
                raise RunError('give either namespace or rigs, not both')
            if len(set(self.rigs)) != len(self.rigs) or not all(
                    r.startswith('/') and len(r) > 1 and not r.endswith('/') for r in self.rigs):
                msg = f'rigs must be distinct absolute namespaces such as /act1, got {self.rigs}'
                raise RunError(msg)
            if self.bag is not None:
                raise RunError('several rigs cannot be recorded yet (run_graph docstring)')

    def _bench_lockstep(self):
        bench = next((n for n in self.nodes if n.executable == 'bench'), None)
        return None if bench is None else bench.parameters.get('lockstep')

    @property
    def lockstep(self) -> bool:
        """False when the bench runs in real time (``realtime``, or its ``lockstep: false``)."""
        return not self.realtime and self._bench_lockstep() is not False

    def rig_namespaces(self) -> tuple[str, ...]:
        """The namespace of each rig (``''``: the root)."""
        return self.rigs or (self.namespace,)

    def clock_topic(self, rig: str) -> str:
        """The ``/clock`` a rig's nodes use: remapped per rig when there are several."""
        return f'{rig}{CLOCK}' if self.rigs else CLOCK


@dataclasses.dataclass
class RunResult:
    """What a run did."""

    sim_time: float  # s, the last /clock seen
    wall_time: float  # s, from the bench's start to the end of the run
    counts: dict  # topic -> messages recorded
    bag: Path | None
    interrupted: bool = False
    health: RealtimeHealth | None = None  # real time, one rig: the loop's health

    @property
    def real_time_factor(self) -> float:
        return self.sim_time / self.wall_time if self.wall_time > 0 else math.inf


def factor_text(factor: float) -> str:
    """A real-time factor with at least two significant digits (``0.031``, ``1.5``, ``36``)."""
    if not math.isfinite(factor):
        return 'inf'
    if factor == 0.0:
        return '0'
    return f'{factor:.0f}' if factor >= 10.0 else f'{factor:#.2g}'.rstrip('.')


def wall_text(seconds: float) -> str:
    """A wall-time span as a person reads it: ``42 s``, ``3 min 05 s``, ``2 h 10 min``."""
    s = max(0, round(seconds))
    if s < 60:
        return f'{s} s'
    if s < 3600:
        return f'{s // 60} min {s % 60:02d} s'
    return f'{s // 3600} h {s % 3600 // 60:02d} min'


def progress_line(sim: float, duration: float, wall: float, *, lockstep: bool = True) -> str:
    """
    One progress line: in lockstep the sim time, the real-time factor and the wall time left
    at that factor; in real time the wall clock, where the bench is against it, and the time
    left.

    :param sim: sim time reached, s.
    :param duration: the run's sim time, s.
    :param wall: wall time since the bench was released, s.
    """
    left = max(duration - sim, 0.0)
    if not lockstep:
        return (f'wall {wall:8.1f} / {duration:g} s   bench at {sim:.3f} s '
                f'({max(wall - sim, 0.0):.2f} s behind)   ETA {wall_text(left)}')
    factor = sim / wall if wall > 0.0 else math.inf
    eta = wall_text(left / factor) if 0.0 < factor < math.inf else 'unknown'
    return (f'sim {sim:8.3f} / {duration:g} s   real-time factor {factor_text(factor)}   '
            f'ETA {eta}')


class Monitor(Node):
    """
    Follows the bench's time for progress and the end: ``/clock`` in lockstep (raw, without a
    sim-time TimeSource), or in real time, where the bench publishes no ``/clock``, the end of
    the newest ``voltage`` block (``first_index`` + its samples, over ``sample_rate``), and
    then counts the blocks missing from that stream (``gaps``, for the real-time health).

    :param topics: the topics to follow, one per rig; ``sim_time`` is the slowest rig's.
    :param blocks: ``topics`` are ``SampleBlock`` topics, not ``/clock`` ones.
    """

    def __init__(self, topics: tuple[str, ...] = (CLOCK,), *, blocks: bool = False,
                 **kwargs) -> None:
        super().__init__('run_monitor', **kwargs)
        self.topics = tuple(topics)
        self.sim_time = 0.0
        self.last_progress = time.monotonic()
        self._times = dict.fromkeys(self.topics, 0.0)
        self.gaps = {topic: BlockGaps() for topic in self.topics} if blocks else {}
        for topic in self.topics:
            if blocks:
                self.create_subscription(
                    SampleBlock, topic, lambda msg, topic=topic: self._on_block(topic, msg),
                    SAMPLE_INPUT_QOS)
            else:
                self.create_subscription(
                    ClockMsg, topic, lambda msg, topic=topic: self._advance(
                        topic, msg.clock.sec + msg.clock.nanosec * 1e-9), CLOCK_QOS)

    def _on_block(self, topic: str, msg: SampleBlock) -> None:
        self.gaps[topic].see(msg.first_index, len(msg.data))
        self._advance(topic, (msg.first_index + len(msg.data)) / msg.sample_rate
                      if msg.sample_rate > 0.0 else None)

    def _advance(self, topic: str, t: float | None) -> None:
        if t is None:
            return
        self._times[topic] = t
        self.sim_time = min(self._times.values())
        self.last_progress = time.monotonic()


def node_class(executable: str) -> type:
    """The ``Node`` subclass of a ``NODE_REGISTRY`` executable (imported on first use)."""
    module, cls = NODE_REGISTRY[executable][1].split(':')
    return getattr(importlib.import_module(module), cls)


def as_declared(default, value):
    """
    ``value`` in the type of a parameter declared with ``default``: an integer (or a list of
    them) given for a float parameter (or list) is that float; anything else is unchanged.
    rclpy refuses ``100`` for a parameter declared ``0.0``; the runner's user meant ``100.0``.
    """
    def is_int(v) -> bool:
        return isinstance(v, int) and not isinstance(v, bool)

    def is_float(v) -> bool:
        return isinstance(v, float)

    if default is Parameter.Type.DOUBLE or is_float(default):
        return float(value) if is_int(value) else value
    floats = default is Parameter.Type.DOUBLE_ARRAY or (
        isinstance(default, (list, tuple)) and default and all(map(is_float, default)))
    if floats and isinstance(value, (list, tuple)) and value and all(map(is_int, value)):
        return [float(v) for v in value]
    return value


def _converting(cls: type) -> type:
    """
    ``cls`` with :func:`as_declared` applied to each override as its parameter is declared.

    Only the runner's copy of the node converts: the node itself (``ros2 run``) keeps ROS 2's
    strict typing. (rclpy takes an override's type as given; the declared type is known only at
    ``declare_parameters``, which every ``declare_parameter`` goes through.)
    """
    def declare_parameters(self, namespace, parameters, ignore_override=False):
        overrides = self._parameter_overrides
        for item in parameters:
            name = f'{namespace}.{item[0]}' if namespace else item[0]
            if len(item) > 1 and name in overrides:
                value = as_declared(item[1], overrides[name].value)
                if value is not overrides[name].value:
                    overrides[name] = Parameter(name, value=value)
        return cls.declare_parameters(self, namespace, parameters, ignore_override)

    return type(cls.__name__, (cls,), {'declare_parameters': declare_parameters,
                                        '__module__': cls.__module__, '__doc__': cls.__doc__})


# The nodes that publish ``command``. The runner names the one it composed as the bench's
# ``commander``: else a command publisher already on the domain, heard first, would become
# the commander and every command of the composed controller be ignored.
COMMANDING = frozenset({'pi_controller', 'smc_controller', 'constant_command'})


def _node_parameters(spec: RunSpec, node: NodeSpec) -> dict:
    """
    A node's parameters; the bench's get the run's duration, lockstep or real time, the start
    gate and, unless given, the composed controller as its commander; in real time a ``setpoint_waveform`` runs on the system clock unless told.
    """
    params = dict(node.parameters)
    if node.executable == 'bench':
        params.update(duration=float(spec.duration), hold_start=True, lockstep=spec.lockstep)
        controllers = [n.executable for n in spec.nodes if n.executable in COMMANDING]
        if len(controllers) == 1:  # the composed controller, not whoever is heard first
            params.setdefault('commander', controllers[0])
    if node.executable == 'setpoint_waveform' and not spec.lockstep:
        params.setdefault('clock', 'system')
    return params


# Topics a node may subscribe to with nothing publishing them yet: setpoints and loads come
# when someone sends them (de_setpoint, a load_profile started later), and the bench waits for
# its commander itself (a controller started by hand).
MAY_COME_LATER = frozenset({'setpoint', 'load', 'command'})
GRAPH_WAIT = 2.0  # s: how long a publisher outside the run (a node started by hand) may take


def why_unpublished(spec: RunSpec, subscriber: str, topic: str) -> str:
    """Why nothing of ``spec`` publishes ``topic`` that ``subscriber`` needs, and the fix."""
    names = {n.executable for n in spec.nodes}
    base = topic.rsplit('/', 1)[-1]
    if base == 'strain' and 'fft_estimator' in names:
        return ('fft_estimator publishes no strain (no displacement) without a sensing model: '
                'give it the calibration, --params-file fft_estimator:CALIBRATION.yaml '
                "(de_calibrate writes one; a scenario's is in bags/<run>_calibration/)")
    if base == 'strain':
        return 'add an estimator that publishes it (ekf_estimator, or fft_estimator with a model)'
    if base == 'clock' and not spec.lockstep:
        if subscriber == 'setpoint_waveform':
            return ('a real-time bench publishes no /clock: set setpoint_waveform:clock=system '
                    '(its default with --realtime)')
        return f'a real-time bench publishes no /clock, by which {subscriber} is timed'
    return 'no node of the run publishes it, and none outside it does yet'


def graph_problems(spec: RunSpec, subscriptions, publishers, published_outside) -> list[str]:
    """
    What keeps the composed graph from running, one sentence each (empty: nothing).

    :param subscriptions: ``(node, topic)`` of the run's nodes, topics fully qualified.
    :param publishers: the topics the run's nodes publish.
    :param published_outside: ``topic -> bool``, a publisher in the ROS graph.
    """
    problems = []
    for node, topic in dict.fromkeys(subscriptions):
        base = topic.rsplit('/', 1)[-1]
        # a real-time bench has a /clock publisher, but publishes nothing on it
        silent_clock = base == 'clock' and not spec.lockstep
        if base in MAY_COME_LATER or (not silent_clock and (
                topic in publishers or published_outside(topic))):
            continue
        executable = node.rsplit('/', 1)[-1]
        problems.append(f'{node} subscribes {topic}, which nothing publishes: '
                        f'{why_unpublished(spec, executable, topic)}')
    return problems


def _overrides(params: dict) -> list[Parameter]:
    return [Parameter(name, value=value) for name, value in params.items()]


def namespace_problem(namespace: str) -> str:
    """
    Why rclpy would refuse ``namespace`` as a node's namespace, in one line ('' if it takes
    it: '' is the root, a relative one is made absolute).
    """
    if not namespace:
        return ''
    try:
        validate_namespace(namespace if namespace.startswith('/') else '/' + namespace)
    except NameValidationException as err:
        return one_line_error(err)
    return ''


def _check_namespace(namespace: str) -> None:
    problem = namespace_problem(namespace)
    if problem:
        raise RunError(f'namespace: {problem}')


def _value_problem(value) -> str:
    """
    Why ``value`` cannot be a ROS parameter value ('' if it can): a bool, int, float or
    string, or a list of one of them (numbers mixed with floats count as floats: see
    :func:`parameter_value`).
    """
    if isinstance(value, (bool, int, float, str)):
        return ''
    if isinstance(value, (list, tuple)):
        kinds = {bool if isinstance(v, bool) else float if isinstance(v, (int, float))
                 else str if isinstance(v, str) else None for v in value}
        if None in kinds:
            return f'a list of bool, numbers or strings only, got {list(value)!r}'
        if len(kinds) > 1:
            return (f'a list must hold one type (all numbers, all strings or all booleans), '
                    f'got {list(value)!r}')
        return ''
    return f'a bool, number, string or list of one of them, got {value!r}'


def _yaml11_float(value):
    """A string YAML 1.1 reads for a float written without a dot ('1e7', '1.0e9'), as float."""
    if isinstance(value, str):
        try:
            return float(value)
        except ValueError:
            return value
    return value


def parameter_value(value):
    """
    A parameter value read from YAML as rclpy needs it, or RunError why not.

    YAML 1.1 reads ``1e7`` and ``1.0e9`` as strings: those become floats, in a list too; a list
    of integers and floats becomes floats (``[0, 2.5]``); anything else mixed is refused.
    """
    if isinstance(value, list):
        value = [_yaml11_float(v) for v in value]
        if (any(isinstance(v, float) for v in value)
                and all(isinstance(v, (int, float)) and not isinstance(v, bool)
                        for v in value)):
            value = [float(v) for v in value]
    else:
        value = _yaml11_float(value)
    problem = _value_problem(value)
    if problem:
        raise RunError(problem)
    return value


def check_bag_path(bag: Path) -> None:
    """
    Refuse a bag path that cannot be created (/sys, under a file, read-only) before any node
    starts: its directory is made and removed again (it did not exist, so it is ours).
    """
    bag = Path(bag)
    if bag.exists() or bag.is_symlink():
        raise RunError(f'bag {bag} exists already: choose another bag name or remove it')
    try:
        bag.parent.mkdir(parents=True, exist_ok=True)
        bag.mkdir()
        bag.rmdir()
    except OSError as err:
        raise RunError(f'bag {bag}: cannot create the bag ({err.strerror or err})') from None


# prctl(2) option: the signal a process gets when the thread that started it dies.
PR_SET_PDEATHSIG = 1


def parent_death_preexec() -> Callable[[], None] | None:
    """
    A ``preexec_fn`` that gives a child SIGTERM when the runner dies, even by SIGKILL.

    prctl is looked up here, in the parent, so the child between fork and exec only makes the
    one call (and leaves at once if the runner died before it). None where there is no prctl.
    """
    if not sys.platform.startswith('linux'):
        return None
    try:
        prctl = ctypes.CDLL(None, use_errno=True).prctl
    except (OSError, AttributeError):
        return None
    parent = os.getpid()
    sigterm = int(signal.SIGTERM)

    def preexec() -> None:
        prctl(PR_SET_PDEATHSIG, sigterm, 0, 0, 0)
        if os.getppid() != parent:  # the runner is gone already: nobody would signal
            os._exit(1)

    return preexec


class _Children:
    """One process per node: start from the installed executables, stop with SIGINT."""

    def __init__(self, spec: RunSpec, log: Callable[[str], None]) -> None:
        from ament_index_python.packages import get_package_prefix

        self._procs: list[tuple[str, subprocess.Popen]] = []
        self._tmp = tempfile.TemporaryDirectory(prefix='de_run_')
        die_with_parent = parent_death_preexec()
        for i, node in enumerate(spec.nodes):
            package = NODE_REGISTRY[node.executable][0]
            exe = Path(get_package_prefix(package)) / 'lib' / package / node.executable
            params_file = Path(self._tmp.name) / f'{i}_{node.executable}.yaml'
            params_file.write_text(yaml.safe_dump(
                {'/**': {'ros__parameters': _node_parameters(spec, node)}}))
            for rig in spec.rig_namespaces():
                cmd = [str(exe), '--ros-args', '--params-file', str(params_file)]
                if rig:
                    cmd += ['-r', f'__ns:={rig}']
                if spec.rigs:
                    cmd += ['-r', f'/clock:={spec.clock_topic(rig)}']
                # The whole environment goes to the child: the ROS wheels re-exec with
                # LD_LIBRARY_PATH and fail in a child that inherits only part of it.
                self._procs.append((node.executable, subprocess.Popen(
                    cmd, env=os.environ.copy(), preexec_fn=die_with_parent)))
                log(f'started {rig}/{node.executable} (pid {self._procs[-1][1].pid})'
                    if spec.rigs else
                    f'started {node.executable} (pid {self._procs[-1][1].pid})')

    def check(self) -> None:
        for name, proc in self._procs:
            code = proc.poll()
            if code is not None:
                msg = f'{name} exited with status {code} before the run ended'
                raise RunError(msg)

    def stop(self) -> None:
        for _, proc in self._procs:
            if proc.poll() is None:
                proc.send_signal(signal.SIGINT)
        deadline = time.monotonic() + 5.0
        for _, proc in self._procs:
            try:
                proc.wait(timeout=max(0.1, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()
        self._tmp.cleanup()


def run(spec: RunSpec, *, log: Callable[[str], None] = print,
        progress_every: float = 2.0,
        on_progress: Callable[[float, float], None] | None = None) -> RunResult:
    """
    Run ``spec`` to its end and return what happened; the bag is closed in every case.

    :param progress_every: wall seconds between progress lines (0: none).
    :param on_progress: called with (sim time s, wall time s since the start) at each
        progress line (a soak test samples memory there).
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
            children = _Children(spec, log)
        else:
            for rig in rigs:
                rig_kwargs = kwargs
                if spec.rigs:
                    rig_kwargs = {**kwargs, 'namespace': rig,
                                  'cli_args': ['--ros-args', '-r',
                                               f'/clock:={spec.clock_topic(rig)}']}
                for node in spec.nodes:
                    try:
                        nodes.append(_converting(node_class(node.executable))(
                            parameter_overrides=_overrides(_node_parameters(spec, node)),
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
            status = BenchStatus(monitor, (bench.node if spec.external_bench
                                           else bench_names[0]) + '/status')
        _check_graph(executor, monitor, spec, built, children, stop)  # before the bag exists
        if spec.bag is not None:
            # In real time the bench publishes no /clock: receive stamps are system time.
            rec_params = {'bag': str(spec.bag), 'storage': spec.storage,
                          'stamps': 'sim' if spec.lockstep else 'system',
                          'segment_duration': float(spec.segment_duration)}
            if spec.topics is not None:
                rec_params['topics'] = list(spec.topics)
            elif not spec.lockstep:
                rec_params['topics'] = [t for t in CONTRACT if t != CLOCK]
            try:
                recorder = RecorderNode(parameter_overrides=_overrides(rec_params), **kwargs)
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
    """
    The bench running outside the run in its namespace, waited for and judged
    (:mod:`de_bringup.graph.external_bench`); its warnings logged.
    """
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


def _run_endpoints(monitor: Monitor, spec: RunSpec, built: list[Node]):
    """
    ``(subscriptions, publishers)`` of the run's nodes (:func:`graph_problems`): from the
    nodes themselves in one process, from the ROS graph for children (None until every child
    node has been discovered).
    """
    subscriptions, publishers = [], set()
    if built:
        for node in built:
            name = node.get_fully_qualified_name()
            subscriptions += [(name, sub.topic_name) for sub in node.subscriptions]
            publishers |= {pub.topic_name for pub in node.publishers}
        return subscriptions, publishers
    known = set(monitor.get_node_names_and_namespaces())
    for rig in spec.rig_namespaces():
        namespace = '/' + rig.strip('/')
        for node in spec.nodes:
            if (node.executable, namespace) not in known:
                return None
            name = namespace.rstrip('/') + '/' + node.executable
            subscriptions += [(name, topic) for topic, _ in
                              monitor.get_subscriber_names_and_types_by_node(
                                  node.executable, namespace)]
            publishers |= {topic for topic, _ in monitor.get_publisher_names_and_types_by_node(
                node.executable, namespace)}
    return subscriptions, publishers


def _check_graph(executor, monitor, spec, built, children, stop, timeout: float = 20.0) -> None:
    """
    Refuse, in one line, a graph that cannot run (:func:`graph_problems`) while the bench is
    still held; a missing publisher may come from outside the run within ``GRAPH_WAIT``.
    """
    deadline = time.monotonic() + timeout
    patience = None
    while True:
        if stop.requested:
            raise RunInterrupted
        if children is not None:
            children.check()
        endpoints = _run_endpoints(monitor, spec, built)
        if endpoints is not None:
            problems = graph_problems(spec, *endpoints,
                                      lambda topic: monitor.count_publishers(topic) > 0)
            if not problems:
                return
            patience = patience or time.monotonic() + GRAPH_WAIT
            if time.monotonic() > patience:
                raise RunError('the graph cannot run: ' + '; '.join(problems))
        elif time.monotonic() > deadline:
            msg = f'the graph did not come up within {timeout:g} s (a node did not start)'
            raise RunError(msg)
        executor.spin_once(timeout_sec=0.05)


def release_benches(executor, monitor, recorder, bench_names, children, log, stop,
                   timeout: float = 20.0) -> None:
    """
    Wait until the recorder hears every publisher and has the bench's ratings, then set each
    bench's hold_start false.
    """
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
    """
    Spin until the recorder has received nothing new for ``quiet`` seconds; setpoints do not
    count (a waveform on the system clock, in real time, goes on publishing after the end).
    """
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


def parse_value(text: str):
    """
    A parameter value from the command line, read as a YAML scalar or list
    (:func:`parameter_value`).

    :raises RunError: not YAML, or not a value a ROS parameter can hold.
    """
    try:
        value = yaml.safe_load(text)
    except yaml.YAMLError as err:
        raise RunError(f'not a YAML value ({" ".join(str(err).split())})') from None
    return parameter_value(value)


def _flatten(params: dict, prefix: str = '') -> dict:
    """Nested mappings of a ROS 2 parameter file as dotted names (``a: {b: 1}`` -> ``a.b``)."""
    out = {}
    for key, value in params.items():
        if not isinstance(key, str) or not key:
            raise RunError(f'parameter name {key!r} is not a name')
        if isinstance(value, dict):
            out.update(_flatten(value, f'{prefix}{key}.'))
        else:
            try:
                out[prefix + key] = parameter_value(value)
            except RunError as err:
                raise RunError(f'{prefix + key}: {err}') from None
    return out


def section_matches(key: str, node_fqn: str) -> bool:
    """
    Whether the section ``key`` of a ROS 2 parameter file applies to the node ``node_fqn``
    (``/ns/name``), as ROS 2 matches them (rclcpp's ``parameter_map_from``): a leading ``/`` is
    implied, ``/*`` stands for one name, ``/**`` for any number of them (none too).
    """
    key = key if key.startswith('/') else '/' + key
    pattern = ''.join(r'(/\w+)*' if part == '/**' else r'(/\w+)' if part == '/*'
                      else re.escape(part) for part in re.split(r'(/\*\*|/\*)', key))
    return re.fullmatch(pattern, node_fqn) is not None


def node_fqn(node: str, namespace: str = '') -> str:
    """The fully qualified name of node ``node`` in ``namespace`` ('' the root, relative ok)."""
    namespace = namespace.strip('/')
    return f'/{namespace}/{node}' if namespace else f'/{node}'


# The largest parameter file read, bytes: ours are a few kB (a calibration, a load profile);
# without a bound /dev/zero was read until memory ran out, and 2 M list elements took 105 s.
PARAMS_FILE_MAX = 1 << 20


def _read_yaml(path: Path):
    try:
        with open(path, 'rb') as stream:
            data = stream.read(PARAMS_FILE_MAX + 1)
        if len(data) > PARAMS_FILE_MAX:
            raise RunError(f'params file {path}: larger than {PARAMS_FILE_MAX >> 20} MiB, not '
                           'read (a parameter file is a few kB)')
        return yaml.safe_load(data.decode()) or {}
    except (OSError, yaml.YAMLError) as err:
        reason = f'{err.strerror} ' if isinstance(err, OSError) and err.strerror else str(err)
        raise RunError(f'params file {path}: {" ".join(reason.split())}') from None
    except ValueError:  # UnicodeDecodeError: a binary file
        raise RunError(f'params file {path}: not a text (YAML) file') from None


def _sections(loaded) -> list:
    """The node sections (``NODE: {ros__parameters: ...}``) of a parameter file, in order."""
    if not isinstance(loaded, dict):
        return []
    return [k for k, v in loaded.items() if isinstance(v, dict) and 'ros__parameters' in v]


def params_file_sections(path: Path) -> list[str]:
    """The node sections of the ROS 2 parameter file ``path``, in file order."""
    return [str(k) for k in _sections(_read_yaml(Path(path)))]


def load_params_file(path: Path, node: str, namespace: str = '') -> dict:
    """
    A node's parameters from a YAML file: a flat ``name: value`` mapping, or a ROS 2
    parameter file, of which the sections that apply to ``node`` in ``namespace``
    (:func:`section_matches`) are read by rclpy's parser, later sections overriding earlier
    ones as in ROS 2.

    The names are rclpy's (nested mappings as dotted names); the values are read from the
    YAML by :func:`parameter_value`, because rclpy's parser guesses each type again from
    ``str(value)``, which makes ``[0, 2.5]`` and ``1e7`` strings.

    :raises RunError: unreadable file (missing, binary, not YAML), not a mapping, a section
        that is not one, or a value no ROS parameter can hold.
    """
    path = Path(path)
    loaded = _read_yaml(path)
    if not isinstance(loaded, dict):
        raise RunError(f'params file {path}: expected a mapping of name: value')
    sections = _sections(loaded)
    try:
        if not sections:
            return _flatten(loaded)
        out: dict = {}
        fqn = node_fqn(node, namespace)
        for key in (k for k in sections if section_matches(str(k), fqn)):
            params = loaded[key]['ros__parameters'] or {}
            if not isinstance(params, dict):
                raise RunError(f'{key}: ros__parameters is not a mapping of name: value')
            values = _flatten(params)
            try:
                names = parameter_dict_from_yaml_file(str(path), target_nodes=[key])
            except (RuntimeError, ValueError, TypeError, yaml.YAMLError) as err:
                raise RunError(f'{key}: {one_line_error(err)}') from None
            out.update((name, values[name]) for name in names)
        return out
    except RunError as err:
        raise RunError(f'params file {path}: {err}') from None


# Wall s that ``--rig-processes`` listens for nodes on each rig's domain before any rig starts
# (``--domain-check``): a node already there is usually heard within 0.2 s; with both cores of
# a 2-core host busy, 12 probes of a bench on the domain heard it after 0.14-2.99 s (the rest of
# a DDS announcement or heartbeat period of 3 s), so the default leaves a margin past one.
DOMAIN_CHECK = 5.0


def command_parser(prog: str, description: str, example: str) -> argparse.ArgumentParser:
    """The argument parser of a command-line tool: its name, what it does, one example."""
    return argparse.ArgumentParser(prog=prog, description=description,
                                   epilog=f'example: {example}')


def build_arg_parser() -> argparse.ArgumentParser:
    parser = command_parser(
        'de_run', 'Compose nodes in one process (or one process each), run them in lockstep '
                  '(or in real time) to a sim-time end and record a rosbag2 bag into bags/.',
        'de_run bench constant_command -p bench:block_size=32 -p constant_command:voltage=100.0 '
        '--duration 2 --bag bags/try1.  Exit status: 0 done; 1 the run failed or was refused '
        f'(one line); {EXIT_FALLBACK} a real-time run whose loop fell back to the safe command '
        'or lost blocks (real-time health line; --tolerate-fallbacks: 0); 130 Ctrl-C')
    parser.add_argument('nodes', nargs='+', metavar='NODE',
                        help=f'nodes to run: {", ".join(sorted(NODE_REGISTRY))}')
    parser.add_argument('-p', '--param', action='append', default=[], metavar='NODE:NAME=VALUE',
                        help='a parameter of one node (value read as YAML)')
    parser.add_argument('--params-file', action='append', default=[], metavar='NODE:FILE',
                        help='parameters for one node: a YAML file of name: value, or a ROS 2 '
                             'parameter file (its sections that apply to NODE, matched as ROS '
                             '2 does: full name, /* and /**)')
    parser.add_argument('--duration', type=float, required=True,
                        help='sim time to run, s (in real time: wall time)')
    parser.add_argument('--realtime', action='store_true',
                        help='the bench paces itself to the wall clock (bench lockstep false, '
                             'as -p bench:lockstep=false); the bag is stamped in system time')
    parser.add_argument('--external-bench', action='store_true',
                        help='compose no bench: run against a bench already running in '
                             '--namespace (our bench started by hand, another host, a '
                             "driver); wait for its topics, release it if it is held "
                             '(hold_start), count --duration from where it is (implied when '
                             'no bench node is given and --namespace is)')
    parser.add_argument('--bench-timeout', type=float, default=10.0, metavar='S',
                        help='with an external bench: wall s to wait for its voltage, '
                             'current, truth (and, in lockstep, /clock) publishers (default '
                             '10)')
    parser.add_argument('--scheduling', choices=POLICIES, default='fifo',
                        help='in real time: the scheduling of the run\'s process, its threads '
                             'and children: fifo (SCHED_FIFO priority 10 where permitted, else '
                             'niceness -10), nice, none (default fifo; said in the log)')
    parser.add_argument('--tolerate-fallbacks', action='store_true',
                        help=f'in real time: exit 0 even when the loop fell back to the safe '
                             f'command (watchdog trips, blocks at the safe command) or lost '
                             f'blocks (else exit {EXIT_FALLBACK})')
    parser.add_argument('--bag', type=Path, help='bag directory to write (default: none)')
    parser.add_argument('--storage', choices=['mcap', 'sqlite3'], default='mcap')
    parser.add_argument('--segment-duration', type=float, default=0.0, metavar='S',
                        help='write the bag in segments of S s of sim time: a SIGKILL of the '
                             'recorder loses at most the last one (default 0: one file)')
    parser.add_argument('--topics', nargs='+', help='topics to record (default: the contract)')
    parser.add_argument('--namespace', default='', help='namespace of every node, e.g. /act1')
    parser.add_argument('--separate-processes', action='store_true',
                        help='one process per node instead of one for all')
    parser.add_argument('--rigs', type=rig_count, default=0, metavar='N',
                        help='run N copies of the rig, in namespaces <namespace>/rig1 .. rigN '
                             '(default: one rig in --namespace); in one process and one graph, '
                             'not recorded, unless --rig-processes')
    parser.add_argument('--rig-processes', action='store_true',
                        help='with --rigs: each rig a de_run process of its own on DDS domain '
                             'ROS_DOMAIN_ID + k - 1 for rig k (each checked free, 0 .. 232), '
                             'recording BAG/rigK; one combined progress line; exit 1 if a rig '
                             'failed (the others run to their end, bags complete)')
    parser.add_argument('--domain-check', type=domain_check_seconds, default=None, metavar='S',
                        help='with --rig-processes: wall s to listen for nodes on each rig\'s '
                             'domain before any rig starts (0 < S <= 60, default '
                             f'{DOMAIN_CHECK:g}); longer on a busy host or across hosts')
    return parser


def domain_check_seconds(text: str) -> float:
    """``--domain-check``: wall s in (0, 60] (argparse's ``type``)."""
    try:
        seconds = float(text)
    except ValueError:
        seconds = math.nan
    if not 0.0 < seconds <= 60.0:
        msg = f'expected wall seconds in (0, 60], got {text!r}'
        raise argparse.ArgumentTypeError(msg)
    return seconds


def rig_count(text: str) -> int:
    """``--rigs``: a whole number of rigs >= 1 (argparse's ``type``)."""
    try:
        count = int(text)
    except ValueError:
        count = 0
    if count < 1:
        msg = f'expected a whole number of rigs >= 1, got {text!r}'
        raise argparse.ArgumentTypeError(msg)
    return count


def numbered_rigs(count: int, namespace: str = '') -> tuple[str, ...]:
    """The namespaces of ``count`` rigs: ``<namespace>/rig1`` .. (absolute)."""
    base = namespace.strip('/')
    return tuple(f'/{base}/rig{k}' if base else f'/rig{k}' for k in range(1, count + 1))


def spec_from_args(args: argparse.Namespace) -> RunSpec:
    """The run of the command line: one rig in ``--namespace``, or ``--rigs`` in one graph."""
    if not args.rigs:
        return _rig_spec(args, args.namespace, args.bag)
    if args.bag is not None:
        msg = ('--bag with --rigs needs --rig-processes (a bag per rig process); several rigs '
               'in one process cannot be recorded yet')
        raise RunError(msg)
    specs = rig_specs(args)
    if any(spec.nodes != specs[0].nodes for spec in specs):
        msg = ('the rigs got different parameters (a --params-file section for some rigs): '
               'rigs in one process share theirs; add --rig-processes')
        raise RunError(msg)
    return dataclasses.replace(specs[0], namespace='',
                               rigs=tuple(spec.namespace for spec in specs))


def rig_specs(args: argparse.Namespace) -> tuple[RunSpec, ...]:
    """One run per rig of ``--rigs``: in its namespace, recording ``BAG/rigK``."""
    return tuple(_rig_spec(args, rig, args.bag / rig.rsplit('/', 1)[-1] if args.bag else None)
                 for rig in numbered_rigs(args.rigs, args.namespace))


def _rig_spec(args: argparse.Namespace, namespace: str, bag: Path | None) -> RunSpec:
    """The run of one rig in ``namespace``, its parameter files matched to its node names."""
    params: dict[str, dict] = {name: {} for name in args.nodes}
    for item in args.params_file:
        node, _, path = item.partition(':')
        if node not in params or not path:
            raise RunError(f'--params-file {item!r}: expected NODE:FILE with NODE one of the run')
        sections = params_file_sections(Path(path))
        fqn = node_fqn(node, namespace)
        if sections and not any(section_matches(key, fqn) for key in sections):
            msg = (f'--params-file {item}: no section of it is for {fqn} (it has '
                   f'{", ".join(sections)}; ROS 2 matches the full node name, /* and /**)')
            raise RunError(msg)
        params[node].update(load_params_file(Path(path), node, namespace))
    for item in args.param:
        target, _, value = item.partition('=')
        node, _, name = target.partition(':')
        if node not in params or not name or not value:
            raise RunError(f'-p {item!r}: expected NODE:NAME=VALUE with NODE one of the run')
        try:
            params[node][name] = parse_value(value)
        except RunError as err:
            raise RunError(f'-p {item!r}: {err}') from None
    nodes = tuple(NodeSpec(name, params[name]) for name in args.nodes)
    external = args.external_bench or (
        bool(namespace) and not any(n.executable == 'bench' for n in nodes))
    return RunSpec(nodes=nodes, duration=args.duration, bag=bag, storage=args.storage,
                   segment_duration=args.segment_duration,
                   topics=tuple(args.topics) if args.topics else None,
                   namespace=namespace, separate_processes=args.separate_processes,
                   realtime=args.realtime, external_bench=external,
                   bench_timeout=args.bench_timeout, scheduling=args.scheduling)


def main(argv: list[str] | None = None) -> int:
    # Progress lines ('bench released', a rig's pid, the end) reach a log file or a pipe as
    # they happen, not at exit: Python block-buffers stdout that is not a terminal.
    sys.stdout.reconfigure(line_buffering=True)
    parser = build_arg_parser()
    args = parser.parse_args(argv)
    if args.rig_processes and not args.rigs:
        parser.error('--rig-processes needs --rigs N')
    if args.domain_check is not None and not args.rig_processes:
        parser.error('--domain-check needs --rig-processes')
    if args.rigs and (args.external_bench or 'bench' not in args.nodes):
        parser.error('--rigs composes a bench per rig: give the bench node, without '
                     '--external-bench')
    try:
        if args.rig_processes:
            # (imported here: the module builds on this one)
            from de_bringup.graph.rig_processes import rig_domains
            from de_bringup.graph.rig_processes import run_rig_processes

            specs = rig_specs(args)
            domains = rig_domains(os.environ.get('ROS_DOMAIN_ID', ''), args.rigs)
            return run_rig_processes(specs, domains, domain_check=args.domain_check or
                                     DOMAIN_CHECK, tolerate_fallbacks=args.tolerate_fallbacks)
        spec = spec_from_args(args)
        result = run(spec)
    except RunError as err:
        print(f'de_run: error: {err}', file=sys.stderr)
        return 1
    print(f'de_run: {result.sim_time:g} s sim in {result.wall_time:.2f} s wall '
          f'(real-time factor {factor_text(result.real_time_factor)})'
          + (f'; bag {result.bag}: {sum(result.counts.values())} messages' if result.bag else ''))
    if result.interrupted:
        return 130
    if result.health is not None and result.health.fell_back and not args.tolerate_fallbacks:
        print(f'de_run: the real-time loop fell back: {", ".join(result.health.reasons())} '
              f'(exit {EXIT_FALLBACK}; --tolerate-fallbacks accepts it)', file=sys.stderr)
        return EXIT_FALLBACK
    return 0


if __name__ == '__main__':
    sys.exit(main())
