"""
The ``recorder`` node: writes the topics of a rig into a rosbag2 bag, raw CDR as received.

Stamps: the latest ``/clock`` (``stamps: sim``), the system clock (``system``), or ``auto``:
what arrives before the first ``/clock`` is held and stamped with it, or with its arrival time
when none came within ``clock_wait`` s; one time base per bag (``custom_data: time_base``).
The bench's identity and ratings (``custom_data: bench``) are asked of the node publishing
``voltage``. A failed write is counted, never fatal, unless the storage failed (a full disk):
then the recording stops at its last commit (:attr:`stopped`). ``segment_duration`` > 0
bounds what a SIGKILL loses to one segment (docs/BAGS.md, "The recorder").
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

from diagnostic_msgs.msg import DiagnosticArray
from rcl_interfaces.msg import FloatingPointRange
from rcl_interfaces.msg import ParameterDescriptor
from rclpy.clock import Clock
from rclpy.clock import ClockType
from rclpy.exceptions import NameValidationException
from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy
from rclpy.node import Node
from rclpy.parameter import parameter_value_to_python
from rclpy.parameter_client import AsyncParameterClient
from rclpy.validate_full_topic_name import validate_full_topic_name
from rosgraph_msgs.msg import Clock as ClockMsg

from de_bringup.nodes import recording_policy as policy
from de_node_common import topics
from de_node_common.contract import TOPIC_TYPES as CONTRACT_TYPES
from de_node_common.node_main import one_line_error
from de_node_common.node_main import run_node
from de_node_common.qos import RECORD_QOS
from de_node_common.qos import SETPOINT_RECORD_QOS
from de_node_common.stamps import clock_ns
from de_node_common.status import DIAGNOSTICS_TOPIC
from de_node_common.status import NodeStatus
from de_rosbag.qos import offered_qos
from de_rosbag.typestore import BagError
from de_rosbag.typestore import make_typestore
from de_rosbag.writer import BagWriter

RCLError = _rclpy.RCLError
# What a bag holds by default: the contract's topics and every node's diagnostics.
TOPIC_TYPES = {**CONTRACT_TYPES, DIAGNOSTICS_TOPIC: DiagnosticArray}



class RecorderNode(Node):
    """Records a list of topics into one bag."""

    def __init__(self, **kwargs) -> None:
        super().__init__('recorder', **kwargs)
        for name, default in (('bag', policy.default_bag_path()), ('storage', 'mcap'),
                              ('topics', list(TOPIC_TYPES)), ('stamps', 'auto'),
                              ('clock_wait', 5.0), ('segment_duration', 0.0)):
            self.declare_parameter(name, default, ParameterDescriptor(
                description=policy.PARAMETERS[name], read_only=True, floating_point_range=[
                    FloatingPointRange(from_value=0.0, to_value=policy.CLOCK_WAIT_MAX)
                ] if name == 'clock_wait' else []))
        bag = self.get_parameter('bag').value
        segment_duration = float(self.get_parameter('segment_duration').value)
        stamps = self.get_parameter('stamps').value
        storage = self.get_parameter('storage').value
        wanted = policy.check_request(stamps, storage, list(self.get_parameter('topics').value))
        # Every name is checked before the bag directory is created: a refused start leaves
        # nothing behind. A topic given twice (or as voltage and /voltage) is recorded once.
        resolved = {}
        for topic in wanted:
            resolved.setdefault(self._resolve(topic), topic)
        steady = Clock(clock_type=ClockType.STEADY_TIME)
        self._time = policy.TimeBase(
            stamps, any(TOPIC_TYPES.get(topic, ClockMsg) is ClockMsg
                        for topic in resolved.values()),
            float(self.get_parameter('clock_wait').value),
            lambda: self.get_clock().now().nanoseconds, lambda: steady.now().nanoseconds)
        try:
            self._writer = BagWriter(bag, storage, make_typestore(), segment_duration)
        except BagError as err:
            raise ValueError(str(err)) from None
        if self._time.base is not None:
            self._writer.set_custom_data('time_base', self._time.base)
        self._subs = {}
        self._offers: dict[str, int] = {}  # topic -> publishers whose offered QoS the bag keeps
        self._pending = []
        # /clock first: the executor serves a node's ready subscriptions in creation order, so
        # a block's /clock is taken before the block's messages that arrived with it.
        for name, topic in sorted(resolved.items(), key=lambda item: item[1] != topics.CLOCK):
            msg_class = TOPIC_TYPES.get(topic)
            if msg_class is None:
                self._pending.append(name)
            else:
                self._subscribe(name, msg_class, policy.type_name(msg_class))
        self._reported_failures = 0
        # The bench's identity and ratings, asked of the node that publishes ``voltage``
        # (whatever its name: a lab's driver node too) once it answers, kept in the bag
        # (custom_data ``bench``) for de_bringup.analysis.limits, which otherwise guesses the
        # bench from the sample rate and holds it to the default ratings.
        self._voltage_topic = self._resolve(topics.VOLTAGE)
        self._bench_client: AsyncParameterClient | None = None
        self._bench_answers = None
        self.bench_info: dict | None = None
        self._status = NodeStatus(self)
        self.stopped = ''  # one line: why a failed write stopped the recording, and what is kept
        self._connected = dict.fromkeys(self._subs, 0)  # publishers per topic, as last logged
        self._timer = self.create_timer(
            0.5, self._on_timer, clock=Clock(clock_type=ClockType.STEADY_TIME))
        self.get_logger().info(policy.start_line(len(resolved), bag, storage, segment_duration,
                                          self._pending))

    def ask_the_bench(self) -> bool:
        """
        Once: the identity and ratings (``BENCH_INFO``) of the node publishing ``voltage`` into
        the bag, those it declares; True when they are in it. Called by the timer, and by
        de_run before it releases the bench.
        """
        if self.bench_info is not None:
            return True
        if self._bench_client is None:
            name = self.bench_node()
            if name is None:
                return False
            self._bench_client = AsyncParameterClient(self, name)
        if self._bench_answers is None:
            if self._bench_client.services_are_ready():
                # One name per request: a node answers a request naming a parameter it does
                # not declare (rated_energy of a tube bench) with no value at all.
                self._bench_answers = [self._bench_client.get_parameters([name])
                                       for name in policy.BENCH_INFO]
            return False
        if not all(answer.done() for answer in self._bench_answers):
            return False
        self.bench_info = policy.bench_info([
            [] if answer.result() is None
            else [parameter_value_to_python(v) for v in answer.result().values]
            for answer in self._bench_answers])
        self._writer.set_custom_data('bench', json.dumps(self.bench_info, sort_keys=True))
        return True

    def bench_node(self) -> str | None:
        """The full name of the node that publishes ``voltage`` (:func:`bench_node`)."""
        return policy.bench_node([(info.node_namespace, info.node_name) for info
                           in self.get_publishers_info_by_topic(self._voltage_topic)])

    def _resolve(self, topic: str) -> str:
        """The fully qualified name of ``topic``; a name rcl refuses is a ValueError."""
        try:
            name = self.resolve_topic_name(topic)
            validate_full_topic_name(name)
        except (NameValidationException, RCLError) as err:
            msg = f'topics: {topic!r} is not a valid topic name ({one_line_error(err)})'
            raise ValueError(msg) from None
        return name

    @property
    def bag_path(self) -> Path:
        return self._writer.path

    @property
    def counts(self) -> dict[str, int]:
        """Messages written per (fully qualified) topic."""
        return dict(self._writer.counts)

    def _subscribe(self, topic: str, msg_class, msgtype: str) -> None:
        self._writer.add_topic(topic, msgtype)
        # By type, not name: a rig's clock may be remapped (/clock:=/act1/clock, multi-rig runs).
        is_clock = msgtype == 'rosgraph_msgs/msg/Clock'

        def on_message(data: bytes) -> None:
            if self._writer.stopped:  # the recording ended (a full disk): nothing more is kept
                return
            if topic not in self._offers:  # learned once, when the first message arrives
                self._learn_offered_qos(topic)
            self._apply(self._time.receive(
                topic, data, clock_ns(data) if is_clock and self._time.use_clock else None))

        # Deep queues: a recorder that falls behind for a moment must not drop (no
        # back-pressure). Setpoints are published transient-local (a source publishes ahead,
        # before the run starts): the recorder asks for the history too, so the bag has the
        # first setpoints.
        self._subs[topic] = self.create_subscription(
            msg_class, topic, on_message,
            SETPOINT_RECORD_QOS if topic.rsplit('/', 1)[-1] == topics.SETPOINT else RECORD_QOS,
            raw=True)

    def _apply(self, step) -> None:
        """Do what a time-base event asks: the time base, its writes, its log lines."""
        if step.settled:
            self._writer.set_custom_data('time_base', step.settled)
        for topic, stamp, data in step.writes:
            self._writer.write(topic, stamp, data)
        if self._writer.stopped:
            self._report_stop()
        if step.warning:
            self.get_logger().warning(step.warning)
        if step.info:
            self.get_logger().info(step.info)

    def _report_stop(self) -> None:
        """The storage failed: say so once (log, ``/diagnostics``, :attr:`stopped`)."""
        if not self.stopped:
            self.stopped = policy.stop_report(self._writer)
            self.get_logger().error(f'recording stopped, the storage failed: {self.stopped}')
            self._status.count('write_stopped', self.stopped)

    def _learn_offered_qos(self, topic: str) -> None:
        """
        Give the writer the QoS each publisher of ``topic`` offers, as rosbag2 records it (the
        bag keeps them; ``de_bag play`` and ``ros2 bag play`` offer them again: a setpoint
        replayed transient-local is matched by the controllers).
        """
        profiles = [offered_qos(info.qos_profile)
                    for info in self.get_publishers_info_by_topic(topic)]
        self._writer.set_offered_qos(topic, profiles)
        self._offers[topic] = len(profiles)

    def _on_timer(self) -> None:
        self._apply(self._time.check_clock_wait())
        self.ask_the_bench()
        if self._writer.failures > self._reported_failures:
            self.get_logger().error(
                f'{self._writer.failures - self._reported_failures} message(s) could not be '
                f'written; last: {self._writer.last_error}')
            self._reported_failures = self._writer.failures
        # Say when the connections change: what a publisher sends before it is connected is
        # not in the bag, and another process can only learn from this line when that is.
        connected = {topic: sub.get_publisher_count() for topic, sub in self._subs.items()}
        if connected != self._connected:
            self.get_logger().info('connected publishers: ' + ', '.join(
                f'{topic} {count}' for topic, count in connected.items()))
        self._connected = connected
        if not self._pending:
            return
        graph = dict(self.get_topic_names_and_types())
        for topic in list(self._pending):
            types = graph.get(topic)
            if not types:
                continue
            msgtype = types[0]
            try:
                pkg, _, name = msgtype.split('/')
                module = __import__(f'{pkg}.msg', fromlist=[name])
                self._subscribe(topic, getattr(module, name), msgtype)
            except (ImportError, AttributeError, ValueError, BagError) as err:
                self.get_logger().error(f'{topic}: cannot record type {msgtype}: {err}')
            self._pending.remove(topic)

    def matched(self) -> bool:
        """True when every recorded topic that has publishers in the graph is connected."""
        for topic, sub in self._subs.items():
            if sub.get_publisher_count() < self.count_publishers(topic):
                return False
        return True

    def close(self) -> None:
        """Close the bag and log what it holds (idempotent)."""
        if self._writer.closed:
            if self._writer.stopped:
                self._report_stop()
            return
        for topic in self._subs:  # a topic without a message: what its publishers offer
            if topic not in self._offers:
                self._learn_offered_qos(topic)
        if self._time.base is None:
            self._apply(self._time.settle('system', 'no /clock before the recording ended'))
        self._writer.close()
        if self._writer.stopped:  # the disk filled at the end
            self._report_stop()
            return
        self.get_logger().info(policy.closed_line(self._writer))

    def destroy_node(self) -> None:
        self.close()
        super().destroy_node()


def main(args: list[str] | None = None) -> None:
    sys.exit(run_node(RecorderNode, args))
