"""
``de_topic list|info|echo|hz|bw|pub``: ros2 topic's verbs, flags and output on rclpy alone.

Topic names resolve as in ros2cli: relative ones in the CLI node's namespace
(``--ros-args -r __ns:=/act1``), remaps applied. ``hz`` is ros2 topic hz's rate of arrival
(receipt times on the steady clock, over the last ``--window`` messages); ``bw`` the
serialized size over time.
"""

from __future__ import annotations

import argparse
import collections
import math
import statistics
import sys
import time

import rclpy
from rclpy.node import Node
from rclpy.event_handler import PublisherEventCallbacks
from rclpy.qos import DurabilityPolicy
from rclpy.qos import ReliabilityPolicy
import yaml

from de_bringup.roscli.common import add_qos_arguments
from de_bringup.roscli.common import add_spin_time
from de_bringup.roscli.common import add_verb
from de_bringup.roscli.common import CliError
from de_bringup.roscli.common import field_of
from de_bringup.roscli.common import full_name
from de_bringup.roscli.common import is_hidden
from de_bringup.roscli.common import message_class
from de_bringup.roscli.common import qos_from_args
from de_bringup.roscli.common import run
from de_bringup.roscli.common import set_fields
from de_bringup.roscli.common import settle_graph
from de_bringup.roscli.common import verb_parser
from de_bringup.roscli.common import spin_for
from de_bringup.roscli.common import to_plain
from de_bringup.roscli.common import to_yaml
from de_bringup.roscli.common import wait_until

PROG = 'de_topic'


def topic_types(node: Node, topic: str, seconds: float) -> list[str]:
    """The types of a resolved topic name once the graph shows it (waiting up to
    ``seconds``); [] when it never appears."""
    return wait_until(node, seconds, lambda: dict(node.get_topic_names_and_types()).get(
        topic, [])) or []


def the_type(node: Node, topic: str, given: str | None, seconds: float):
    """The message class to use on ``topic``: the one given, else the graph's."""
    if given:
        return message_class(given)
    types = topic_types(node, topic, seconds)
    if not types:
        raise CliError(f'topic {topic} does not appear to be published yet (waited '
                       f'{seconds:g} s): could not determine its type (give it as an argument)')
    if len(types) > 1:
        raise CliError(f'topic {topic} has more than one type ({", ".join(types)}): give one')
    return message_class(types[0])


def cmd_list(node: Node, args) -> int:
    settle_graph(node, args.spin_time)
    topics = sorted(node.get_topic_names_and_types())
    if not args.include_hidden_topics:
        topics = [(n, t) for n, t in topics if not is_hidden(n)]
    if args.count_topics:
        print(len(topics))
        return 0
    for name, types in topics:
        print(f'{name} [{", ".join(types)}]' if args.show_types else name)
    return 0


def _qos_lines(qos) -> list[str]:
    def policy(value):
        return value.name if hasattr(value, 'name') else str(value)
    return ['QoS profile:',
            f'  Reliability: {policy(qos.reliability)}',
            f'  History (Depth): {policy(qos.history)} ({qos.depth})',
            f'  Durability: {policy(qos.durability)}',
            f'  Lifespan: {qos.lifespan.nanoseconds} nanoseconds',
            f'  Deadline: {qos.deadline.nanoseconds} nanoseconds',
            f'  Liveliness: {policy(qos.liveliness)}',
            f'  Liveliness lease duration: {qos.liveliness_lease_duration.nanoseconds} '
            'nanoseconds']


def _endpoint_lines(info) -> list[str]:
    gid = '.'.join(f'{b:02x}' for b in info.endpoint_gid)
    return [f'Node name: {info.node_name}', f'Node namespace: {info.node_namespace}',
            f'Topic type: {info.topic_type}', f'Endpoint type: {info.endpoint_type.name}',
            f'GID: {gid}', *_qos_lines(info.qos_profile), '']


def cmd_info(node: Node, args) -> int:
    topic = node.resolve_topic_name(args.topic_name)
    types = topic_types(node, topic, args.spin_time)
    if not types:
        raise CliError(f'unknown topic {topic}')
    def endpoints():
        return (sorted(bytes(i.endpoint_gid) for i in node.get_publishers_info_by_topic(topic)),
                sorted(bytes(i.endpoint_gid) for i in node.get_subscriptions_info_by_topic(topic)))

    settle_graph(node, args.spin_time, probe=endpoints)
    pubs = node.get_publishers_info_by_topic(topic)
    subs = node.get_subscriptions_info_by_topic(topic)
    gap = '\n' if args.verbose else ''  # ros2 topic info's blank lines with --verbose
    print(f'Type: {", ".join(types)}{gap}')
    print(f'Publisher count: {len(pubs)}{gap}')
    for info in pubs if args.verbose else []:
        print('\n'.join(_endpoint_lines(info)))
    print(f'Subscription count: {len(subs)}{gap}')
    for info in subs if args.verbose else []:
        print('\n'.join(_endpoint_lines(info)))
    return 0


def _subscribe(node: Node, args, callback, raw: bool = False):
    topic = node.resolve_topic_name(args.topic_name)
    cls = the_type(node, topic, args.message_type, args.spin_time)
    qos = qos_from_args(args, 'sensor_data', node.get_publishers_info_by_topic(topic))
    return topic, cls, node.create_subscription(cls, topic, callback, qos, raw=raw)


def cmd_echo(node: Node, args) -> int:
    truncate = None if args.full_length else args.truncate_length
    seen = [0]

    def show(message):
        value = field_of(message, args.field) if args.field else message
        plain = to_plain(value, truncate, args.no_arr, args.no_str)
        if args.csv:
            print(','.join(str(v) for v in _flatten(plain)))
        else:
            text = to_yaml(plain, args.flow_style) if isinstance(plain, (dict, list)) \
                else yaml.dump(plain, width=float('inf')).removesuffix('...\n')
            print(text.rstrip('\n'))
            print('---')
        sys.stdout.flush()
        seen[0] += 1

    _, cls, _ = _subscribe(node, args, show)
    if args.field:
        field_of(cls(), args.field)  # a field the type does not have: said before waiting
    limit = 1 if args.once else args.times
    start = time.monotonic()
    while limit is None or seen[0] < limit:
        if args.timeout is not None and time.monotonic() - start > args.timeout:
            raise CliError(f'no message on {node.resolve_topic_name(args.topic_name)} within '
                           f'{args.timeout:g} s' if not seen[0] else
                           f'{seen[0]} of {limit} messages within {args.timeout:g} s')
        rclpy.spin_once(node, timeout_sec=0.1)
    return 0


def _flatten(value):
    if isinstance(value, dict):
        for v in value.values():
            yield from _flatten(v)
    elif isinstance(value, list):
        for v in value:
            yield from _flatten(v)
    else:
        yield value


def rate_line(arrivals) -> str:
    """ros2 topic hz's report of the intervals between arrivals (s, steady clock)."""
    gaps = [b - a for a, b in zip(arrivals, list(arrivals)[1:])]
    mean = statistics.fmean(gaps)
    std = statistics.pstdev(gaps)
    return (f'average rate: {1.0 / mean:.3f}\n\tmin: {min(gaps):.3f}s max: {max(gaps):.3f}s '
            f'std dev: {std:.5f}s window: {len(gaps) + 1}')


def _report_loop(node: Node, args, report, have) -> int:
    """Report once a second (and with ``--times N``, N reports then exit)."""
    reports, due = 0, time.monotonic() + 1.0
    while args.times is None or reports < args.times:
        rclpy.spin_once(node, timeout_sec=0.05)
        if time.monotonic() >= due:
            due += 1.0
            if have():
                print(report())
                sys.stdout.flush()
                reports += 1
    return 0


def cmd_hz(node: Node, args) -> int:
    arrivals = collections.deque(maxlen=args.window)
    _subscribe(node, args, lambda _: arrivals.append(time.monotonic()), raw=True)
    return _report_loop(node, args, lambda: rate_line(arrivals), lambda: len(arrivals) > 1)


def _size(n: float) -> str:
    for unit, scale in (('MB', 1e6), ('KB', 1e3)):
        if n >= scale:
            return f'{n / scale:.2f} {unit}'
    return f'{n:.0f} B'


def cmd_bw(node: Node, args) -> int:
    seen = collections.deque(maxlen=args.window)
    topic, _, _ = _subscribe(node, args, lambda raw: seen.append((time.monotonic(), len(raw))),
                             raw=True)
    print(f'Subscribed to [{topic}]')

    def report():
        span = max(seen[-1][0] - seen[0][0], 1e-9)
        sizes = [n for _, n in seen]
        return (f'{_size(sum(sizes[1:]) / span)}/s from {len(sizes)} messages\n'
                f'\tMessage size mean: {_size(statistics.fmean(sizes))} min: '
                f'{_size(min(sizes))} max: {_size(max(sizes))}')
    return _report_loop(node, args, report, lambda: len(seen) > 1)


def _incompatible(node: Node, topic: str, qos) -> str:
    """Why subscribers of ``topic`` do not match a publisher of ``qos`` (or '')."""
    why = []
    for sub in node.get_subscriptions_info_by_topic(topic):
        name = full_name(sub.node_namespace, sub.node_name)
        if (sub.qos_profile.durability == DurabilityPolicy.TRANSIENT_LOCAL
                and qos.durability != DurabilityPolicy.TRANSIENT_LOCAL):
            why.append(f'{name} is transient_local (--qos-durability transient_local)')
        if (sub.qos_profile.reliability == ReliabilityPolicy.RELIABLE
                and qos.reliability != ReliabilityPolicy.RELIABLE):
            why.append(f'{name} is reliable (--qos-reliability reliable)')
    return ('; incompatible QoS: ' + ', '.join(why)) if why else ''


def cmd_pub(node: Node, args) -> int:
    cls = message_class(args.message_type)
    message = cls()
    try:
        values = yaml.safe_load(args.values) if args.values else {}
    except yaml.YAMLError as err:
        raise CliError(f'the values are not YAML: {" ".join(str(err).split())}') from None
    set_fields(message, values or {}, lambda: node.get_clock().now().to_msg())
    topic = node.resolve_topic_name(args.topic_name)
    qos = qos_from_args(args, 'default')
    # an incompatible subscriber is said once, in the error below, not by rcl's warning
    publisher = node.create_publisher(cls, topic, qos, event_callbacks=PublisherEventCallbacks(
        incompatible_qos=lambda _: None))
    times = 1 if args.once else args.times
    wait = args.wait_matching_subscriptions
    if wait is None:
        wait = 1 if times is not None else 0
    if wait and not wait_until(node, args.max_wait_time_secs,
                               lambda: publisher.get_subscription_count() >= wait):
        raise CliError(f'{topic}: {publisher.get_subscription_count()} of {wait} matching '
                       f'subscription(s) within {args.max_wait_time_secs:g} s'
                       + _incompatible(node, topic, qos))
    print('publisher: beginning loop')
    count, period = 0, 1.0 / args.rate if args.rate > 0 else math.inf
    next_at = time.monotonic()
    while times is None or count < times:
        publisher.publish(message)
        count += 1
        if args.print and count % args.print == 0:
            print(f'publishing #{count}: {message}\n')
            sys.stdout.flush()
        if times is not None and count >= times:
            break
        next_at += period
        spin_for(node, max(0.0, next_at - time.monotonic()))
    if qos.reliability == ReliabilityPolicy.RELIABLE:
        publisher.wait_for_all_acked(rclpy.duration.Duration(seconds=args.keep_alive + 2.0))
    spin_for(node, args.keep_alive)
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser, verbs = verb_parser(
        PROG, "A running rig's topics, as ros2 topic shows them (without a system ROS).")

    p = add_verb(verbs, 'list', 'the topics of the graph', cmd_list)
    p.add_argument('-t', '--show-types', action='store_true', help='each with its type')
    p.add_argument('-c', '--count-topics', action='store_true', help='only their number')
    p.add_argument('--include-hidden-topics', action='store_true')
    add_spin_time(p)

    p = add_verb(verbs, 'info', "a topic's type and its publisher and subscription counts",
                 cmd_info)
    p.add_argument('topic_name')
    p.add_argument('-v', '--verbose', action='store_true', help='each endpoint with its QoS')
    add_spin_time(p)

    def topic_reader(name, text, func):
        p = add_verb(verbs, name, text, func)
        p.add_argument('topic_name', help='the topic (relative: in the --ros-args namespace)')
        p.add_argument('message_type', nargs='?', help='pkg/msg/Type (default: the graph\'s)')
        add_qos_arguments(p, 'subscribe', 'sensor_data, adapted to the publishers')
        add_spin_time(p, 5.0)
        return p

    p = topic_reader('echo', 'print the messages of a topic as YAML', cmd_echo)
    p.add_argument('--once', action='store_true', help='one message, then exit')
    p.add_argument('--times', type=int, metavar='N', help='N messages, then exit')
    p.add_argument('--timeout', type=float, metavar='S',
                   help='exit 1 when the messages have not come within S s')
    p.add_argument('--field', metavar='FIELD', help='print only this field (a.b.c)')
    p.add_argument('--no-arr', action='store_true', help='print the size of arrays, not them')
    p.add_argument('--no-str', action='store_true', help='print the size of strings')
    p.add_argument('-f', '--full-length', action='store_true', help='do not truncate arrays')
    p.add_argument('-l', '--truncate-length', type=int, default=128, metavar='N',
                   help='arrays and strings longer than N are cut (default 128)')
    p.add_argument('--csv', action='store_true', help='one comma-separated line per message')
    p.add_argument('--flow-style', action='store_true', help='YAML flow style')

    p = topic_reader('hz', 'the rate of arrival of the messages, Hz', cmd_hz)
    p.add_argument('-w', '--window', type=int, default=10000, metavar='N',
                   help='over the last N messages (default 10000)')
    p.add_argument('--times', type=int, metavar='N', help='N reports (one a second), then exit')

    p = topic_reader('bw', 'the bandwidth of a topic (serialized bytes per second)', cmd_bw)
    p.add_argument('-w', '--window', type=int, default=100, metavar='N',
                   help='over the last N messages (default 100)')
    p.add_argument('--times', type=int, metavar='N', help='N reports (one a second), then exit')

    p = add_verb(verbs, 'pub', 'publish a message given as YAML', cmd_pub)
    p.add_argument('topic_name')
    p.add_argument('message_type', help='pkg/msg/Type, e.g. de_interfaces/msg/Setpoint')
    p.add_argument('values', nargs='?', default='{}',
                   help="the fields as YAML, e.g. '{quantity: 2, value: 100.0}'; "
                        "'header: auto' or a Time field 'now' stamp it now")
    p.add_argument('-r', '--rate', type=float, default=1.0, metavar='N',
                   help='publishing rate, Hz (default 1)')
    p.add_argument('-1', '--once', action='store_true', help='publish once, then exit')
    p.add_argument('-t', '--times', type=int, metavar='N', help='publish N times, then exit')
    p.add_argument('-w', '--wait-matching-subscriptions', type=int, metavar='N',
                   help='first wait for N matching subscriptions (default 1 with --once or '
                        '--times, else 0)')
    p.add_argument('--max-wait-time-secs', type=float, default=10.0, metavar='S',
                   help='longest wait for them, s; then exit 1 (default 10)')
    p.add_argument('--keep-alive', type=float, default=0.1, metavar='S',
                   help='keep the publisher S s after the last message (default 0.1)')
    p.add_argument('-p', '--print', type=int, default=1, metavar='N',
                   help='print every Nth message (0: none; default 1)')
    add_qos_arguments(p, 'publish', 'default')
    return parser


def main(argv: list[str] | None = None) -> int:
    return run(PROG, build_parser(), argv)


if __name__ == '__main__':
    sys.exit(main())
