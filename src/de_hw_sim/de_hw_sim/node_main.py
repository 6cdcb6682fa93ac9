"""
The ``main()`` of a node executable: init, build, spin, shut down, exit code.

A node whose parameters are refused at construction logs why and exits with status 2,
without a traceback; SIGINT and SIGTERM end the spin and exit 0 (ros2/demos talker
behaviour). The signals only set a flag that the spin loop reads: rclpy's own handlers, or a
Python ``KeyboardInterrupt``, can land inside a pybind11 call (``take_message``) and surface as
a ``RuntimeError`` instead of a clean shutdown.

Two copies of this module exist on purpose, ``de_hw_sim.node_main`` and
``de_self_sensing.node_main``: the bench package may import only ``de_interfaces`` (DESIGN.md),
so it cannot share the estimators' copy. ``test/test_node_main_copies.py`` keeps them equal.

Executor: rclpy's ``EventsExecutor`` (``rclpy.experimental``, in this Jazzy build) by default.
The ``SingleThreadedExecutor`` rebuilds its wait set over every entity of every node each time
it runs out of ready work, which was ~65 % of the wall time of a lockstep run; the events
executor dispatches from middleware callbacks instead: the tube closed loop (bench, estimator,
controller, setpoint source and recorder in one process) went from a real-time factor of 12
to 34 on the same machine in the same run. ``DE_EXECUTOR=single`` selects the classic one.

Discovery: unless ``ROS_AUTOMATIC_DISCOVERY_RANGE`` is set, a node process (and the runner)
sets it to ``LOCALHOST`` before ``rclpy.init``, so a node that drives high voltage is not
reachable from the rest of the network by default; one log line at start says which range is
in force. A rig spread over hosts sets ``SUBNET`` (or ``ROS_STATIC_PEERS``) itself.

Bad command lines: an argument rcl cannot parse (``-p x`` without ``:=``, a missing, garbage
or binary ``--params-file``) is reported in one line with exit status 2, as a refused
parameter is; an override for a parameter the node does not declare (rclpy ignores it
silently) is a warning naming the nearest declared name.
"""

from __future__ import annotations

import difflib
import os
import re
import signal
import sys
import tempfile
from typing import Callable

import rclpy
from rclpy.exceptions import NameValidationException
from rclpy.exceptions import ParameterException
from rclpy.executors import ExternalShutdownException
from rclpy.executors import SingleThreadedExecutor
from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy
from rclpy.node import Node
from rclpy.signals import SignalHandlerOptions

DISCOVERY_VARIABLE = 'ROS_AUTOMATIC_DISCOVERY_RANGE'
# rcl's messages end in the C source position of each layer (', at /project/src/x.c:12').
_SOURCE_POSITION = re.compile(r',? at \S+\.c(?:pp)?:\d+')


def default_discovery() -> str:
    """
    Discovery on this host only unless the user chose otherwise; returns the line to log.

    Call before ``rclpy.init``: rcl reads the variable when it initialises a context.
    """
    chosen = os.environ.get(DISCOVERY_VARIABLE)
    peers = os.environ.get('ROS_STATIC_PEERS', '')
    tail = f'; static peers {peers}' if peers else ''
    if chosen:
        return f'DDS discovery range {chosen} ({DISCOVERY_VARIABLE} from the environment{tail})'
    os.environ[DISCOVERY_VARIABLE] = 'LOCALHOST'
    return (f'DDS discovery range LOCALHOST: this host only by default{tail} (set '
            f'{DISCOVERY_VARIABLE}=SUBNET to reach nodes on other hosts)')


def one_line_error(err: BaseException) -> str:
    """The message of an rclpy or rcl error in one line, without rcl's source positions."""
    text = str(err)
    if isinstance(err, NameValidationException):
        # 'Invalid namespace: reason:\n  'name'\n   ^' -> "Invalid namespace 'name': reason"
        head, _, rest = text.partition('\n')
        kind, _, reason = head.rstrip(':').partition(': ')
        name = (rest.strip().splitlines() or [''])[0].strip()
        text = f'{kind} {name}: {reason}'
    text = _SOURCE_POSITION.sub('', text)
    return ' '.join(text.split())


def init_quietly(args: list[str] | None) -> None:
    """
    ``rclpy.init`` without rcl's own log lines when it refuses the command line.

    rcl logs ``Failed to parse global arguments`` (and more) on stderr before it raises; the
    caller says why in one line instead. Whatever rcl writes during a successful init is
    passed on unchanged.

    :raises RCLError: the command line was refused.
    """
    try:
        sys.stderr.flush()
        saved = os.dup(2)
    except (AttributeError, OSError, ValueError):  # no usable stderr: nothing to hold back
        rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
        return
    with tempfile.TemporaryFile() as held:
        os.dup2(held.fileno(), 2)
        try:
            rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
        finally:
            os.dup2(saved, 2)
            os.close(saved)
        held.seek(0)
        text = held.read()
    if text:
        os.write(2, text)


def unknown_parameter_warnings(node: Node) -> list[str]:
    """
    One line per parameter override ``node`` received but did not declare (rclpy ignores
    those silently), with the nearest declared name when one is close.
    """
    overrides = getattr(node, '_parameter_overrides', None) or {}
    declared = list(node.list_parameters([], 0).names)
    lines = []
    for name in sorted(set(overrides) - set(declared)):
        near = difflib.get_close_matches(name, declared, n=1, cutoff=0.6)
        lines.append(f'parameter {name!r} is not declared by {node.get_fully_qualified_name()}'
                     f' and has no effect' + (f': did you mean {near[0]!r}?' if near else ''))
    return lines


def warn_unknown_parameters(node: Node) -> int:
    """Log :func:`unknown_parameter_warnings` as warnings; returns how many."""
    lines = unknown_parameter_warnings(node)
    for line in lines:
        node.get_logger().warning(line)
    return len(lines)


def make_executor(context=None):
    """The executor of every node process and of the runner (see the module docstring)."""
    kind = os.environ.get('DE_EXECUTOR', 'events')
    if kind == 'single':
        return SingleThreadedExecutor(context=context)
    if kind != 'events':
        msg = f'DE_EXECUTOR must be events or single, got {kind!r}'
        raise ValueError(msg)
    from rclpy.experimental import EventsExecutor
    # It calls faulthandler.enable(), which needs a real file descriptor behind sys.stderr;
    # a replaced stderr (an embedding tool, pytest's capsys) has none: use the process's own.
    try:
        sys.stderr.fileno()
    except (AttributeError, OSError, ValueError):
        saved, sys.stderr = sys.stderr, sys.__stderr__
        try:
            return EventsExecutor(context=context)
        finally:
            sys.stderr = saved
    return EventsExecutor(context=context)


class StopSignals:
    """SIGINT and SIGTERM set ``requested`` (and remember which) instead of raising."""

    def __init__(self) -> None:
        self.requested = 0  # the signal number, 0 while none came
        self._previous = {}

    def install(self) -> StopSignals:
        for sig in (signal.SIGINT, signal.SIGTERM):
            self._previous[sig] = signal.signal(sig, self._on_signal)
        return self

    def restore(self) -> None:
        for sig, handler in self._previous.items():
            signal.signal(sig, handler)
        self._previous.clear()

    def _on_signal(self, signum, _frame) -> None:
        self.requested = signum


def run_node(make_node: Callable[[], Node], args: list[str] | None = None) -> int:
    """
    Run one node until SIGINT, SIGTERM or shutdown.

    :param make_node: builds the node (after ``rclpy.init``).
    :param args: command-line arguments, ``sys.argv`` when None.
    :returns: the process exit status.
    """
    discovery = default_discovery()
    try:
        init_quietly(args)
    except _rclpy.RCLError as err:  # an argument rcl cannot parse
        print(f'{sys.argv[0]}: refused to start: {one_line_error(err)}', file=sys.stderr)
        rclpy.try_shutdown()
        return 2
    stop = StopSignals().install()
    node = None
    executor = make_executor()
    try:
        try:
            node = make_node()
        except (ParameterException, ValueError, NameValidationException,
                _rclpy.RCLError) as err:
            print(f'{sys.argv[0]}: refused to start: {one_line_error(err)}', file=sys.stderr)
            return 2
        node.get_logger().info(discovery)
        warn_unknown_parameters(node)
        executor.add_node(node)
        while not stop.requested and rclpy.ok():
            executor.spin_once(timeout_sec=0.1)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        if node is not None:
            executor.remove_node(node)
            node.destroy_node()
        executor.shutdown()
        stop.restore()
        rclpy.try_shutdown()
    return 0
