"""
What ``de_topic``, ``de_param`` and ``de_node`` share.

The hidden CLI node and its ``--ros-args`` (as ``ros2 run`` takes them), discovery waits, ros2cli's
``--qos-*`` flags, message types by name, messages to and from YAML as ``rosidl_runtime_py``
formats them (not in the PyPI wheels). A user error is a :class:`CliError`: one line, exit 1.
"""

from __future__ import annotations

import argparse
import array
import importlib
import os
import sys
import time
from typing import Callable

import rclpy
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy
from rclpy.qos import QoSPresetProfiles
from rclpy.qos import QoSProfile
from rclpy.qos import ReliabilityPolicy
import yaml

from de_node_common.node_main import init_quietly
from de_node_common.node_main import one_line_error

PROFILES = ('system_default', 'sensor_data', 'services_default', 'parameters',
            'parameter_events', 'action_status_default', 'default')
DEFAULT_TRUNCATE = 128  # elements of an array or characters of a string, as ros2 topic echo


class CliError(Exception):
    """Bad input or an absent peer: its text is the one line the user sees."""


def add_ros_args_help(parser: argparse.ArgumentParser) -> None:
    """Say in ``--help`` that ``--ros-args`` (namespace, remaps) follows the command."""
    parser.epilog = ((parser.epilog + '\n\n') if parser.epilog else '') + (
        'ROS arguments follow --ros-args, e.g. --ros-args -r __ns:=/act1 resolves relative '
        'names in /act1; -r voltage:=/act2/voltage remaps a name.')


def add_spin_time(parser: argparse.ArgumentParser, default: float = 4.0) -> None:
    parser.add_argument('--spin-time', type=float, default=default, metavar='S',
                        help=f'longest wait for discovery, s (default {default:g})')


def add_qos_arguments(parser: argparse.ArgumentParser, verb: str, default: str) -> None:
    """ros2cli's QoS flags; :func:`qos_from_args` reads them."""
    parser.add_argument('--qos-profile', choices=PROFILES, default=None,
                        help=f'QoS preset profile to {verb} with (default: {default})')
    parser.add_argument('--qos-depth', type=int, metavar='N', help='queue size (keep last N)')
    parser.add_argument('--qos-history', choices=['system_default', 'keep_last', 'keep_all'])
    parser.add_argument('--qos-reliability', choices=['system_default', 'reliable',
                                                       'best_effort'])
    parser.add_argument('--qos-durability', choices=['system_default', 'transient_local',
                                                      'volatile'])


def qos_from_args(args: argparse.Namespace, default: str,
                  publishers: list | None = None) -> QoSProfile:
    """The flags' profile over ``default``, reliability/durability following ``publishers``."""
    base = QoSPresetProfiles.get_from_short_key(args.qos_profile or default)
    profile = QoSProfile(history=base.history, depth=base.depth, reliability=base.reliability,
                         durability=base.durability)
    if publishers and args.qos_reliability is None and args.qos_profile is None:
        reliable = all(p.qos_profile.reliability == ReliabilityPolicy.RELIABLE
                       for p in publishers)
        profile.reliability = (ReliabilityPolicy.RELIABLE if reliable
                               else ReliabilityPolicy.BEST_EFFORT)
    if publishers and args.qos_durability is None and args.qos_profile is None:
        latched = all(p.qos_profile.durability == DurabilityPolicy.TRANSIENT_LOCAL
                      for p in publishers)
        profile.durability = (DurabilityPolicy.TRANSIENT_LOCAL if latched
                              else DurabilityPolicy.VOLATILE)
    if args.qos_history is not None:
        from rclpy.qos import HistoryPolicy
        profile.history = HistoryPolicy.get_from_short_key(args.qos_history)
    if args.qos_depth is not None:
        profile.depth = args.qos_depth
    if args.qos_reliability is not None:
        profile.reliability = ReliabilityPolicy.get_from_short_key(args.qos_reliability)
    if args.qos_durability is not None:
        profile.durability = DurabilityPolicy.get_from_short_key(args.qos_durability)
    return profile


def split_ros_args(argv: list[str]) -> tuple[list[str], list[str]]:
    """``(the command's own arguments, the ROS arguments from --ros-args on)``."""
    if '--ros-args' in argv:
        at = argv.index('--ros-args')
        return argv[:at], argv[at:]
    return argv, []


def verb_parser(prog: str, description: str):
    """A command's parser and its verbs (``de_topic VERB ...``), one of them required."""
    parser = argparse.ArgumentParser(prog=prog, description=description)
    return parser, parser.add_subparsers(dest='verb', required=True, metavar='VERB')


def add_verb(verbs, name: str, text: str, func: Callable) -> argparse.ArgumentParser:
    """A verb's parser: its help, the ``--ros-args`` note, ``func(node, args)`` to run it."""
    parser = verbs.add_parser(name, help=text)
    add_ros_args_help(parser)
    parser.set_defaults(func=func)
    return parser


def run(prog: str, parser: argparse.ArgumentParser, argv: list[str] | None) -> int:
    """
    Parse ``argv``, start the hidden node ``_PROG_PID``, run the verb's ``func(node, args)``; a
    :class:`CliError` or refused ROS argument is one line and exit 1, Ctrl-C exit 130.
    """
    own, ros_args = split_ros_args(list(sys.argv[1:] if argv is None else argv))
    args = parser.parse_args(own)
    try:
        try:
            init_quietly(['de_cli', *ros_args])
        except Exception as err:  # rcl refuses the ROS arguments
            raise CliError(f'the ROS arguments were refused: {one_line_error(err)}') from None
        node = rclpy.create_node(f'_{prog}_{os.getpid()}', start_parameter_services=False)
        try:
            return args.func(node, args)
        finally:
            node.destroy_node()
    except CliError as err:
        print(f'{prog}: error: {err}', file=sys.stderr)
        return 1
    except (KeyboardInterrupt, ExternalShutdownException):  # Ctrl-C
        return 130
    except BrokenPipeError:  # the reader left (| head): stop quietly
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 0
    finally:
        rclpy.try_shutdown()


def spin_for(node: Node, seconds: float) -> None:
    """Spin ``node`` for ``seconds`` of wall time."""
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        rclpy.spin_once(node, timeout_sec=min(0.05, max(0.0, end - time.monotonic())))


def wait_until(node: Node, seconds: float, done: Callable[[], object]) -> object:
    """Spin until ``done()`` is true or ``seconds`` passed; its last value."""
    end = time.monotonic() + seconds
    value = done()
    while not value and time.monotonic() < end:
        rclpy.spin_once(node, timeout_sec=0.05)
        value = done()
    return value


def settle_graph(node: Node, seconds: float, quiet: float = 1.5, least: float = 2.5,
                 probe: Callable[[], object] | None = None) -> None:
    """
    Spin until the graph (topics and non-hidden nodes, or ``probe()``) has not changed for
    ``quiet`` s and ``least`` s have passed, at most ``seconds``. A node heard of whose
    endpoints have not arrived yet (none known: every rclpy node publishes ``/rosout``) keeps
    the graph unsettled: on a busy host a node's endpoints can follow it by seconds.
    """
    start = time.monotonic()
    end = start + seconds
    last, still_since = None, start
    while time.monotonic() < end:
        now = probe() if probe else _graph(node)
        if now != last or (probe is None and not _endpoints_known(node, now[0])):
            last, still_since = now, time.monotonic()
        elif time.monotonic() - still_since >= quiet and time.monotonic() - start >= least:
            return
        rclpy.spin_once(node, timeout_sec=0.05)


def _graph(node: Node) -> tuple[list, list]:
    """The non-hidden nodes (name, namespace) and the topics with their types."""
    return (sorted(n for n in node.get_node_names_and_namespaces() if not is_hidden(n[0])),
            sorted((n, tuple(t)) for n, t in node.get_topic_names_and_types()))


def _endpoints_known(node: Node, nodes: list) -> bool:
    """True when every node of ``nodes`` (other than ``node``) has a publisher known."""
    me = (node.get_name(), node.get_namespace())
    for name, namespace in nodes:
        if (name, namespace) == me:
            continue
        try:
            if not node.get_publisher_names_and_types_by_node(name, namespace):
                return False
        except Exception:  # noqa: BLE001 - it left between the two calls: nothing to wait for
            continue
    return True


def full_name(namespace: str, name: str) -> str:
    """``/ns/name`` from a namespace (``/`` for the root) and a name."""
    return f'{namespace.rstrip("/")}/{name}'


def is_hidden(name: str) -> bool:
    """A hidden node, topic or service: one part of its name starts with ``_``."""
    return any(part.startswith('_') for part in name.split('/'))


def resolve_node_name(node: Node, name: str) -> str:
    """The fully qualified name of a node argument: relative names in the CLI's namespace."""
    if name.startswith('/'):
        return name.rstrip('/') or '/'
    return full_name(node.get_namespace(), name)


def message_class(type_name: str):
    """The Python class of ``pkg/msg/Type`` (``pkg/Type``, ``pkg.msg.Type``); else CliError."""
    parts = type_name.replace('.', '/').split('/')
    if len(parts) == 2:
        parts = [parts[0], 'msg', parts[1]]
    if len(parts) != 3 or not all(parts):
        raise CliError(f'the passed message type is invalid: {type_name}')
    try:
        return getattr(importlib.import_module(f'{parts[0]}.{parts[1]}'), parts[2])
    except (ImportError, AttributeError):
        raise CliError(f'the message type {type_name!r} is invalid (not installed)') from None


def _is_message(value) -> bool:
    return hasattr(value, 'get_fields_and_field_types')


def to_plain(value, truncate: int | None = DEFAULT_TRUNCATE, no_arr: bool = False,
             no_str: bool = False):
    """
    A message as nested dicts and lists in field order (``message_to_ordereddict``): arrays and
    strings longer than ``truncate`` end in ``'...'``; ``no_arr`` / ``no_str`` print placeholders.
    """
    if _is_message(value):
        return {name: to_plain(getattr(value, name), truncate, no_arr, no_str)
                for name in value.get_fields_and_field_types()}
    if isinstance(value, (list, tuple, array.array, bytes)) or _is_ndarray(value):
        if no_arr:
            kind = _element_type(value)
            return f'<sequence type: {kind}, length: {len(value)}>'
        items = list(value)
        cut = truncate is not None and len(items) > truncate
        items = [to_plain(v, truncate, no_arr, no_str) for v in items[:truncate if cut else None]]
        return items + ['...'] if cut else items
    if isinstance(value, str):
        if no_str:
            return f'<string length: {len(value)}>'
        if truncate is not None and len(value) > truncate:
            return value[:truncate] + '...'
        return value
    if type(value).__module__ == 'numpy':  # a scalar of a fixed-size array
        return value.item()
    return value


def _is_ndarray(value) -> bool:
    return type(value).__name__ == 'ndarray' and type(value).__module__ == 'numpy'


def _element_type(value) -> str:
    if isinstance(value, array.array):
        return {'d': 'double', 'f': 'float', 'b': 'int8', 'B': 'uint8', 'h': 'int16',
                'H': 'uint16', 'i': 'int32', 'I': 'uint32', 'l': 'int64', 'L': 'uint64',
                'q': 'int64', 'Q': 'uint64'}.get(value.typecode, value.typecode)
    if _is_ndarray(value):
        return {'float64': 'double', 'float32': 'float'}.get(str(value.dtype), str(value.dtype))
    if isinstance(value, bytes):
        return 'uint8'
    return type(value[0]).__name__ if len(value) else 'unknown'


def to_yaml(value, flow_style: bool = False) -> str:
    """YAML of :func:`to_plain`'s result, as ros2 topic echo prints it (no line wrapping)."""
    return yaml.dump(value, default_flow_style=flow_style, sort_keys=False, allow_unicode=True,
                     width=float('inf'))


def field_of(message, path: str):
    """``a.b.c`` of a message (ros2 topic echo ``--field``); CliError when one is missing."""
    value = message
    for part in path.split('.'):
        if not hasattr(value, part) or not (_is_message(value) and
                                            part in value.get_fields_and_field_types()):
            raise CliError(f"invalid field value '{path}'")
        value = getattr(value, part)
    return value


def set_fields(message, values: dict, now: Callable[[], object]) -> None:
    """
    Set a message's fields from a dict as ros2 topic pub reads its YAML (``set_message_fields``);
    ``now`` (a Time) and ``auto`` (a Header) stamp with ``now()``.

    :raises CliError: an unknown field or a value the field cannot hold.
    """
    if not isinstance(values, dict):
        raise CliError(f'the message values must be a YAML mapping, got {values!r}')
    fields = message.get_fields_and_field_types()
    for name, value in values.items():
        if name not in fields:
            raise CliError(f"{type(message).__name__} has no field '{name}' "
                           f"(fields: {', '.join(fields)})")
        current = getattr(message, name)
        try:
            setattr(message, name, _field_value(current, fields[name], value, now))
        except (AssertionError, TypeError, ValueError) as err:
            raise CliError(f"the value {value!r} does not fit field '{name}' "
                           f"({fields[name]}): {' '.join(str(err).split())}") from None


def _field_value(current, type_name: str, value, now):
    if _is_message(current):
        if type_name == 'builtin_interfaces/Time' and value == 'now':
            return now()
        if type_name == 'std_msgs/Header' and value == 'auto':
            current.stamp = now()
            return current
        set_fields(current, value, now)
        return current
    if '<' in type_name or '[' in type_name:  # a sequence or an array
        element = type_name.split('<')[1].split('>')[0].split(',')[0] if '<' in type_name \
            else type_name.split('[')[0]
        if not isinstance(value, list):
            raise ValueError('a list is needed')
        if '/' in element:
            cls = message_class(element)
            built = []
            for item in value:
                msg = cls()
                set_fields(msg, item, now)
                built.append(msg)
            return built
        return [_scalar(element, v) for v in value]
    return _scalar(type_name, value)


def _scalar(type_name: str, value):
    if type_name in ('double', 'float'):
        return float(value)
    if type_name == 'boolean':
        if not isinstance(value, bool):
            raise ValueError('true or false is needed')
        return value
    if type_name.startswith('string') or type_name.startswith('wstring'):
        return str(value)
    if isinstance(value, bool) or not isinstance(value, int):
        raise ValueError('an integer is needed')
    return value
