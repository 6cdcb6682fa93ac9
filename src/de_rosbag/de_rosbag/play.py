"""
``de_bag play``'s player: a bag's topics replayed into a live graph with their recorded QoS and
timing.

One publisher per topic offering the recorded QoS (:func:`de_rosbag.qos.replay_qos`), the recorded
CDR bytes, paced by receive time ``--rate`` times as fast (``--clock``: ``/clock`` too) or
``--lockstep TOPIC`` (the next block once ``TOPIC`` answered). SIGINT, SIGTERM: exit 130.
docs/BAGS.md, "Replay".
"""

from __future__ import annotations

import dataclasses
import importlib
import math
from pathlib import Path
import sys
import time
from typing import Callable

import rclpy
from rclpy.context import Context
from rclpy.duration import Duration
from rclpy.exceptions import NameValidationException
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy
from rclpy.qos import HistoryPolicy
from rclpy.qos import LivelinessPolicy
from rclpy.qos import QoSProfile
from rclpy.qos import ReliabilityPolicy
from rclpy.serialization import deserialize_message
from rclpy.signals import SignalHandlerOptions
from rclpy.validate_namespace import validate_namespace
from rosgraph_msgs.msg import Clock as ClockMsg

from de_rosbag.typestore import BagError
from de_rosbag.opening import closing_bag
from de_rosbag.qos import replay_qos
from de_node_common.contract import TOPIC_TYPES
from de_node_common.node_main import default_discovery
from de_node_common.node_main import make_executor
from de_node_common.node_main import one_line_error
from de_node_common.node_main import StopSignals
from de_node_common.qos import CLOCK_QOS

# Keep-last depth where the bag does not know a topic's history (discovery gives none).
PLAY_DEPTH = 1000
# Contract topics that answer a block with the last_index of its last sample.
ANSWER_TOPICS = ('capacitance', 'strain', 'command')
SAMPLE_BLOCK = 'de_interfaces/msg/SampleBlock'
CLOCK_TYPE = 'rosgraph_msgs/msg/Clock'
_INFINITE_NS = 2 ** 63 - 1


@dataclasses.dataclass(frozen=True)
class PlayOptions:
    """
    What to replay and how: ``topics`` (None: all), ``rate`` (> 0) with ``/clock`` if ``clock``, or
    ``lockstep`` by an :data:`ANSWER_TOPICS` topic (``timeout`` s per answer); ``namespace``
    prefix; ``wait`` s for subscribers.
    """

    bag: Path
    topics: tuple[str, ...] | None = None
    rate: float = 1.0
    clock: bool = False
    lockstep: str | None = None
    timeout: float = 1.0
    namespace: str = ''
    wait: float = 5.0

    def __post_init__(self) -> None:
        if not (math.isfinite(self.rate) and self.rate > 0.0):
            raise BagError(f'--rate must be a finite speed factor > 0, got {self.rate}')
        if not (math.isfinite(self.timeout) and self.timeout > 0.0):
            raise BagError(f'--timeout must be a finite time > 0 s, got {self.timeout}')
        if not (math.isfinite(self.wait) and self.wait >= 0.0):
            raise BagError(f'--wait must be a finite time >= 0 s, got {self.wait}')
        if self.lockstep is not None and self.lockstep not in ANSWER_TOPICS:
            raise BagError(f'--lockstep must name a topic that answers each block with its '
                           f'last_index ({", ".join(ANSWER_TOPICS)}), got {self.lockstep!r}')
        if self.namespace:
            try:
                validate_namespace(self.full_namespace)
            except NameValidationException as err:
                raise BagError(f'--namespace: {one_line_error(err)}') from None

    @property
    def full_namespace(self) -> str:
        """The namespace, absolute and without a trailing ``/`` (``''``: none)."""
        ns = self.namespace.rstrip('/')
        return ns if not ns or ns.startswith('/') else '/' + ns


def qos_profile(recorded) -> QoSProfile:
    """The profile of a replayed topic from :func:`~de_rosbag.qos.replay_qos` (None: reliable)."""
    if recorded is None:
        return QoSProfile(depth=PLAY_DEPTH, reliability=ReliabilityPolicy.RELIABLE)
    keep_all = recorded.history.name == 'KEEP_ALL'
    profile = QoSProfile(
        history=HistoryPolicy.KEEP_ALL if keep_all else HistoryPolicy.KEEP_LAST,
        depth=recorded.depth or PLAY_DEPTH,
        reliability=_policy(ReliabilityPolicy, recorded.reliability.value),
        durability=_policy(DurabilityPolicy, recorded.durability.value),
        liveliness=_policy(LivelinessPolicy, recorded.liveliness.value))
    # infinite (and 0, unspecified) durations stay the middleware's default
    for name in ('deadline', 'lifespan', 'liveliness_lease_duration'):
        value = getattr(recorded, name)
        ns = value.sec * 1_000_000_000 + value.nsec
        if 0 < ns < _INFINITE_NS:
            setattr(profile, name, Duration(nanoseconds=ns))
    return profile


def _policy(enum, value: int):
    try:
        policy = enum(value)
    except ValueError:
        return enum.SYSTEM_DEFAULT
    return enum.SYSTEM_DEFAULT if policy.name == 'UNKNOWN' else policy


def describe(profile: QoSProfile) -> str:
    """``reliable transient_local keep_last 1000``: the policies that decide matching."""
    history = ('keep_all' if profile.history == HistoryPolicy.KEEP_ALL
               else f'keep_last {profile.depth}')
    return f'{profile.reliability.name.lower()} {profile.durability.name.lower()} {history}'


def _message_class(topic: str, msgtype: str):
    pkg, _, name = msgtype.partition('/msg/')
    try:
        return getattr(importlib.import_module(f'{pkg}.msg'), name)
    except (ImportError, AttributeError, ValueError):
        raise BagError(f'{topic}: type {msgtype} is not installed here (source the workspace '
                       'that defines it: install/setup.bash)') from None


def _absolute(topic: str) -> str:
    return topic if topic.startswith('/') else '/' + topic


class _Replay:
    """The play node's state: publishers, the lockstep answers, counts."""

    def __init__(self, node: Node, options: PlayOptions, topics: dict[str, tuple]) -> None:
        self.node = node
        self.options = options
        ns = options.full_namespace
        self.publishers = {}
        for topic, (msg_class, profile, _) in topics.items():
            self.publishers[topic] = node.create_publisher(msg_class, ns + topic, profile)
        self.clock = (node.create_publisher(ClockMsg, ns + '/clock', CLOCK_QOS)
                      if options.clock else None)
        self.answered = -1  # the highest last_index answered so far
        self.answer = None
        if options.lockstep is not None:
            self.answer = node.create_subscription(
                TOPIC_TYPES[options.lockstep], f'{ns}/{options.lockstep}', self._on_answer,
                QoSProfile(depth=PLAY_DEPTH, reliability=ReliabilityPolicy.RELIABLE))
        self.unanswered = 0
        self.warned_at = -math.inf

    def _on_answer(self, msg) -> None:
        self.answered = max(self.answered, msg.last_index)

    def unmatched(self) -> list[str]:
        """Replayed topics (and the answer topic) that nobody is connected to yet."""
        missing = [pub.topic_name for pub in self.publishers.values()
                   if pub.get_subscription_count() == 0]
        if self.answer is not None and self.answer.get_publisher_count() == 0:
            missing.append(f'{self.answer.topic_name} (no publisher to answer)')
        return missing


def _spin_until(executor, predicate: Callable[[], bool], deadline: float, stop) -> bool:
    """Spin until ``predicate()``, the monotonic ``deadline`` or a stop signal."""
    while not predicate():
        if stop.requested:
            raise KeyboardInterrupt
        left = deadline - time.monotonic()
        if left <= 0.0:
            return False
        executor.spin_once(timeout_sec=min(left, 0.01))
    return True


def play(options: PlayOptions, *, out=sys.stdout, err=sys.stderr) -> int:
    """Replay ``options.bag``; 0 done, 130 on a signal; BagError for an unreadable bag or topic."""
    with closing_bag(options.bag) as reader:
        recorded = sorted({c.topic for c in reader.connections})
        # by default every topic that has messages (and not /clock when --clock makes it)
        counts = {t: sum(c.msgcount for c in reader.connections if c.topic == t)
                  for t in recorded}
        wanted = ([_absolute(t) for t in options.topics] if options.topics
                  else [t for t in recorded
                        if counts[t] and not (options.clock and t == '/clock')])
        for topic in wanted:
            if topic not in recorded:
                raise BagError(f'{options.bag}: no topic {topic} (topics: '
                               f'{", ".join(recorded) or "none"})')
        if options.clock and '/clock' in wanted:
            raise BagError('--clock publishes /clock from the bag time: leave the recorded '
                           '/clock out of --topics')
        conns = [c for c in reader.connections if c.topic in wanted]
        topics = {}  # topic -> (message class, QoS profile, type name)
        for topic in dict.fromkeys(wanted):
            # a split bag has a connection per segment: the first segment's offers are kept
            conn = next(c for c in conns if c.topic == topic)
            profile = qos_profile(replay_qos(conn.ext.offered_qos_profiles, PLAY_DEPTH))
            topics[topic] = (_message_class(topic, conn.msgtype), profile, conn.msgtype)
        return _run(options, reader, conns, topics, sum(c.msgcount for c in conns), out, err)


def _run(options, reader, conns, topics, count, out, err) -> int:
    """Publish the messages of ``conns`` from ``reader`` on a node of a private context."""
    context = Context()
    discovery = default_discovery()
    rclpy.init(args=[], context=context, signal_handler_options=SignalHandlerOptions.NO)
    stop = StopSignals().install()
    executor = make_executor(context)
    node = Node('de_bag_play', context=context)
    executor.add_node(node)
    replay = _Replay(node, options, topics)
    sent = 0
    status = 0
    t_wall = None
    try:
        print(f'{discovery}', file=out)
        for topic, pub in replay.publishers.items():
            print(f'{pub.topic_name}: {topics[topic][2]}, {describe(topics[topic][1])}',
                  file=out)
        _spin_until(executor, lambda: not replay.unmatched(),
                    time.monotonic() + options.wait, stop)
        missing = replay.unmatched()
        if missing:
            print(f'de_bag: warning: no subscriber after {options.wait:g} s on '
                  f'{", ".join(missing)}: playing anyway', file=err)
        pace = (f'in lockstep with {replay.answer.topic_name}' if replay.answer is not None
                else f'at {options.rate:g}x the recorded timing')
        print(f'playing {count} message(s) of {len(topics)} topic(s) {pace}', file=out,
              flush=True)
        t0 = last_clock = None
        block = None  # (first_index, last index) of the block being answered
        replay.answered = -1  # what answered an earlier stream does not answer this one
        t_wall = time.monotonic()
        for conn, stamp, raw in reader.messages(connections=conns):
            if stop.requested:
                raise KeyboardInterrupt
            if replay.answer is not None:
                if conn.msgtype == SAMPLE_BLOCK:
                    msg = deserialize_message(bytes(raw), topics[conn.topic][0])
                    last = msg.first_index + len(msg.data) - 1
                    if block is not None and msg.first_index != block[0]:
                        _await_answer(executor, replay, block, options, stop, err)
                        block = None
                    block = (msg.first_index, last if block is None else max(block[1], last))
            else:
                t0 = stamp if t0 is None else t0
                due = t_wall + (stamp - t0) * 1e-9 / options.rate
                _spin_until(executor, lambda: False, due, stop)
            if replay.clock is not None and stamp != last_clock:
                last_clock = stamp
                tick = ClockMsg()
                tick.clock.sec, tick.clock.nanosec = divmod(stamp, 1_000_000_000)
                replay.clock.publish(tick)
            replay.publishers[conn.topic].publish(bytes(raw))
            sent += 1
            executor.spin_once(timeout_sec=0.0)
        if block is not None:
            _await_answer(executor, replay, block, options, stop, err)
        t_end = time.monotonic()
        # the last messages are delivered only while their publisher lives (a reliable
        # reader acknowledges at the writer's next heartbeat: up to 3 s with Fast DDS)
        for pub in replay.publishers.values():
            pub.wait_for_all_acked(Duration(seconds=5))
    except KeyboardInterrupt:
        status = 130
        print(f'de_bag: stopped after {sent} of {count} message(s)', file=err)
    finally:
        stop.restore()
        executor.remove_node(node)
        node.destroy_node()
        executor.shutdown()
        rclpy.try_shutdown(context=context)
    if status == 0:
        print(f'played {sent} message(s) in {t_end - t_wall:.2f} s'
              + (f'; {replay.unanswered} block(s) without an answer' if replay.unanswered
                 else ''), file=out)
    return status


def _await_answer(executor, replay: _Replay, block, options: PlayOptions, stop, err) -> None:
    """Wait for the answer to ``block`` (lockstep), or warn once per second with the count."""
    deadline = time.monotonic() + options.timeout
    if _spin_until(executor, lambda: replay.answered >= block[1], deadline, stop):
        return
    replay.unanswered += 1
    now = time.monotonic()
    if now - replay.warned_at >= 1.0:
        replay.warned_at = now
        print(f'de_bag: warning: no answer on {replay.answer.topic_name} to the block ending '
              f'at index {block[1]} within {options.timeout:g} s ({replay.unanswered} so '
              'far); going on', file=err)
