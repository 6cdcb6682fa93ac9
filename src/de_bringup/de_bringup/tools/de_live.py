"""
``de_live``: serve a running rig to the Foxglove app, live (Foxglove WebSocket protocol).

Every topic under ``--namespace`` with its ``ros2msg`` schema, and each ``SampleBlock`` topic
also per sample (``voltage/samples``: the terminal voltage as one line in a Plot panel). Open
the app, "Open connection", "Foxglove WebSocket", the URL this prints; ``--layout FILE``
writes a layout of the rig's signals to import there (Layouts, Import from file).
"""

from __future__ import annotations

import argparse
from importlib import resources
from pathlib import Path
import signal
import sys

import rclpy

from de_bringup.live.bridge import LiveViewNode
from de_bringup.tools.cli import parse_args
from de_node_common.node_main import init_quietly
from de_node_common.node_main import make_executor

PROG = 'de_live'


def layout_text(namespace: str) -> str:
    """The shipped layout with its topics under ``namespace`` ('' for the root)."""
    text = resources.files('de_bringup.live').joinpath('layout.json').read_text()
    return text.replace('"/', f'"{namespace}/') if namespace else text


def build_arg_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog=PROG, description=__doc__.strip().splitlines()[0],
                                     formatter_class=argparse.RawDescriptionHelpFormatter,
                                     epilog='\n'.join(__doc__.strip().splitlines()[2:]))
    parser.add_argument('--namespace', default='', help='the rig\'s namespace (default: root)')
    parser.add_argument('--host', default='127.0.0.1',
                        help='address to listen on (default 127.0.0.1; 0.0.0.0: every interface)')
    parser.add_argument('--port', type=int, default=8765,
                        help='TCP port, 0 = any free one (default 8765, the app\'s default)')
    parser.add_argument('--decimation', type=int, default=1, metavar='N',
                        help='per-sample series: every N-th sample (default 1; a 20 kHz stack '
                             'wants 10-20)')
    parser.add_argument('--layout', type=Path, metavar='FILE',
                        help='write the Foxglove layout for this namespace to FILE and exit')
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_arg_parser()
    args = parse_args(parser, argv)
    if not 0 <= args.port <= 65535:
        parser.error(f'--port {args.port}: not a TCP port (0-65535)')
    if args.decimation < 1:
        parser.error(f'--decimation {args.decimation}: must be at least 1')
    namespace = ('/' + args.namespace.strip('/')) if args.namespace.strip('/') else ''
    if args.layout is not None:
        try:
            args.layout.write_text(layout_text(namespace))
        except OSError as err:
            print(f'{PROG}: error: cannot write {args.layout}: {err.strerror}', file=sys.stderr)
            return 1
        print(f'{PROG}: wrote {args.layout} (Foxglove: Layouts, Import from file)')
        return 0
    init_quietly([PROG, '--ros-args', '-r', f'__ns:={namespace or "/"}'])
    try:
        node = LiveViewNode(host=args.host, port=args.port, decimation=args.decimation)
    except RuntimeError as err:  # the port is taken, the address not ours
        print(f'{PROG}: error: cannot listen on {args.host}:{args.port}: {err}', file=sys.stderr)
        rclpy.try_shutdown()
        return 1
    print(f'{PROG}: serving {namespace or "/"} on ws://{args.host}:{node.server.port} '
          '(Foxglove: Open connection, Foxglove WebSocket)', flush=True)
    stop = []
    signal.signal(signal.SIGTERM, lambda *_: stop.append(1))
    executor = make_executor()
    executor.add_node(node)
    try:
        while not stop and rclpy.ok():
            executor.spin_once(timeout_sec=0.1)
    except KeyboardInterrupt:
        pass
    finally:
        served = node.served
        executor.remove_node(node)
        node.destroy_node()
        executor.shutdown()
        rclpy.try_shutdown()
    print(f'{PROG}: stopped after {served} message(s)', flush=True)
    return 0


if __name__ == '__main__':
    sys.exit(main())
