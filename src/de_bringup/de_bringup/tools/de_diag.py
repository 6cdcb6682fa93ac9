"""
``de_diag``: a rig's current state from ``/diagnostics``, one row per node.

Listens for ``--wait`` seconds (every node reports once a second) and prints each node's latest
report: level (OK, WARN, ERROR; STALE when its last report is older than ``--stale`` s), the
message (the last refusal's reason) and its counters. Exit 0 when a node reported, 1 when none
did within the wait.
"""

from __future__ import annotations

import argparse
import sys
import time

from diagnostic_msgs.msg import DiagnosticArray
from diagnostic_msgs.msg import DiagnosticStatus
import rclpy
from rclpy.node import Node

from de_bringup.tools.cli import parse_args
from de_node_common.node_main import init_quietly
from de_node_common.qos import DIAGNOSTICS_QOS
from de_node_common.status import DIAGNOSTICS_TOPIC

PROG = 'de_diag'
LEVELS = {DiagnosticStatus.OK: 'OK', DiagnosticStatus.WARN: 'WARN',
          DiagnosticStatus.ERROR: 'ERROR', DiagnosticStatus.STALE: 'STALE'}


def table(reports: dict[str, tuple[float, DiagnosticStatus]], now: float,
          stale: float) -> str:
    """The rows: name, level, message, counters (``key=value``), by name."""
    rows = [('node', 'level', 'message', 'counters')]
    for name in sorted(reports):
        heard, status = reports[name]
        level = 'STALE' if now - heard > stale else LEVELS.get(status.level, repr(status.level))
        counters = ' '.join(f'{v.key}={v.value}' for v in status.values)
        rows.append((name, level, status.message, counters))
    widths = [max(len(r[i]) for r in rows) for i in range(3)]
    return '\n'.join(f'{r[0]:<{widths[0]}}  {r[1]:<{widths[1]}}  {r[2]:<{widths[2]}}  {r[3]}'
                     .rstrip() for r in rows)


def build_arg_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog=PROG, description=__doc__.strip().splitlines()[0],
                                     epilog=' '.join(__doc__.strip().splitlines()[2:]))
    parser.add_argument('--namespace', default='', help='only the nodes of this rig')
    parser.add_argument('--wait', type=float, default=2.5, metavar='S',
                        help='s to listen (default 2.5; the nodes report every second)')
    parser.add_argument('--stale', type=float, default=3.0, metavar='S',
                        help='a report older than this is STALE, s (default 3)')
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_arg_parser()
    args = parse_args(parser, argv)
    if not 0.0 < args.wait <= 3600.0:
        parser.error(f'--wait {args.wait:g}: must be in (0, 3600] s')
    prefix = ('/' + args.namespace.strip('/') + '/') if args.namespace.strip('/') else '/'
    init_quietly([PROG])
    node = Node('de_diag')
    reports: dict[str, tuple[float, DiagnosticStatus]] = {}

    def on_array(array: DiagnosticArray) -> None:
        for status in array.status:
            if status.name.startswith(prefix):
                reports[status.name] = (time.monotonic(), status)

    node.create_subscription(DiagnosticArray, DIAGNOSTICS_TOPIC, on_array, DIAGNOSTICS_QOS)
    deadline = time.monotonic() + args.wait
    try:
        while time.monotonic() < deadline:
            rclpy.spin_once(node, timeout_sec=0.05)
    except KeyboardInterrupt:
        return 130
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
    if not reports:
        print(f'{PROG}: no node under {prefix} reported on {DIAGNOSTICS_TOPIC} within '
              f'{args.wait:g} s', file=sys.stderr)
        return 1
    print(table(reports, time.monotonic(), args.stale))
    return 0


if __name__ == '__main__':
    sys.exit(main())
