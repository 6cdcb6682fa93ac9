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

import datetime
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
from de_rosbag.writer import STORAGES

RCLError = _rclpy.RCLError
# Topics a user sends by hand before a rig runs: they do not start stamps: auto's clock_wait.
RIG_INPUTS = (topics.SETPOINT, topics.LOAD)
# What a bag holds by default: the contract's topics and every node's diagnostics.
TOPIC_TYPES = {**CONTRACT_TYPES, DIAGNOSTICS_TOPIC: DiagnosticArray}


def type_name(msg_class) -> str:
    """``pkg/msg/Name`` of a message class."""
    module = msg_class.__module__.split('.')[0]
    return f'{module}/msg/{msg_class.__name__}'


def default_bag_path() -> str:
    return 'bags/' + datetime.datetime.now().strftime('run_%Y%m%d_%H%M%S')


# The bench parameters a bag keeps (custom_data ``bench``, JSON): what it is and its ratings.
BENCH_INFO = ('transducer', 'power_stage', 'sample_rate', 'rated_voltage', 'rated_energy')


class RecorderNode(Node):
    """Records a list of topics into one bag."""

    def __init__(self, **kwargs) -> None:
        super().__init__('recorder', **kwargs)
        self.declare_parameter('bag', default_bag_path(), ParameterDescriptor(
            description='bag directory to create (must not exist)', read_only=True))
        self.declare_parameter('storage', 'mcap', ParameterDescriptor(
            description='storage plugin: mcap or sqlite3', read_only=True))
        self.declare_parameter('topics', list(TOPIC_TYPES), ParameterDescriptor(
            description='topics to record, relative to the namespace unless absolute',
            read_only=True))
        self.declare_parameter('stamps', 'auto', ParameterDescriptor(
            description='receive stamps: sim (latest /clock, 0 before the first), system, or '
                        'auto (sim when a /clock comes, what came before held and stamped with '
                        'it; system when none came within clock_wait; never both in one bag)',
            read_only=True))
        self.declare_parameter('clock_wait', 5.0, ParameterDescriptor(
            description='stamps auto: s (wall) from the first message other than setpoint and '
                        'load without a /clock after which the bag is in system time, 0 .. 60',
            floating_point_range=[FloatingPointRange(from_value=0.0, to_value=60.0)],
            read_only=True))
        self.declare_parameter('segment_duration', 0.0, ParameterDescriptor(
            description='s of receive-stamp time per bag segment, the most a SIGKILL of the '
                        'recorder loses; 0: one storage file, lost whole by a SIGKILL',
            read_only=True))
        bag = self.get_parameter('bag').value
        segment_duration = float(self.get_parameter('segment_duration').value)
        stamps = self.get_parameter('stamps').value
        if stamps not in ('auto', 'sim', 'system'):
            msg = f"stamps must be auto, sim or system, got {stamps!r}"
            raise ValueError(msg)
        storage = self.get_parameter('storage').value
        wanted = list(self.get_parameter('topics').value)
        if storage not in STORAGES:
            msg = f'storage must be one of {sorted(STORAGES)}, got {storage!r}'
            raise ValueError(msg)
        if not wanted:
            msg = 'topics is empty: nothing to record'
            raise ValueError(msg)
        # Every name is checked before the bag directory is created: a refused start leaves
        # nothing behind. A topic given twice (or as voltage and /voltage) is recorded once.
        resolved = {}
        for topic in wanted:
            resolved.setdefault(self._resolve(topic), topic)
        try:
            self._writer = BagWriter(bag, storage, make_typestore(), segment_duration)
        except BagError as err:
            raise ValueError(str(err)) from None
        self._sim_time_ns = 0 if stamps == 'sim' else None
        self._use_clock = stamps != 'system'
        # The bag's one time base: sim or system from the start, or (auto) the first /clock
        # or clock_wait without one decides; until then messages are held (topic, system
        # ns, data). Without a clock among the topics (a topic typed from the graph later may
        # be one), auto is system time from the start.
        has_clock = any(TOPIC_TYPES.get(topic, ClockMsg) is ClockMsg
                        for topic in resolved.values())
        self._base: str | None = stamps if stamps != 'auto' else (
            None if has_clock else 'system')
        self._clock_wait_ns = round(float(self.get_parameter('clock_wait').value) * 1e9)
        self._held: list[tuple[str, int, bytes]] = []
        self._hold_since: int | None = None  # steady ns of the first held rig output
        self._late_clock_warned = False
        self._steady = Clock(clock_type=ClockType.STEADY_TIME)
        if self._base is not None:
            self._writer.set_custom_data('time_base', self._base)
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
                self._subscribe(name, msg_class, type_name(msg_class))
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
        self.get_logger().info(
            f'recording {len(resolved)} topic(s) into {bag} ({storage}'
            + (f', {segment_duration:g} s segments)' if segment_duration else ')')
            + (f'; waiting for publishers of {", ".join(self._pending)}' if self._pending else ''))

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
                                       for name in BENCH_INFO]
            return False
        if not all(answer.done() for answer in self._bench_answers):
            return False
        self.bench_info = {}
        for name, answer in zip(BENCH_INFO, self._bench_answers):
            result = answer.result()
            values = [] if result is None else [parameter_value_to_python(v)
                                                for v in result.values]
            if values and values[0] is not None:
                self.bench_info[name] = values[0]
        self._writer.set_custom_data('bench', json.dumps(self.bench_info, sort_keys=True))
        return True

    def bench_node(self) -> str | None:
        """
        The full name of the node that publishes the rig's ``voltage`` (the bench, or a driver
        node of any name); of several, one named ``bench``, else the first by name. None
        while there is none in the graph.
        """
        names = sorted({(info.node_name != 'bench',
                         info.node_namespace.rstrip('/') + '/' + info.node_name)
                        for info in self.get_publishers_info_by_topic(self._voltage_topic)})
        return names[0][1] if names else None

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
            if topic not in self._offers:  # learned once, when the first message arrives
                self._learn_offered_qos(topic)
            if is_clock and self._use_clock:
                if self._base == 'system':  # auto settled on system time before this clock
                    self._warn_late_clock(topic)
                else:
                    self._sim_time_ns = clock_ns(data)
                    if self._base is None:
                        self._settle('sim', f'{topic} runs')
            if self._base is None:
                self._hold(topic, data)
                return
            stamp = self._sim_time_ns
            if self._base == 'system':
                stamp = self.get_clock().now().nanoseconds
            if not self._writer.write(topic, stamp, data) and self._writer.stopped:
                self._report_stop()

        # Deep queues: a recorder that falls behind for a moment must not drop (no
        # back-pressure). Setpoints are published transient-local (a source publishes ahead,
        # before the run starts): the recorder asks for the history too, so the bag has the
        # first setpoints.
        self._subs[topic] = self.create_subscription(
            msg_class, topic, on_message,
            SETPOINT_RECORD_QOS if topic.rsplit('/', 1)[-1] == topics.SETPOINT else RECORD_QOS,
            raw=True)

    def _hold(self, topic: str, data: bytes) -> None:
        """stamps auto, no time base yet: keep the message (and when it came) for later."""
        self._held.append((topic, self.get_clock().now().nanoseconds, data))
        if self._hold_since is None and topic.rsplit('/', 1)[-1] not in RIG_INPUTS:
            self._hold_since = self._steady.now().nanoseconds
        self._check_clock_wait()

    def _check_clock_wait(self) -> None:
        if (self._base is None and self._hold_since is not None
                and self._steady.now().nanoseconds - self._hold_since >= self._clock_wait_ns):
            wait = self._clock_wait_ns * 1e-9
            self._settle('system', f'no /clock within clock_wait ({wait:g} s) of the first '
                                   'message of the rig')

    def _settle(self, base: str, why: str) -> None:
        """Fix the bag's time base and write what was held, stamped in it."""
        self._base = base
        self._writer.set_custom_data('time_base', base)
        held, self._held = self._held, []
        for topic, system_ns, data in held:
            self._writer.write(topic, self._sim_time_ns if base == 'sim' else system_ns, data)
        if self._writer.stopped:
            self._report_stop()
        self.get_logger().info(
            f'time base: {base} time ({why})' + (
                f'; {len(held)} message(s) received before it written '
                + ('at the first clock' if base == 'sim' else 'at their arrival times')
                if held else ''))

    def _report_stop(self) -> None:
        """The storage failed: say so once (log, ``~/status``, :attr:`stopped`)."""
        if self.stopped:
            return
        writer = self._writer
        total = sum(writer.counts.values())
        until = ('' if writer.kept_end_ns is None
                 else f' (stamped up to {writer.kept_end_ns * 1e-9:.3f} s)')
        where = '' if str(writer.path) in writer.stopped else f'{writer.path}: '
        kept = (f'{where}the {total} message(s) written before{until} are kept'
                + (f' in {writer.segments} closed segment(s)' if writer.segment_duration
                   else ''))
        if writer.stop_note:
            kept += f' ({writer.stop_note}: de_bag recover {writer.path} reads them)'
        else:
            kept += ', readable, metadata.yaml written'
        self.stopped = f'{writer.stopped}; {kept}'
        self.get_logger().error(f'recording stopped, the storage failed: {self.stopped}')
        self._status.count('write_stopped', self.stopped)

    def _warn_late_clock(self, topic: str) -> None:
        if not self._late_clock_warned:
            self._late_clock_warned = True
            self.get_logger().warning(
                f'{topic} started after the bag settled on system time: it is recorded, the '
                'stamps stay system time (one time base per bag; stamps:=sim, or a larger '
                'clock_wait, stamps a lockstep run in sim time)')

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
        self._check_clock_wait()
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
        if self._base is None:
            self._settle('system', 'no /clock before the recording ended')
        self._writer.close()
        if self._writer.stopped:  # the disk filled at the end
            self._report_stop()
            return
        total = sum(self._writer.counts.values())
        segments = self._writer.segments
        self.get_logger().info(
            f'closed {self._writer.path}: {total} message(s)'
            + (f' in {segments} segment(s)' if self._writer.segment_duration else '')
            + (f', {self._writer.failures} failed write(s)' if self._writer.failures else ''))

    def destroy_node(self) -> None:
        self.close()
        super().destroy_node()


def main(args: list[str] | None = None) -> None:
    sys.exit(run_node(RecorderNode, args))
