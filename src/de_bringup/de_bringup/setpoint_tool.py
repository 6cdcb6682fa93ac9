"""
``de_setpoint``: send one setpoint to a running controller and exit.

The message is published transient-local (as ``setpoint_waveform`` does), so it reaches a
controller that connects within ``--wait`` seconds, and its stamp says from when it applies
(``--at``, sim or ROS time in seconds; the default 0 means "from the next estimate on").
Values that no controller could accept (not finite) are refused here, before sending.
"""

from __future__ import annotations

import argparse
import math
import sys
import time

from de_interfaces.msg import Setpoint
import rclpy
from rclpy.duration import Duration
from rclpy.exceptions import InvalidNamespaceException
from rclpy.node import Node
from rclpy.validate_namespace import validate_namespace

from de_controllers.setpoint_waveform_node import SETPOINT_QOS
from de_self_sensing.node_main import one_line_error
from de_self_sensing.node_params import time_from_ns

QUANTITIES = {'displacement': Setpoint.DISPLACEMENT, 'strain': Setpoint.STRAIN,
              'voltage': Setpoint.VOLTAGE, 'force': Setpoint.FORCE, 'energy': Setpoint.ENERGY}
UNITS = {'displacement': 'm', 'strain': '1', 'voltage': 'V', 'force': 'N', 'energy': 'J'}


def build_arg_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog='de_setpoint', description='Send one setpoint (de_interfaces/Setpoint) and exit.',
        epilog='example: de_setpoint 0.4e-3 --quantity displacement --namespace /act1')
    parser.add_argument('value', type=float, help='value in SI units (m, 1, V, N or J)')
    parser.add_argument('--quantity', choices=sorted(QUANTITIES), default='displacement')
    parser.add_argument('--at', type=float, default=0.0,
                        help='time from which it applies, s (default 0: from the next estimate)')
    parser.add_argument('--namespace', default='', help='namespace of the rig, e.g. /act1')
    parser.add_argument('--wait', type=float, default=5.0,
                        help='seconds to wait for a subscriber (default 5)')
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_arg_parser().parse_args(argv)
    if not math.isfinite(args.value):
        print(f'de_setpoint: error: value {args.value} is not finite: not sent', file=sys.stderr)
        return 1
    if not (math.isfinite(args.at) and args.at >= 0.0):
        print(f'de_setpoint: error: --at must be a time >= 0 s, got {args.at}', file=sys.stderr)
        return 1
    if args.namespace:
        try:  # as rclpy takes it: a relative namespace is made absolute
            validate_namespace(args.namespace if args.namespace.startswith('/')
                               else '/' + args.namespace)
        except InvalidNamespaceException as err:
            print(f'de_setpoint: error: --namespace: {one_line_error(err)}', file=sys.stderr)
            return 1
    rclpy.init()
    node = Node('de_setpoint', namespace=args.namespace or None)
    try:
        pub = node.create_publisher(Setpoint, 'setpoint', SETPOINT_QOS)
        deadline = time.monotonic() + args.wait
        while pub.get_subscription_count() == 0 and time.monotonic() < deadline:
            rclpy.spin_once(node, timeout_sec=0.05)
        if pub.get_subscription_count() == 0:
            print(f'de_setpoint: error: nobody subscribes to {pub.topic_name} within '
                  f'{args.wait:g} s: not sent', file=sys.stderr)
            return 1
        msg = Setpoint(quantity=QUANTITIES[args.quantity], value=args.value)
        msg.header.stamp = time_from_ns(round(args.at * 1e9))
        pub.publish(msg)
        pub.wait_for_all_acked(Duration(seconds=2.0))
        print(f'de_setpoint: {args.quantity} {args.value:g} {UNITS[args.quantity]} from '
              f'{args.at:g} s sent to {pub.topic_name} '
              f'({pub.get_subscription_count()} subscriber(s))')
        return 0
    finally:
        node.destroy_node()
        rclpy.try_shutdown()


if __name__ == '__main__':
    sys.exit(main())
