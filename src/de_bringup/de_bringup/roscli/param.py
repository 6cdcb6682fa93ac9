"""
``de_param list|get|set|describe|dump|load``: ros2 param's verbs, flags and output on rclpy.

Through the node's parameter services (:class:`rclpy.parameter_client.AsyncParameterClient`);
``dump`` writes and ``load`` reads the ``--params-file`` format (``/**`` included). A missing or
silent node (``--timeout``) or a refused value is one line, exit 1.
"""

from __future__ import annotations

import argparse
from pathlib import Path
import re
import sys

from rcl_interfaces.msg import ParameterType
from rclpy.node import Node
from rclpy.parameter import get_parameter_value
from rclpy.parameter import Parameter
from rclpy.parameter import parameter_value_to_python
from rclpy.parameter_client import AsyncParameterClient
import yaml

from de_bringup.roscli.common import add_spin_time
from de_bringup.roscli.common import add_verb
from de_bringup.roscli.common import CliError
from de_bringup.roscli.common import resolve_node_name
from de_bringup.roscli.common import run
from de_bringup.roscli.common import settle_graph
from de_bringup.roscli.common import verb_parser
from de_bringup.roscli.common import wait_until
from de_bringup.roscli.node import node_names

PROG = 'de_param'
NUMBER = re.compile(r'[-+]?(\d+\.?\d*|\.\d+)[eE][-+]?\d+')
TYPE_NAMES = {ParameterType.PARAMETER_NOT_SET: 'not set',
              ParameterType.PARAMETER_BOOL: 'boolean',
              ParameterType.PARAMETER_INTEGER: 'integer',
              ParameterType.PARAMETER_DOUBLE: 'double',
              ParameterType.PARAMETER_STRING: 'string',
              ParameterType.PARAMETER_BYTE_ARRAY: 'byte array',
              ParameterType.PARAMETER_BOOL_ARRAY: 'boolean array',
              ParameterType.PARAMETER_INTEGER_ARRAY: 'integer array',
              ParameterType.PARAMETER_DOUBLE_ARRAY: 'double array',
              ParameterType.PARAMETER_STRING_ARRAY: 'string array'}
# ros2 param get's label and the ParameterValue field of each type
GET_LABELS = {ParameterType.PARAMETER_BOOL: ('Boolean value is:', 'bool_value'),
              ParameterType.PARAMETER_INTEGER: ('Integer value is:', 'integer_value'),
              ParameterType.PARAMETER_DOUBLE: ('Double value is:', 'double_value'),
              ParameterType.PARAMETER_STRING: ('String value is:', 'string_value'),
              ParameterType.PARAMETER_BYTE_ARRAY: ('Byte values are:', 'byte_array_value'),
              ParameterType.PARAMETER_BOOL_ARRAY: ('Boolean values are:', 'bool_array_value'),
              ParameterType.PARAMETER_INTEGER_ARRAY: ('Integer values are:',
                                                      'integer_array_value'),
              ParameterType.PARAMETER_DOUBLE_ARRAY: ('Double values are:', 'double_array_value'),
              ParameterType.PARAMETER_STRING_ARRAY: ('String values are:', 'string_array_value')}


def client_of(node: Node, name: str, timeout: float) -> tuple[str, AsyncParameterClient]:
    """The parameter client of node ``name`` once its services are up (else CliError)."""
    full = resolve_node_name(node, name)
    client = AsyncParameterClient(node, full)
    if not wait_until(node, timeout, client.services_are_ready):
        if full not in node_names(node, True):
            raise CliError(f'node {full} not found (waited {timeout:g} s)')
        raise CliError(f'node {full} offers no parameter services within {timeout:g} s')
    return full, client


def call(node: Node, full: str, future, timeout: float):
    """The response of a service call, or CliError when none comes within ``timeout`` s."""
    if not wait_until(node, timeout, future.done):
        raise CliError(f'node {full} does not answer within {timeout:g} s')
    if future.exception() is not None:
        raise CliError(f'node {full}: {future.exception()}')
    return future.result()


def list_names(node: Node, full: str, client, args) -> list[str]:
    prefixes = args.param_prefixes if getattr(args, 'param_prefixes', None) else None
    names = sorted(call(node, full, client.list_parameters(prefixes=prefixes),
                        args.timeout).result.names)
    pattern = getattr(args, 'filter', None)
    return [n for n in names if pattern is None or re.search(pattern, n)]


def cmd_list(node: Node, args) -> int:
    if args.node_name:
        targets = [args.node_name]
    else:
        settle_graph(node, args.spin_time)
        targets = node_names(node)
    for target in targets:
        full, client = client_of(node, target, args.timeout)
        names = list_names(node, full, client, args)
        kinds = {}
        if args.param_type and names:
            response = call(node, full, client.get_parameter_types(names), args.timeout)
            kinds = dict(zip(names, response.types))
        if not args.node_name:
            print(f'{full}:')
        for name in names:
            suffix = f' (type: {TYPE_NAMES.get(kinds[name], kinds[name])})' if kinds else ''
            print(f'  {name}{suffix}')
    return 0


def get_values(node: Node, full: str, client, names: list[str], timeout: float) -> list:
    return list(call(node, full, client.get_parameters(names), timeout).values)


def cmd_get(node: Node, args) -> int:
    full, client = client_of(node, args.node_name, args.timeout)
    for name in args.parameter_names:
        [value] = get_values(node, full, client, [name], args.timeout)
        if value.type == ParameterType.PARAMETER_NOT_SET:
            raise CliError(f'parameter {name} not set on {full}')
        label, field = GET_LABELS[value.type]
        shown = getattr(value, field)
        if len(args.parameter_names) > 1:
            print(f'{name}:')
        print(str(shown) if args.hide_type else f'{label} {shown}')
    return 0


def parameter_value(text: str):
    """The ``ParameterValue`` of a YAML value (as ros2 param set; ``2.5e6`` is a double)."""
    value = get_parameter_value(text)
    if value.type == ParameterType.PARAMETER_STRING and NUMBER.fullmatch(text.strip()):
        return get_parameter_value(repr(float(text)))
    return value


def set_one(node: Node, full: str, client, parameter, timeout: float) -> str | None:
    """Set one ``rcl_interfaces/Parameter``: None when set, else the node's reason."""
    [result] = call(node, full, client.set_parameters([parameter]), timeout).results
    return None if result.successful else (result.reason or 'refused')


def cmd_set(node: Node, args) -> int:
    full, client = client_of(node, args.node_name, args.timeout)
    pairs = args.pairs
    if len(pairs) % 2:
        raise CliError('give NAME VALUE pairs')
    failed = False
    for name, text in zip(pairs[::2], pairs[1::2]):
        message = Parameter(name).to_parameter_msg()
        message.value = parameter_value(text)
        reason = set_one(node, full, client, message, args.timeout)
        if reason is None:
            print('Set parameter successful' if len(pairs) == 2
                  else f'Set parameter {name} successful')
        else:
            failed = True
            print(f'Setting parameter failed: {reason}' if len(pairs) == 2
                  else f'Setting parameter {name} failed: {reason}', file=sys.stderr)
    return 1 if failed else 0


def cmd_describe(node: Node, args) -> int:
    full, client = client_of(node, args.node_name, args.timeout)
    response = call(node, full, client.describe_parameters(args.parameter_names), args.timeout)
    if len(response.descriptors) != len(args.parameter_names):
        raise CliError(f'node {full} did not describe {" ".join(args.parameter_names)}')
    for d in response.descriptors:
        print(f'Parameter name: {d.name}')
        print(f'  Type: {TYPE_NAMES.get(d.type, d.type)}')
        if d.description:
            print(f'  Description: {d.description}')
        if d.additional_constraints or d.read_only or d.integer_range or d.floating_point_range:
            print('  Constraints:')
            if d.read_only:
                print('    Read only: true')
            if d.dynamic_typing:
                print('    Dynamic typing: true')
            for r in list(d.integer_range) + list(d.floating_point_range):
                print(f'    Min value: {r.from_value}')
                print(f'    Max value: {r.to_value}')
                if r.step:
                    print(f'    Step: {r.step}')
            if d.additional_constraints:
                print(f'    {d.additional_constraints}')
    return 0


def nested(flat: dict) -> dict:
    """Dotted names as nested mappings (``a.b: 1`` -> ``a: {b: 1}``), as ros2 param dump."""
    tree: dict = {}
    for name, value in flat.items():
        *parents, leaf = name.split('.')
        level = tree
        for part in parents:
            level = level.setdefault(part, {})
        level[leaf] = value
    return tree


def flat(tree: dict, prefix: str = '') -> dict:
    """The inverse of :func:`nested`."""
    out = {}
    for key, value in tree.items():
        name = f'{prefix}.{key}' if prefix else str(key)
        if isinstance(value, dict):
            out.update(flat(value, name))
        else:
            out[name] = value
    return out


def cmd_dump(node: Node, args) -> int:
    full, client = client_of(node, args.node_name, args.timeout)
    names = list_names(node, full, client, args)
    values = get_values(node, full, client, names, args.timeout) if names else []
    parameters = {n: parameter_value_to_python(v) for n, v in zip(names, values)
                  if v.type != ParameterType.PARAMETER_NOT_SET}
    text = yaml.dump({full: {'ros__parameters': nested(parameters)}}, default_flow_style=False,
                     sort_keys=False, width=float('inf'))
    if args.output is None:
        sys.stdout.write(text)
    else:
        args.output.write_text(text)
        print(f'Saving to:  {args.output}')
    return 0


def file_parameters(path: Path, full: str, use_wildcard: bool) -> dict:
    """The parameters of ``full`` in a params file: ``/**`` first (with the wildcard), then
    the node's own entry (``/ns/node`` or ``ns/node``) over it."""
    try:
        content = yaml.safe_load(path.read_text())
    except (OSError, yaml.YAMLError) as err:
        raise CliError(f'cannot read the parameter file {path}: {" ".join(str(err).split())}')
    if not isinstance(content, dict):
        raise CliError(f'{path} is not a ROS parameter file (no /node: ros__parameters:)')
    keys = (['/**'] if use_wildcard else []) + [full, full.lstrip('/')]
    found = [k for k in keys if k in content]
    if not found:
        raise CliError(f'{path} holds no parameters for {full} (it has: '
                       f'{", ".join(map(str, content))})')
    out = {}
    for key in found:
        entry = content[key]
        if not isinstance(entry, dict) or 'ros__parameters' not in entry:
            raise CliError(f'{path}: {key} has no ros__parameters')
        out.update(flat(entry['ros__parameters'] or {}))
    return out


def cmd_load(node: Node, args) -> int:
    full, client = client_of(node, args.node_name, args.timeout)
    parameters = file_parameters(args.parameter_file, full, not args.no_use_wildcard)
    failed = 0
    for name, value in parameters.items():
        try:
            message = Parameter(name, value=value).to_parameter_msg()
        except (TypeError, ValueError) as err:
            raise CliError(f'{args.parameter_file}: {name}: {err}') from None
        reason = set_one(node, full, client, message, args.timeout)
        if reason is None:
            print(f'Set parameter {name} successful')
        else:
            failed += 1
            print(f'Set parameter {name} failed: {reason}')
    if failed:
        print(f'{PROG}: error: {failed} of {len(parameters)} parameter(s) refused by {full}',
              file=sys.stderr)
    return 1 if failed else 0


def build_parser() -> argparse.ArgumentParser:
    parser, verbs = verb_parser(
        PROG, "A running node's parameters, as ros2 param reads and sets them.")

    def verb(name, text, func, node_optional=False):
        p = add_verb(verbs, name, text, func)
        p.add_argument('node_name', nargs='?' if node_optional else None,
                       help='the node (relative: in the --ros-args namespace)')
        p.add_argument('--timeout', type=float, default=5.0, metavar='S',
                       help='longest wait for the node and each answer, s (default 5)')
        return p

    p = verb('list', 'the names of the parameters (of every node without NODE)', cmd_list,
             node_optional=True)
    p.add_argument('--param-prefixes', nargs='+', default=[], metavar='PREFIX')
    p.add_argument('--param-type', action='store_true', help='each with its type')
    p.add_argument('--filter', metavar='REGEX', help='only the names matching REGEX')
    add_spin_time(p)

    p = verb('get', 'the value of parameters', cmd_get)
    p.add_argument('parameter_names', nargs='+', metavar='parameter_name')
    p.add_argument('--hide-type', action='store_true', help='print the value only')

    p = verb('set', 'set parameters (NAME VALUE ..., values as YAML)', cmd_set)
    p.add_argument('pairs', nargs='+', metavar='NAME VALUE')

    p = verb('describe', 'the type, description and constraints of parameters', cmd_describe)
    p.add_argument('parameter_names', nargs='+', metavar='parameter_name')

    p = verb('dump', 'the parameters as a --params-file YAML', cmd_dump)
    p.add_argument('-o', '--output', type=Path, metavar='FILE',
                   help='write it to FILE (default: stdout)')

    p = verb('load', 'set the parameters of a --params-file YAML', cmd_load)
    p.add_argument('parameter_file', type=Path)
    p.add_argument('--no-use-wildcard', action='store_true',
                   help='ignore the /** entry of the file')
    return parser


def main(argv: list[str] | None = None) -> int:
    return run(PROG, build_parser(), argv)


if __name__ == '__main__':
    sys.exit(main())
