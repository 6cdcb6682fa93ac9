"""
``de_setpoint``: send one setpoint to a running rig, and say who received it.

The message is published transient-local (as ``setpoint_waveform`` does) and its stamp says
from when it applies (``--at``, sim or ROS time in seconds; the default 0 means "from the next
estimate on"). Values that no controller could accept (not finite) are refused here, before
sending.

Delivery (issue 12: a setpoint published as soon as the first of two subscribers had matched
reached the recorder and never the controller, or the controller and never the bag):

1. wait (up to ``--wait`` s) until every subscriber of ``setpoint`` seen in the graph has
   matched the publisher (``get_subscription_count()`` against
   ``get_subscriptions_info_by_topic()``), and, with ``--wait-for NODE...``, until each named
   node subscribes; a named node that never does: nothing is sent, exit 1;
2. publish, and keep the publisher alive ``--linger`` s (4), so that a subscriber discovered
   late (another process whose announcements came a round later, 3 s in Fast DDS) still gets
   the message from the transient-local history;
3. ``wait_for_all_acked``: a reliable subscriber that acknowledged has the message. The tool
   prints the nodes that received it; those it cannot vouch for (best effort, a volatile one
   that joined after the send, one that never matched or acknowledged) are named on stderr.
   Exit 0 when at least one node (and every ``--wait-for`` node) received it, else 1.
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import sys
import time

from de_interfaces.msg import Setpoint
import rclpy
from rclpy.duration import Duration
from rclpy.exceptions import InvalidNamespaceException
from rclpy.exceptions import InvalidNodeNameException
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy
from rclpy.qos import qos_check_compatible
from rclpy.qos import QoSCompatibility
from rclpy.qos import ReliabilityPolicy
from rclpy.validate_namespace import validate_namespace
from rclpy.validate_node_name import validate_node_name

from de_bringup.graph.runner import command_parser
from de_bringup.graph.runner import namespace_problem
from de_node_common.node_main import one_line_error
from de_node_common.qos import SETPOINT_QOS
from de_node_common.stamps import time_from_ns

QUANTITIES = {'displacement': Setpoint.DISPLACEMENT, 'strain': Setpoint.STRAIN,
              'voltage': Setpoint.VOLTAGE, 'force': Setpoint.FORCE, 'energy': Setpoint.ENERGY}
UNKNOWN_NODE = '_NODE_NAME_UNKNOWN_'  # rmw's name of a node not discovered yet
UNITS = {'displacement': 'm', 'strain': '1', 'voltage': 'V', 'force': 'N', 'energy': 'J'}
# s, the longest wait for the reliable subscribers' acknowledgements: they come with the
# writer's periodic heartbeat, every 3 s in Fast DDS (measured here: 1.9 to 3.0 s after the
# send, the message itself arriving at once), so a send takes about 3.5 s in all.
ACK_TIMEOUT = 5.0
# s, the default --linger: longer than Fast DDS's 3 s participant announcement period, the
# longest a running node took here to be discovered by a new process when the first
# announcements were missed (a loaded 2-core host: the controller 3 s after the recorder).
LINGER = 4.0
# The latest --at a stamp holds: builtin_interfaces/Time's seconds are an int32 (2^31 and
# beyond would wrap to a negative stamp, which applies at once).
STAMP_MAX_S = 2**31 - 1


@dataclasses.dataclass(frozen=True)
class Subscriber:
    """
    One subscription of the topic as the graph shows it.

    :param node: the subscribing node's fully qualified name.
    :param gid: the subscription's endpoint GID (a node may subscribe twice).
    :param reliable: it acknowledges what it receives.
    :param durable: transient-local: it gets the publisher's history when it matches late.
    :param compatible: its QoS matches the publisher's (else it never connects).
    """

    node: str
    gid: bytes
    reliable: bool
    durable: bool
    compatible: bool


def full_node_name(namespace: str, name: str) -> str:
    """``/ns/name`` from a namespace (``/`` for the root) and a node name."""
    return f'{namespace.rstrip("/")}/{name}'


def resolve_node(name: str, namespace: str) -> str:
    """
    The fully qualified name of ``--wait-for NAME``: relative names are in ``namespace``.

    :raises ValueError: not a valid node name (or namespace).
    """
    if name.startswith('/'):
        ns, _, base = name.rpartition('/')
        ns = ns or '/'
    else:
        ns, base = (namespace or '/'), name
    try:
        validate_namespace(ns if ns.startswith('/') else '/' + ns)
        validate_node_name(base)
    except (InvalidNamespaceException, InvalidNodeNameException) as err:
        raise ValueError(f'--wait-for {name}: {one_line_error(err)}') from None
    return full_node_name(ns if ns.startswith('/') else '/' + ns, base)


def subscribers(node: Node, topic: str) -> list[Subscriber]:
    """The subscriptions of ``topic`` in the graph, as :class:`Subscriber`."""
    # Judged against our publisher as the graph shows it: a profile as requested has
    # 'default' deadlines, the graph's 'infinite' ones, and the two never compare compatible.
    offered = next((info.qos_profile for info in node.get_publishers_info_by_topic(topic)
                    if info.node_name == node.get_name()
                    and info.node_namespace == node.get_namespace()), None)
    found = []
    for info in node.get_subscriptions_info_by_topic(topic):
        qos = info.qos_profile
        compatible = offered is None or (
            qos_check_compatible(offered, qos)[0] != QoSCompatibility.ERROR)
        found.append(Subscriber(
            node=full_node_name(info.node_namespace, info.node_name),
            gid=bytes(info.endpoint_gid), reliable=qos.reliability == ReliabilityPolicy.RELIABLE,
            durable=qos.durability == DurabilityPolicy.TRANSIENT_LOCAL, compatible=compatible))
    return found


def all_named(subs: list[Subscriber]) -> bool:
    """
    True when the graph names the node of every subscriber: a subscription can be discovered
    before its node's name is (rmw's ``_NODE_NAME_UNKNOWN_``), and the report names nodes.
    """
    return not any(UNKNOWN_NODE in s.node for s in subs)


def all_matched(subs: list[Subscriber], matched: int) -> bool:
    """True when every compatible subscriber seen is matched (and there is one)."""
    wanted = sum(s.compatible for s in subs)
    return wanted > 0 and matched >= wanted


@dataclasses.dataclass
class Delivery:
    """What became of one setpoint: node names by outcome."""

    received: set[str] = dataclasses.field(default_factory=set)
    unconfirmed: dict[str, str] = dataclasses.field(default_factory=dict)  # node -> why

    def judge(self, subs: list[Subscriber], sent_to: set[bytes], matched: bool,
              acked: bool) -> None:
        """
        Add what one look at the graph after the send says.

        :param subs: the subscribers seen now.
        :param sent_to: GIDs of the subscribers matched when the message went out.
        :param matched: every compatible subscriber in ``subs`` is matched.
        :param acked: ``wait_for_all_acked`` returned True just now.
        """
        for s in subs:
            why = None
            if not s.compatible:
                why = 'incompatible QoS, never connects'
            elif not s.reliable:
                why = 'best effort, cannot acknowledge'
            elif s.gid not in sent_to and not s.durable:
                why = 'volatile, joined after the send: not delivered'
            elif not matched:
                why = 'seen but not matched'
            elif not acked:
                why = f'no acknowledgement within {ACK_TIMEOUT:g} s'
            if why is None:
                self.received.add(s.node)
            else:
                self.unconfirmed.setdefault(s.node, why)
        for name in self.received:
            self.unconfirmed.pop(name, None)


def build_arg_parser() -> argparse.ArgumentParser:
    parser = command_parser(
        'de_setpoint', 'Send one setpoint (de_interfaces/Setpoint, transient-local) to a '
                       'running rig; print the nodes that received (acknowledged) it. Exit 1 '
                       'when none did.',
        'de_setpoint 0.4e-3 --quantity displacement --namespace /act1 --wait-for pi_controller '
        'recorder')
    parser.add_argument('value', type=float, help='value in SI units (m, 1, V, N or J)')
    parser.add_argument('--quantity', choices=sorted(QUANTITIES), default='displacement')
    parser.add_argument('--at', type=float, default=0.0,
                        help='time from which it applies, s (default 0: from the next estimate)')
    parser.add_argument('--namespace', default='', help='namespace of the rig, e.g. /act1')
    parser.add_argument('--wait', type=float, default=5.0,
                        help='s to wait for the subscribers to match (default 5)')
    parser.add_argument('--wait-for', nargs='+', action='extend', default=[], metavar='NODE',
                        help='nodes that must receive it (relative to --namespace or absolute); '
                             'not sent when one does not subscribe within --wait')
    parser.add_argument('--linger', type=float, default=LINGER,
                        help='s the publisher stays after sending, for subscribers discovered '
                             f'late (transient-local history; default {LINGER:g})')
    return parser


def _check_args(args: argparse.Namespace) -> str | None:
    """Why the command line cannot be sent, or None."""
    if not math.isfinite(args.value):
        return f'value {args.value} is not finite: not sent'
    if not (math.isfinite(args.at) and 0.0 <= args.at <= STAMP_MAX_S):
        return (f'--at must be a time of 0 .. {STAMP_MAX_S} s (a stamp\'s int32 seconds), '
                f'got {args.at:g}')
    for option in ('wait', 'linger'):
        value = getattr(args, option)
        if not (math.isfinite(value) and value >= 0.0):
            return f'--{option} must be >= 0 s, got {value}'
    problem = namespace_problem(args.namespace)
    if problem:
        return f'--namespace: {problem}'
    return None


def main(argv: list[str] | None = None) -> int:
    args = build_arg_parser().parse_args(argv)
    error = _check_args(args)
    namespace = ('/' + args.namespace.lstrip('/')) if args.namespace else '/'
    try:
        targets = sorted({resolve_node(name, namespace) for name in args.wait_for})
    except ValueError as err:
        error = error or str(err)
    if error:
        print(f'de_setpoint: error: {error}', file=sys.stderr)
        return 1
    rclpy.init()
    node = Node('de_setpoint', namespace=args.namespace or None)
    try:
        pub = node.create_publisher(Setpoint, 'setpoint', SETPOINT_QOS)
        topic = pub.topic_name
        deadline = time.monotonic() + args.wait
        while True:  # every subscriber seen is matched, every --wait-for node subscribes
            rclpy.spin_once(node, timeout_sec=0.05)
            subs = subscribers(node, topic)
            missing = [t for t in targets if t not in {s.node for s in subs if s.compatible}]
            ready = (not missing and all_named(subs)
                     and all_matched(subs, pub.get_subscription_count()))
            if ready or time.monotonic() >= deadline:
                break
        if missing:
            print(f'de_setpoint: error: {", ".join(missing)} did not subscribe to {topic} '
                  f'within {args.wait:g} s: not sent', file=sys.stderr)
            return 1
        if pub.get_subscription_count() == 0:
            odd = sorted({s.node for s in subs if not s.compatible})
            print(f'de_setpoint: error: nobody subscribes to {topic} within {args.wait:g} s'
                  + (f' (QoS incompatible: {", ".join(odd)})' if odd else '') + ': not sent',
                  file=sys.stderr)
            return 1
        sent_to = {s.gid for s in subs if s.compatible}
        msg = Setpoint(quantity=QUANTITIES[args.quantity], value=args.value)
        msg.header.stamp = time_from_ns(round(args.at * 1e9))
        pub.publish(msg)
        delivery = Delivery()
        # Linger; the acknowledgements come meanwhile (a fresh publisher's at the writer's
        # heartbeat), so whoever acknowledged and then left is counted too.
        acked_early = False
        end = time.monotonic() + args.linger
        while time.monotonic() < end:  # late joiners get the transient-local history
            rclpy.spin_once(node, timeout_sec=min(0.05, max(end - time.monotonic(), 0.0)))
            if not acked_early and pub.wait_for_all_acked(Duration(seconds=0)):
                acked_early = True
                now = subscribers(node, topic)
                delivery.judge(now, sent_to, all_matched(now, pub.get_subscription_count()),
                               True)
        subs = subscribers(node, topic)
        delivery.judge(subs, sent_to, all_matched(subs, pub.get_subscription_count()),
                       pub.wait_for_all_acked(Duration(seconds=ACK_TIMEOUT)))
        what = (f'{args.quantity} {args.value:g} {UNITS[args.quantity]} from {args.at:g} s '
                f'to {topic}')
        for name, why in sorted(delivery.unconfirmed.items()):
            if delivery.received:
                print(f'de_setpoint: warning: {name} may not have it ({why})', file=sys.stderr)
        lacking = [t for t in targets if t not in delivery.received]
        if not delivery.received or lacking:
            why = '; '.join(f'{name}: {delivery.unconfirmed.get(name, "gone")}'
                            for name in (lacking or sorted(delivery.unconfirmed)))
            verdict = (', '.join(lacking) + ' did not acknowledge it' if lacking
                       else 'no subscriber acknowledged it')
            print(f'de_setpoint: error: sent {what}, but {verdict} ({why})', file=sys.stderr)
            return 1
        print(f'de_setpoint: sent {what}; received by {", ".join(sorted(delivery.received))}')
        return 0
    except KeyboardInterrupt:
        return 130
    finally:
        node.destroy_node()
        rclpy.try_shutdown()


if __name__ == '__main__':
    sys.exit(main())
