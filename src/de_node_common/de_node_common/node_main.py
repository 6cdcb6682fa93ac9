"""
The ``main()`` of a node executable: init, build, spin, shut down, exit code.

Exit status: 2 for a refused command line or parameter (one line, no traceback); 0 on SIGINT,
SIGTERM or the node's ``exit_requested`` turning true. Signals only set a flag the spin reads.
Executor: rclpy's ``EventsExecutor`` by default, ``DE_EXECUTOR=single`` for the classic one.
Discovery: ``ROS_AUTOMATIC_DISCOVERY_RANGE`` defaults to ``LOCALHOST`` unless set.
``--help``: the node is built with its defaults in a private context, never spun, and its
declared parameters are printed (:func:`parameter_help`). On a signal or an unhandled error a
node with ``command_safe_output`` (the controllers) commands 0 V before it is destroyed
(:mod:`de_node_common.safe_output`). Rationale: docs/RUNNING.md, "Node processes".
"""

from __future__ import annotations

import difflib
import os
import re
import signal
import sys
import tempfile
import textwrap
from typing import Callable

import rclpy
from rclpy.context import Context
from rclpy.exceptions import NameValidationException
from rclpy.exceptions import ParameterException
from rclpy.executors import ExternalShutdownException
from rclpy.executors import SingleThreadedExecutor
from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.signals import SignalHandlerOptions
from rclpy.utilities import remove_ros_args

from de_node_common.safe_output import SAFE_OUTPUT_METHOD

DISCOVERY_VARIABLE = 'ROS_AUTOMATIC_DISCOVERY_RANGE'
# rcl's messages end in the C source position of each layer (', at /project/src/x.c:12').
_SOURCE_POSITION = re.compile(r',? at \S+\.c(?:pp)?:\d+')
HELP_FLAGS = ('-h', '--help')
HELP_WIDTH = 99
# Parameters rclpy declares on every node, with no description of their own.
ROS_PARAMETERS = {
    'use_sim_time': 'ROS 2: the node clock follows /clock (sim time) instead of the system '
                    'clock',
    'start_type_description_service': "ROS 2: offer the node's type description service",
}


def default_discovery() -> str:
    """Discovery on this host unless chosen otherwise (before ``rclpy.init``); the line to log."""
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


def init_quietly(args: list[str] | None, context: Context | None = None) -> None:
    """``rclpy.init`` without rcl's log lines when it refuses the command line (RCLError)."""
    try:
        sys.stderr.flush()
        saved = os.dup(2)
    except (AttributeError, OSError, ValueError):  # no usable stderr: nothing to hold back
        rclpy.init(args=args, context=context, signal_handler_options=SignalHandlerOptions.NO)
        return
    with tempfile.TemporaryFile() as held:
        os.dup2(held.fileno(), 2)
        try:
            rclpy.init(args=args, context=context,
                       signal_handler_options=SignalHandlerOptions.NO)
        finally:
            os.dup2(saved, 2)
            os.close(saved)
        held.seek(0)
        text = held.read()
    if text:
        os.write(2, text)


def unknown_parameter_warnings(node: Node) -> list[str]:
    """One line per override ``node`` got but does not declare, naming the nearest name."""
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


def wants_help(args: list[str] | None) -> bool:
    """True when ``-h`` or ``--help`` is among the arguments that are not ROS arguments."""
    argv = list(sys.argv if args is None else args)
    try:
        plain = remove_ros_args(argv)
    except _rclpy.RCLError:  # the ROS part does not parse: the arguments before it count
        plain = argv[:argv.index('--ros-args')] if '--ros-args' in argv else argv
    return any(arg in HELP_FLAGS for arg in plain[1:])


def value_text(value) -> str:
    """A parameter value as it is written after ``-p NAME:=``."""
    if isinstance(value, bool):
        return 'true' if value else 'false'
    if isinstance(value, str):
        return repr(value)
    if isinstance(value, (bytes, bytearray)) or not hasattr(value, '__iter__'):
        return repr(value)
    return '[' + ', '.join(value_text(v) for v in value) + ']'


def range_text(descriptor) -> str:
    """``range A .. B`` (``, step S``) of a descriptor, or ``''``."""
    for ranges, show in ((descriptor.floating_point_range, lambda x: f'{x:g}'),
                         (descriptor.integer_range, str)):
        if ranges:
            r = ranges[0]
            step = f', step {show(r.step)}' if r.step and r.step != 1 else ''
            return f'range {show(r.from_value)} .. {show(r.to_value)}{step}'
    return ''


def parameter_help(node: Node, program: str) -> str:
    """The ``--help`` text of a built node: usage, its class summary, its parameters."""
    usage = (f'usage: {program} [-h] [--ros-args [-p NAME:=VALUE]... [--params-file FILE] '
             '[-r FROM:=TO]...]')
    lines = textwrap.wrap(usage, HELP_WIDTH, subsequent_indent=' ' * (len(program) + 8),
                          break_on_hyphens=False)
    doc = (type(node).__doc__ or '').strip().split('\n\n')[0]
    if doc:
        lines += [''] + textwrap.wrap(' '.join(doc.split()), HELP_WIDTH)
    lines += [''] + textwrap.wrap(
        f'Parameters of node {node.get_name()}, with the defaults it starts with when given '
        'none (set them with --ros-args -p NAME:=VALUE or --params-file FILE; those not '
        'read-only also while it runs, with ros2 param set):', HELP_WIDTH,
        break_on_hyphens=False)
    names = list(node.list_parameters([], 0).names)
    names.sort(key=lambda name: name in ROS_PARAMETERS)  # the node's own first
    for name, param, descriptor in zip(names, node.get_parameters(names),
                                       node.describe_parameters(names)):
        kind = Parameter.Type(descriptor.type or param.type_.value).name.lower()
        facts = [kind.replace('_', ' '), f'default {value_text(param.value)}']
        facts += [text for text in (range_text(descriptor),) if text]
        if descriptor.read_only:
            facts.append('read-only')
        if descriptor.additional_constraints:
            facts.append(descriptor.additional_constraints)
        lines.append(f'  {name} ({", ".join(facts)})')
        about = descriptor.description or ROS_PARAMETERS.get(name, '(no description)')
        lines += textwrap.wrap(about, HELP_WIDTH, initial_indent=' ' * 6,
                               subsequent_indent=' ' * 6, break_on_hyphens=False)
    return '\n'.join(lines) + '\n'


def print_help(make_node: Callable[..., Node], program: str) -> int:
    """
    Build the node with its defaults in a private context and print :func:`parameter_help`.

    Nothing runs; files it creates land in a removed temporary directory; its log lines are held
    back. :returns: the exit status (2 when the node cannot be built).
    """
    context = Context()
    init_quietly([program], context=context)
    here = os.getcwd()
    try:
        with tempfile.TemporaryDirectory(prefix='de_help_') as scratch, \
                tempfile.TemporaryFile() as held:
            os.chdir(scratch)
            sys.stderr.flush()
            saved = os.dup(2)
            os.dup2(held.fileno(), 2)
            node = None
            try:
                node = make_node(context=context, enable_rosout=False,
                                 start_parameter_services=False)
                text = parameter_help(node, program)
            except (ParameterException, ValueError, NameValidationException,
                    _rclpy.RCLError) as err:
                text = None
                problem = one_line_error(err)
            finally:
                if node is not None:
                    node.destroy_node()
                os.dup2(saved, 2)
                os.close(saved)
                os.chdir(here)
    finally:
        rclpy.try_shutdown(context=context)
    if text is None:
        print(f'{program}: cannot describe its parameters: {problem}', file=sys.stderr)
        return 2
    sys.stdout.write(text)
    sys.stdout.flush()
    return 0


def make_executor(context=None):
    """The executor of every node process and of the runner (``DE_EXECUTOR``: events, single)."""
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


def command_safe_output(node: Node, reason: str) -> bool | None:
    """
    Call the node's ``command_safe_output(reason)`` if it has one, while its context is valid.

    :returns: its answer (acknowledged or not), None for a node without one or a context
        already shut down.
    """
    method = getattr(node, SAFE_OUTPUT_METHOD, None)
    if method is None or not node.context.ok():
        return None
    return method(reason)


def run_node(make_node: Callable[[], Node], args: list[str] | None = None) -> int:
    """
    Run one node until SIGINT, SIGTERM, shutdown or ``exit_requested``; returns the exit status.

    :param make_node: builds the node (after ``rclpy.init``); ``--help`` calls it with
        ``context=``, ``enable_rosout=`` and ``start_parameter_services=`` keywords.
    :param args: command-line arguments, ``sys.argv`` when None.
    """
    discovery = default_discovery()
    if wants_help(args):
        return print_help(make_node, os.path.basename((sys.argv if args is None else args)[0]))
    try:
        init_quietly(args)
    except _rclpy.RCLError as err:  # an argument rcl cannot parse
        print(f'{sys.argv[0]}: refused to start: {one_line_error(err)}', file=sys.stderr)
        rclpy.try_shutdown()
        return 2
    stop = StopSignals().install()
    node = None
    failure = None  # what ended the spin other than a signal or the node itself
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
            if getattr(node, 'exit_requested', False):
                break
    except KeyboardInterrupt:
        stop.requested = stop.requested or signal.SIGINT
    except ExternalShutdownException:
        pass
    except Exception as err:  # re-raised below: a traceback, but not with the output held
        failure = f'an unhandled {type(err).__name__}'
        raise
    finally:
        if node is not None:
            if stop.requested or failure:
                command_safe_output(
                    node, signal.Signals(stop.requested).name if stop.requested else failure)
            executor.remove_node(node)
            node.destroy_node()
        executor.shutdown()
        stop.restore()
        rclpy.try_shutdown()
    return 0
