"""
``de_setpoint``: send one setpoint to a running rig, and say who received it.

Published transient-local, stamped in the receivers' time base
(:mod:`de_bringup.tools.setpoint_stamp`; ``--at T``, ``--in S``), once every subscriber seen has
matched; the acknowledgements and the receivers' ``/diagnostics`` say who has it and who refused it
(:mod:`de_bringup.tools.setpoint_delivery`). Exit 0 when at least one node (and every
``--wait-for`` node) received it and none refused it, else 1; a non-finite value or an
unrepresentable stamp is refused before sending. docs/RUNNING.md, "Setpoints".
"""

from __future__ import annotations

import argparse
import math
import sys
import time

from de_interfaces.msg import SampleBlock
from de_interfaces.msg import Setpoint
from diagnostic_msgs.msg import DiagnosticArray
import rclpy
from rclpy.duration import Duration
from rclpy.exceptions import InvalidNamespaceException
from rclpy.exceptions import InvalidNodeNameException
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy
from rclpy.qos import QoSProfile
from rclpy.qos import qos_check_compatible
from rclpy.qos import QoSCompatibility
from rclpy.qos import ReliabilityPolicy
from rclpy.validate_namespace import validate_namespace
from rclpy.validate_node_name import validate_node_name
from rosgraph_msgs.msg import Clock


from de_bringup.graph.health import parse_counters
from de_bringup.tools.cli import command_parser
from de_bringup.tools.cli import namespace_problem
from de_bringup.tools.fast_acks import use_fast_heartbeats
from de_bringup.tools.setpoint_delivery import ACK_TIMEOUT
from de_bringup.tools.setpoint_delivery import all_matched
from de_bringup.tools.setpoint_delivery import all_named
from de_bringup.tools.setpoint_delivery import Delivery
from de_bringup.tools.setpoint_delivery import full_node_name
from de_bringup.tools.setpoint_delivery import listing
from de_bringup.tools.setpoint_delivery import Refusals
from de_bringup.tools.setpoint_delivery import Subscriber
from de_bringup.tools.setpoint_delivery import UNKNOWN_NODE
from de_bringup.tools.setpoint_stamp import check_times
from de_bringup.tools.setpoint_stamp import ClockProbe
from de_bringup.tools.setpoint_stamp import DataProbe
from de_bringup.tools.setpoint_stamp import describe
from de_bringup.tools.setpoint_stamp import past_note
from de_bringup.tools.setpoint_stamp import setpoint_stamp
from de_bringup.tools.setpoint_stamp import SIM
from de_bringup.tools.setpoint_stamp import time_base
from de_node_common.node_main import one_line_error
from de_node_common.qos import DIAGNOSTICS_QOS
from de_node_common.qos import SETPOINT_QOS
from de_node_common.stamps import stamp_ns
from de_node_common.stamps import time_from_ns
from de_node_common.status import DIAGNOSTICS_TOPIC
from de_node_common.status import LAST_REASON

QUANTITIES = {'displacement': Setpoint.DISPLACEMENT, 'strain': Setpoint.STRAIN,
              'voltage': Setpoint.VOLTAGE, 'force': Setpoint.FORCE, 'energy': Setpoint.ENERGY}
UNITS = {'displacement': 'm', 'strain': '1', 'voltage': 'V', 'force': 'N', 'energy': 'J'}
# s, the publisher stays this long after the send with --wait-for, for a subscriber
# discovered just after it (it gets the transient-local history).
LINGER = 0.1
# s after the tool's start until which the publisher stays without --wait-for: the endpoints
# of every running process came within 3.8 s (docs/RUNNING.md, "Setpoints").
DISCOVERY_HORIZON = 4.0
# The /clock and voltage subscriptions: only the newest time matters, and a best-effort
# reader adds nothing to the bench's reliable writer's work.
CLOCK_LISTEN_QOS = QoSProfile(depth=1, reliability=ReliabilityPolicy.BEST_EFFORT)
# s after the send within which a refusal shows: a node reports at once when its level changes,
# else within its period of 1 s (de_node_common.status), plus a margin.
REFUSAL_WAIT = 1.2
# s before the send for each receiver's report (its counts so far): /diagnostics is not latched,
# the next report comes within the 1 s period, plus a margin.
REPORT_WAIT = 1.5




def resolve_node(name: str, namespace: str) -> str:
    """The full name of ``--wait-for NAME`` (relative: in ``namespace``; ValueError: invalid)."""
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
        name = full_node_name(info.node_namespace, info.node_name)
        if UNKNOWN_NODE in name:  # one entry per endpoint until the graph names its node
            name = f'{name}#{bytes(info.endpoint_gid).hex()}'
        found.append(Subscriber(
            node=name,
            gid=bytes(info.endpoint_gid), reliable=qos.reliability == ReliabilityPolicy.RELIABLE,
            durable=qos.durability == DurabilityPolicy.TRANSIENT_LOCAL, compatible=compatible))
    return found




def build_arg_parser() -> argparse.ArgumentParser:
    parser = command_parser(
        'de_setpoint', 'Send one setpoint (de_interfaces/Setpoint, transient-local) to a '
                       'running rig, stamped with the time from which it applies in the '
                       "receivers' time base: now (the newest /clock heard in lockstep, the "
                       'system time in real time, where no /clock is published) unless --at '
                       'or --in says otherwise. Print the nodes that received (acknowledged) '
                       'it; exit 1 when none did, a --wait-for node did not, or a controller '
                       'refused it (out of its range, a quantity it does not track). It sends to '
                       'the subscribers it sees: a node in another process that is not '
                       'discovered yet (a rig of several processes) cannot be seen; name the '
                       'nodes that must have it with --wait-for.',
        'de_setpoint 0.4e-3 --quantity displacement --namespace /act1 --wait-for pi_controller '
        'recorder')
    parser.add_argument('value', type=float, help='value in SI units (m, 1, V, N or J)')
    parser.add_argument('--quantity', choices=sorted(QUANTITIES), default='displacement')
    when = parser.add_mutually_exclusive_group()
    when.add_argument('--at', type=float, default=None, metavar='T',
                      help="absolute time from which it applies, s, in the receivers' time "
                           'base: sim time in lockstep, system time (s since 1970) in real '
                           'time; a time before now applies at once (default: now)')
    when.add_argument('--in', dest='after', type=float, default=None, metavar='S',
                      help='apply it S s after now, in the same base (default 0: now)')
    parser.add_argument('--namespace', default='', help='namespace of the rig, e.g. /act1')
    parser.add_argument('--wait', type=float, default=5.0,
                        help='s to wait for the subscribers to match (default 5)')
    parser.add_argument('--wait-for', nargs='+', action='extend', default=[], metavar='NODE',
                        help='nodes that must receive it (relative to --namespace or absolute); '
                             'not sent when one does not subscribe within --wait')
    parser.add_argument('--linger', type=float, default=None, metavar='S',
                        help='s the publisher stays after sending, for subscribers discovered '
                             'late (they get it from the transient-local history); default: '
                             f'until {DISCOVERY_HORIZON:g} s after the start, or {LINGER:g} s '
                             'with --wait-for')
    return parser


def _check_args(args: argparse.Namespace) -> str | None:
    """Why the command line cannot be sent, or None."""
    if not math.isfinite(args.value):
        return f'value {args.value} is not finite: not sent'
    problem = check_times(args.at, args.after)
    if problem:
        return problem
    for option in ('wait', 'linger'):
        value = getattr(args, option)
        if value is not None and not (math.isfinite(value) and value >= 0.0):
            return f'--{option} must be >= 0 s, got {value}'
    problem = namespace_problem(args.namespace)
    if problem:
        return f'--namespace: {problem}'
    return None


def _listen_to_clocks(node: Node, namespace: str) -> list[tuple[str, ClockProbe, object]]:
    """``(topic, probe, subscription)`` for the rig's ``NS/clock``, then for ``/clock``."""
    names = ([f'{namespace.rstrip("/")}/clock'] if namespace != '/' else []) + ['/clock']
    clocks = []
    for name in names:
        probe = ClockProbe()
        sub = node.create_subscription(
            Clock, name, lambda msg, probe=probe: probe.heard(stamp_ns(msg.clock)),
            CLOCK_LISTEN_QOS)
        clocks.append((name, probe, sub))
    return clocks


def _error(text: str) -> int:
    print(f'de_setpoint: error: {text}', file=sys.stderr)
    return 1


def main(argv: list[str] | None = None) -> int:
    started = time.monotonic()
    args = build_arg_parser().parse_args(argv)
    error = _check_args(args)
    namespace = ('/' + args.namespace.lstrip('/')) if args.namespace else '/'
    try:
        targets = sorted({resolve_node(name, namespace) for name in args.wait_for})
    except ValueError as err:
        error = error or str(err)
    if error:
        return _error(error)
    use_fast_heartbeats()
    rclpy.init()
    node = Node('de_setpoint', namespace=args.namespace or None)
    try:
        return _send(node, args, targets, started)
    except KeyboardInterrupt:
        return 130
    finally:
        node.destroy_node()
        rclpy.try_shutdown()


def _send(node: Node, args: argparse.Namespace, targets: list[str], started: float) -> int:
    pub = node.create_publisher(Setpoint, 'setpoint', SETPOINT_QOS)
    topic = pub.topic_name
    clocks = _listen_to_clocks(node, node.get_namespace())
    data = DataProbe()
    node.create_subscription(  # the rig's sample stamps: system time in real time
        SampleBlock, 'voltage',
        lambda msg: data.heard(stamp_ns(msg.header.stamp), time.time_ns()), CLOCK_LISTEN_QOS)
    refusals = Refusals()
    receivers: set[str] = set()  # the subscribers the graph names: whose reports count

    def on_diagnostics(array: DiagnosticArray) -> None:
        for status in array.status:
            if status.name in receivers:
                last = next((v.value for v in status.values if v.key == LAST_REASON), '')
                refusals.heard(status.name, parse_counters(status.values), status.message, last)

    node.create_subscription(DiagnosticArray, DIAGNOSTICS_TOPIC, on_diagnostics, DIAGNOSTICS_QOS)
    deadline = time.monotonic() + args.wait
    base = clock = ready_since = None
    while True:  # every subscriber seen is matched, every --wait-for node subscribes
        rclpy.spin_once(node, timeout_sec=0.01)
        now = time.monotonic()
        for _, probe, sub in clocks:
            probe.publishers(sub.get_publisher_count(), now)
        subs = subscribers(node, topic)
        receivers.update(s.node for s in subs if s.compatible and UNKNOWN_NODE not in s.node)
        missing = [t for t in targets if t not in {s.node for s in subs if s.compatible}]
        ready = (not missing and all_named(subs)
                 and all_matched(subs, pub.get_subscription_count()))
        if ready:
            ready_since = now if ready_since is None else ready_since
            base, clock = time_base([probe for _, probe, _ in clocks], now, data, ready_since)
        if (ready and base) or now >= deadline:
            break
    if missing:
        return _error(f'{", ".join(missing)} did not subscribe to {topic} within '
                      f'{args.wait:g} s: not sent')
    if pub.get_subscription_count() == 0:
        odd = sorted({s.node for s in subs if not s.compatible})
        return _error(f'nobody subscribes to {topic} within {args.wait:g} s'
                      + (f' (QoS incompatible: {", ".join(odd)})' if odd else '') + ': not sent')
    if base is None:  # the wait ran out while a /clock publisher was silent: none came
        base, clock = time_base([probe for _, probe, _ in clocks], float('inf'), data, 0.0)
        print(f'de_setpoint: warning: no /clock and no sample from the rig within '
              f'{args.wait:g} s: stamped in system time (--at gives another time)',
              file=sys.stderr)
    # each receiver's count so far, before the stamp is taken (the wait is not the setpoint's)
    _spin_until(node, REPORT_WAIT, lambda: reporting(node, receivers) <= refusals.before.keys())
    now_ns = clock.newest_ns if base == SIM else time.time_ns()
    try:
        stamp = setpoint_stamp(now_ns, args.at, args.after)
    except ValueError as err:
        return _error(f'{err}: not sent')
    sent_to = {s.gid for s in subs if s.compatible}
    msg = Setpoint(quantity=QUANTITIES[args.quantity], value=args.value)
    msg.header.stamp = time_from_ns(stamp)
    refusals.sent = True
    pub.publish(msg)
    sent_at = time.monotonic()
    if args.linger is not None:
        linger = args.linger
    elif targets:
        linger = LINGER
    else:
        linger = max(LINGER, DISCOVERY_HORIZON - (time.monotonic() - started))
    delivery = _confirm(node, pub, topic, sent_to, linger)
    if reporting(node, receivers):
        _spin_until(node, sent_at + REFUSAL_WAIT - time.monotonic(), lambda: False)
    clock_name = next(name for name, probe, _ in clocks if probe is clock) if clock else ''
    when = describe(stamp, base) + (f' of {clock_name}' if base == SIM else '')
    what = f'{args.quantity} {args.value:g} {UNITS[args.quantity]} from {when} to {topic}'
    if args.at is not None:
        note = past_note(stamp, now_ns, base)
        if note:
            print(f'de_setpoint: note: {note}', file=sys.stderr)
    for name, why in sorted(delivery.unconfirmed.items()):
        if delivery.received:
            print(f'de_setpoint: warning: {listing([name])} may not have it ({why})',
                  file=sys.stderr)
    if refusals.refused:
        return _error(f'sent {what}, but ' + '; '.join(
            f'{name} refused it ({why})' for name, why in sorted(refusals.refused.items())))
    lacking = [t for t in targets if t not in delivery.received]
    if not delivery.received or lacking:
        why = '; '.join(f'{listing([name])}: '
                        f'{delivery.unconfirmed.get(name, "not seen after the send")}'
                        for name in (lacking or sorted(delivery.unconfirmed)))
        verdict = (', '.join(lacking) + ' did not acknowledge it' if lacking
                   else 'no subscriber acknowledged it')
        return _error(f'sent {what}, but {verdict}' + (f' ({why})' if why else ''))
    print(f'de_setpoint: sent {what}; received by {listing(delivery.received)}')
    return 0


def reporting(node: Node, names: set[str]) -> set[str]:
    """Those of the nodes ``names`` that publish ``/diagnostics``, as the graph shows it."""
    return names & {full_node_name(info.node_namespace, info.node_name)
                    for info in node.get_publishers_info_by_topic(DIAGNOSTICS_TOPIC)}


def _spin_until(node: Node, seconds: float, done) -> None:
    """Spin ``node`` until ``done()`` or ``seconds`` have passed."""
    end = time.monotonic() + seconds
    while not done() and time.monotonic() < end:
        rclpy.spin_once(node, timeout_sec=0.005)


def _confirm(node: Node, pub, topic: str, sent_to: set[bytes], linger: float) -> Delivery:
    """
    Linger, then wait for acknowledgements, judging the subscribers at every look (who acknowledged
    and left counts; who left before is named).
    """
    delivery = Delivery()
    seen: dict[bytes, Subscriber] = {}
    end = time.monotonic() + linger
    give_up = end + ACK_TIMEOUT
    while True:
        rclpy.spin_once(node, timeout_sec=0.005)
        subs = subscribers(node, topic)
        seen.update((s.gid, s) for s in subs if s.compatible and s.reliable)
        acked = pub.wait_for_all_acked(Duration(seconds=0))
        if acked:
            delivery.judge(subs, sent_to, all_matched(subs, pub.get_subscription_count()), True)
        now = time.monotonic()
        if now >= end and (acked or now >= give_up):
            break
    if not acked:
        delivery.judge(subs, sent_to, all_matched(subs, pub.get_subscription_count()), False)
    delivery.left(seen, subs)
    return delivery


if __name__ == '__main__':
    sys.exit(main())
