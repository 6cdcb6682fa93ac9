"""
``de_node list|info``: ros2 node's verbs, flags and output on rclpy.

Hidden nodes (a name part starting with ``_``, as these tools' own) are left out unless
``--all`` / ``--include-hidden``.
"""

from __future__ import annotations

import argparse
import sys

from rclpy.node import Node

from de_bringup.roscli.common import add_spin_time
from de_bringup.roscli.common import add_verb
from de_bringup.roscli.common import CliError
from de_bringup.roscli.common import full_name
from de_bringup.roscli.common import is_hidden
from de_bringup.roscli.common import resolve_node_name
from de_bringup.roscli.common import run
from de_bringup.roscli.common import settle_graph
from de_bringup.roscli.common import verb_parser
from de_bringup.roscli.common import wait_until

PROG = 'de_node'


def node_names(node: Node, include_hidden: bool = False) -> list[str]:
    """The fully qualified names of the nodes in the graph, sorted."""
    names = sorted({full_name(ns, n) for n, ns in node.get_node_names_and_namespaces()})
    return [n for n in names if include_hidden or not is_hidden(n)]


def cmd_list(node: Node, args) -> int:
    settle_graph(node, args.spin_time)
    names = node_names(node, args.all)
    for line in [str(len(names))] if args.count_nodes else names:
        print(line)
    return 0


def _section(title: str, entries, include_hidden: bool) -> None:
    print(f'  {title}:')
    for name, types in sorted(entries):
        if include_hidden or not is_hidden(name):
            print(f'    {name}: {", ".join(types)}')


def cmd_info(node: Node, args) -> int:
    full = resolve_node_name(node, args.node_name)
    if not wait_until(node, args.spin_time, lambda: full in node_names(node, True)):
        raise CliError(f'node {full} not found (waited {args.spin_time:g} s)')
    namespace, _, base = full.rpartition('/')
    namespace = namespace or '/'
    # its endpoints come after the node itself: at least /rosout, then the graph settles
    wait_until(node, args.spin_time,
               lambda: node.get_publisher_names_and_types_by_node(base, namespace))
    settle_graph(node, args.spin_time, probe=lambda: (
        node.get_subscriber_names_and_types_by_node(base, namespace),
        node.get_publisher_names_and_types_by_node(base, namespace),
        node.get_service_names_and_types_by_node(base, namespace)))
    print(full)
    _section('Subscribers', node.get_subscriber_names_and_types_by_node(base, namespace),
             args.include_hidden)
    _section('Publishers', node.get_publisher_names_and_types_by_node(base, namespace),
             args.include_hidden)
    _section('Service Servers', node.get_service_names_and_types_by_node(base, namespace),
             args.include_hidden)
    _section('Service Clients', node.get_client_names_and_types_by_node(base, namespace),
             args.include_hidden)
    print('  Action Servers:')
    print('  Action Clients:')
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser, verbs = verb_parser(
        PROG, "A running rig's nodes, as ros2 node lists and describes them.")
    p = add_verb(verbs, 'list', 'the nodes of the graph', cmd_list)
    p.add_argument('-a', '--all', action='store_true', help='hidden nodes too')
    p.add_argument('-c', '--count-nodes', action='store_true', help='only their number')
    add_spin_time(p)
    p = add_verb(verbs, 'info', "a node's subscribers, publishers and services", cmd_info)
    p.add_argument('node_name', help='the node (relative: in the --ros-args namespace)')
    p.add_argument('--include-hidden', action='store_true', help='hidden topics and services')
    add_spin_time(p)
    return parser


def main(argv: list[str] | None = None) -> int:
    return run(PROG, build_parser(), argv)


if __name__ == '__main__':
    sys.exit(main())
