"""
What a run is (:class:`RunSpec`: its nodes, duration, bag, rigs, pacing) and what it did (:class:`RunResult`).

A run has exactly one ``bench`` node, or none with an external bench; every node of an
executable has that executable's name, so each is given once. Several rigs (``rigs``) each run
every node in their namespace with ``/clock`` remapped to ``<rig>/clock`` (docs/RUNNING.md).
"""

from __future__ import annotations

import dataclasses
import importlib
import math
from pathlib import Path

from rclpy.exceptions import NameValidationException
from rclpy.validate_topic_name import validate_topic_name

from de_bringup.graph.health import RealtimeHealth
from de_bringup.tools.cli import namespace_problem
from de_node_common.node_main import one_line_error
from de_node_common.topics import CLOCK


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
    """One node of a run: ``executable`` (a key of ``NODE_REGISTRY``) and its parameter overrides."""

    executable: str
    parameters: dict = dataclasses.field(default_factory=dict)

    def __post_init__(self) -> None:
        if self.executable not in NODE_REGISTRY:
            msg = f'unknown node {self.executable!r} (known: {", ".join(sorted(NODE_REGISTRY))})'
            raise RunError(msg)
        for name, value in self.parameters.items():
            if not isinstance(name, str) or not name:
                raise RunError(f'{self.executable}: parameter name {name!r} is not a name')
            problem = value_problem(value)
            if problem:
                raise RunError(f'{self.executable}: parameter {name}: {problem}')


@dataclasses.dataclass(frozen=True)
class RunSpec:
    """
    What to run.

    :param nodes: the nodes; exactly one ``bench`` (none with ``external_bench``, which names one
        running in ``namespace``, its topics waited for ``bench_timeout`` wall s).
    :param duration: sim time to run, s (> 0).
    :param bag: bag directory (None: no recording), ``storage`` mcap or sqlite3,
        ``segment_duration`` s of sim time per segment (the most a SIGKILL loses; 0: one file);
        ``topics``: None for the contract's.
    :param rigs: namespaces of rigs that each run all of ``nodes``, ``/clock`` remapped to
        ``<rig>/clock`` (empty: one rig in ``namespace``).
    :param stall_timeout: wall s without sim-time progress before the run fails.
    :param realtime: the bench paces itself to the wall clock; ``scheduling``: ``fifo``, ``nice``,
        ``none``.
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
        # name in one namespace, e.g. two controllers answering each block.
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
            check_namespace(ns)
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


def node_class(executable: str) -> type:
    """The ``Node`` subclass of a ``NODE_REGISTRY`` executable (imported on first use)."""
    module, cls = NODE_REGISTRY[executable][1].split(':')
    return getattr(importlib.import_module(module), cls)


# The nodes that publish ``command``. The runner names the one it composed as the bench's
# ``commander``: else a command publisher already on the domain, heard first, would become
# the commander and every command of the composed controller be ignored.
COMMANDING = frozenset({'pi_controller', 'smc_controller', 'constant_command'})
# The nodes that publish ``strain``, and those that take it from one claimed publisher: the
# runner names the composed estimator as the controller's ``estimator``.
ESTIMATORS = frozenset({'fft_estimator', 'ekf_estimator'})
ESTIMATING = frozenset({'pi_controller', 'smc_controller'})


def check_namespace(namespace: str) -> None:
    problem = namespace_problem(namespace)
    if problem:
        raise RunError(f'namespace: {problem}')


def value_problem(value) -> str:
    """Why ``value`` cannot be a ROS parameter value ('' if it can)."""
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


def check_bag_path(bag: Path) -> None:
    """Refuse a bag path that cannot be created (made and removed) before any node starts."""
    bag = Path(bag)
    if bag.exists() or bag.is_symlink():
        raise RunError(f'bag {bag} exists already: choose another bag name or remove it')
    try:
        bag.parent.mkdir(parents=True, exist_ok=True)
        bag.mkdir()
        bag.rmdir()
    except OSError as err:
        raise RunError(f'bag {bag}: cannot create the bag ({err.strerror or err})') from None

