"""
The ``bench`` node: a simulated DE transducer, its power stage and its sensors on topics.

Per block it publishes ``/clock`` (lockstep only), ``truth``, ``voltage`` and ``current`` and
applies the newest accepted ``command`` and ``load`` over the next block. The rules are
ROS-free (:mod:`~de_hw_sim.bench_loop` and the parts it drives); the node wires them to
parameters, topics and timers. Rules: docs/SAFETY.md; a driver for the model: docs/DRIVER.md.
"""

from __future__ import annotations

import sys
import threading
import time

from de_interfaces.msg import ActuatorCommand
from de_node_common.node_main import run_node
from de_node_common.params import check_choice
from de_node_common.qos import DATA_QOS
from de_node_common.scheduling import POLICIES
from de_node_common.scheduling import raise_priority
from de_node_common.status import NodeStatus
from de_node_common.topics import COMMAND
from de_node_common.topics import LOAD
from rcl_interfaces.msg import SetParametersResult
from rclpy.clock import Clock
from rclpy.clock import ClockType
from rclpy.node import Node
from std_msgs.msg import Float64

from de_hw_sim.bench_loop import BenchLoop
from de_hw_sim.bench_model import BenchModelError
from de_hw_sim.bench_params import declare_parameters
from de_hw_sim.bench_params import setup_lines
from de_hw_sim.bench_step import BenchStep
from de_hw_sim.block_publisher import BlockPublisher
from de_hw_sim.command_arbiter import CommandArbiter
from de_hw_sim.command_inbox import command_publishers
from de_hw_sim.command_inbox import CommandInbox
from de_hw_sim.lockstep import BlockClockConfig
from de_hw_sim.lockstep import LockstepError
from de_hw_sim.pacing import LOOK_AGAIN_PERIOD
from de_hw_sim.pacing import RealtimePacing
from de_node_common.publisher_tagged_reader import PublisherTaggedReader
from de_node_common.publisher_tagged_reader import qualified_node_name
from de_hw_sim.watchdog import LOOK_AGAIN

DELIVERY_TIMEOUT = 2.0  # s wall: the longest a finished bench waits for its last blocks' acks


def _of(part: str, name: str, writable: bool = False) -> property:
    """``name`` of the node's ``part`` as the node's own attribute (``bench.timeouts``)."""
    def put(self, value):
        setattr(getattr(self, part), name, value)
    return property(lambda self: getattr(getattr(self, part), name), put if writable else None)


class BenchNode(Node):
    """Simulated bench: transducer, power stage and sensors, in lockstep or real time."""

    failed = _of('_step', 'failed')  # the model gave no finite block: nothing more published
    lost_blocks = _of('_loop', 'lost_blocks')  # blocks a paced source failed to deliver
    timing = _of('_loop', 'timing', writable=True)  # diagnostic, see BlockTiming
    _driver = _of('_step', 'driver', writable=True)
    _load_force = _of('_step', 'load_force')
    # the counters (docs/SAFETY.md), as bench.timeouts, bench.commands_ignored, ...
    (timeouts, safe_stops, safe_blocks, model_refusals, commands_clipped, loads_refused,
     protection_events) = (_of('_step', name) for name in (
        'timeouts', 'safe_stops', 'safe_blocks', 'model_refusals', 'commands_clipped',
        'loads_refused', 'protection_events'))
    commands_ignored, commands_unidentified, duplicate_answers = (
        _of('_arbiter', name)
        for name in ('commands_ignored', 'commands_unidentified', 'duplicate_answers'))
    blocks_late = _of('_pacing', 'blocks_late')
    watchdog_trips = property(lambda self: self._pacing.watchdog.trips)
    _reader = _of('_inbox', 'reader')  # None: no publisher identity, every command taken
    _pub_voltage = _of('_out', 'voltage')

    def __init__(self, **kwargs) -> None:
        super().__init__('bench', **kwargs)
        log = self.get_logger()
        setup = declare_parameters(self)
        p = setup.values
        try:
            cfg = self._clock_cfg = BlockClockConfig(
                sample_rate=p['sample_rate'], block_size=p['block_size'], duration=p['duration'])
            driver = setup.driver()
            limit = setup.command_limit(driver)
            self._scheduling = check_choice('scheduling', p['scheduling'], POLICIES)
            commander = (qualified_node_name(p['commander'], self.get_namespace())
                         if p['commander'] else None)
        except (LockstepError, BenchModelError, ValueError) as err:
            log.fatal(f'bad parameters: {err}')
            raise
        name, unmeasured = setup.transducer(driver)
        self._pacing = RealtimePacing(cfg.block_period, p['command_timeout'])
        self._step = BenchStep(driver, self._pacing.watchdog, block_size=cfg.block_size,
                               rated_voltage=p['rated_voltage'], unmeasured=unmeasured,
                               name=name, log=log, command_limit=limit)
        topic = self.resolve_topic_name(COMMAND)
        self._arbiter = CommandArbiter(commander, cfg.block_size,
                                       lambda: command_publishers(self, topic), log)
        self._out = BlockPublisher(self, cfg.sample_rate)
        self._loop = BenchLoop(self._step, self._arbiter, self._pacing, cfg, self._out, log,
                               publish_status=self.publish_status, lockstep=p['lockstep'],
                               timeout=p['lockstep_timeout'], safe_after=p['safe_after_timeouts'])
        self._blocks, self._lockstep = self._loop.blocks, p['lockstep']
        self._paced_thread: threading.Thread | None = None
        # a paced driver's thread publishes; the callbacks that touch the same state take this
        self._lock = threading.Lock()
        self._hold_start, self._exit_when_done = p['hold_start'], p['exit_when_done']
        self._exit_said = False
        try:
            reader = PublisherTaggedReader(self, COMMAND, ActuatorCommand)
        except (OSError, AttributeError, TypeError) as err:
            reader = None
            log.warning(
                f'the publisher of a command cannot be identified here ({err}): commands from '
                'every publisher are taken')
        self._inbox = CommandInbox(self, reader, self._arbiter, self._loop.on_command,
                                   self._lock, p['lockstep'])
        self._sub_command = self.create_subscription(
            ActuatorCommand, COMMAND, self._inbox.on_doorbell, DATA_QOS, raw=True)
        self.create_subscription(Float64, LOAD, self._on_load, DATA_QOS)
        self.add_on_set_parameters_callback(self._on_set_parameters)

        self._steady = steady = Clock(clock_type=ClockType.STEADY_TIME)
        self._poll = self.create_timer(0.02, self._on_poll, clock=steady)
        self._look_timer = self.create_timer(LOOK_AGAIN_PERIOD, self._on_look_again,
                                             clock=steady)
        self._look_timer.cancel()
        self._polls = 0  # polls since the start: every 25th publishes the counters
        self.status = NodeStatus(self)
        for warning, line in setup_lines(p, driver, self._step.model, commander,
                                         self._step.command_limit):
            if warning:
                log.warning(line)
            else:
                log.info(line)

    def command_safe_output(self, reason: str = 'stopping') -> bool:
        """Stop at the safe command (SIGINT, SIGTERM, a run's end); True once the output is safe."""
        if getattr(self, '_stopped_safe', None) is not None:
            return self._stopped_safe
        self._stopped_safe = False
        if not self._loop.started or self.failed or self._driver is None:
            return False
        self._loop.paced_stop.set()
        if self._paced_thread is not None:
            self._paced_thread.join(timeout=2.0)
        blocks, level = self._loop.to_safe_output(reason)
        if not self._blocks.finished:
            self._stopped_safe = self._step.output_safe
            self._out.wait_delivered(0.5)
        self.get_logger().info(
            f'{reason}: the output is at the safe command (0 V)'
            + (f', the terminal within {level:g} V after {blocks} block(s)' if blocks else ''))
        return self._stopped_safe

    def destroy_node(self) -> None:
        """The driver to its safe output and closed, the tagged reader finalised, the node."""
        if getattr(self, '_loop', None) is not None:
            self._loop.paced_stop.set()
        if getattr(self, '_paced_thread', None) is not None:
            self._paced_thread.join(timeout=2.0)
        if getattr(self, '_driver', None) is not None and self._step.close() and (
                self._loop.started):
            self.get_logger().info('stopping: the driver is at the safe output (0 V)')
        if getattr(self, '_inbox', None) is not None:
            self._inbox.close()
        super().destroy_node()

    def _on_set_parameters(self, params) -> SetParametersResult:
        for param in params:
            if param.name == 'hold_start':
                if self._loop.started and param.value:
                    return SetParametersResult(
                        successful=False, reason='hold_start: the bench has started already')
                self._hold_start = param.value
            elif param.name == 'lockstep_timeout':
                self._loop.timeout = param.value
            elif param.name == 'exit_when_done':
                self._exit_when_done = param.value
        return SetParametersResult(successful=True)

    def _on_load(self, msg: Float64) -> None:
        with self._lock:
            self._step.on_load(msg.data)

    def _on_poll(self) -> None:
        with self._lock:
            now = time.monotonic()
            self._inbox.flush(now)
            if not self._loop.started:
                ready, why = (False, 'hold_start is true') if self._hold_start else (
                    self._graph_ready())
                if not ready:
                    self.get_logger().info(f'waiting to start: {why}', throttle_duration_sec=5.0)
                    return
                self._start(now)
                return
            self._polls += 1
            if self._polls % 25 == 0:  # twice a second: the counters, the commander's presence
                self._update_status()
                if self._reader is not None:
                    self._loop.check_commander()
            self._loop.on_poll(now)

    def _graph_ready(self) -> tuple[bool, str]:
        # A controller (a command publisher, the commander if one is named) is what a lockstep
        # run cannot do without; recorders are waited for by whoever sets hold_start.
        if self._sub_command.get_publisher_count() == 0:
            return False, 'no command publisher yet'
        return (True, '') if self._reader is None else self._arbiter.ready()

    def health(self) -> dict[str, int]:
        """The counters reported on ``/diagnostics``: blocks, lateness, fall-backs, refusals."""
        return self._loop.health()

    def _update_status(self) -> None:
        for name, value in self.health().items():
            self.status.set(name, value)

    def _start(self, now: float) -> None:
        self._loop.started = True
        self._pacing.wall_start = now
        self.get_logger().info('starting')
        if self._lockstep:
            self._loop.next_block()
            return
        if self._scheduling != 'none':
            self.get_logger().info(raise_priority(self._scheduling))
        if self._driver.paced:
            self._out.offset_ns = self.get_clock().now().nanoseconds
            self._pacing.watchdog.start(time.monotonic())
            self._paced_thread = threading.Thread(
                target=self._loop.read_paced, args=(self._lock, self._inbox.take),
                name='bench-driver-read', daemon=True)
            self._paced_thread.start()
            return
        # block 0 is computed before the clocks start: a first block that loads a compiled
        # kernel (0.3 s for the tube's) would otherwise put the bench 9 blocks behind (and
        # its stamps 0.3 s behind the wall clock)
        t_started = time.monotonic()
        out = self._step.compute(self._blocks.block)
        self._out.offset_ns = self.get_clock().now().nanoseconds
        self._pacing.start(time.monotonic())
        if out is not None:
            self._loop.emit(out, t_started)  # block 0 now, the next ones on the timer
        self._rt_timer = self.create_timer(self._clock_cfg.block_period,
                                           self._on_realtime_tick, clock=self._steady)

    def _on_look_again(self) -> None:
        self._look_timer.cancel()
        self._on_realtime_tick()

    def _on_realtime_tick(self) -> None:
        if self.failed or self._blocks.finished:
            return  # after "run complete" nothing is driven: no watchdog, no lateness
        self._inbox.take()  # what arrived while this tick waited counts as heard
        if self._loop.tick(time.monotonic()) == LOOK_AGAIN:
            self._look_timer.reset()
        else:
            self._look_timer.cancel()

    def publish_status(self) -> None:
        """Report on ``/diagnostics`` now, every counter (the block loop's sink calls it)."""
        self._update_status()
        self.status.publish()

    @property
    def finished(self) -> bool:
        """True once the configured duration has been simulated."""
        return self._blocks.finished

    @property
    def exit_requested(self) -> bool:
        """True (said once) when the run is complete and delivered: ``run_node`` then exits 0."""
        finished_at = self._loop.finished_at
        if not (self._exit_when_done and finished_at is not None):
            return False
        if self._exit_said:
            return True
        delivered = self._out.delivered()
        if not delivered and time.monotonic() - finished_at < DELIVERY_TIMEOUT:
            return False
        self._exit_said = True
        self.get_logger().info(
            ('the last blocks are delivered' if delivered else
             f'a subscriber has not acknowledged the last blocks within {DELIVERY_TIMEOUT:g} s')
            + ': exiting (exit_when_done; false keeps the bench up after its run)')
        return True


def main(args: list[str] | None = None) -> None:
    sys.exit(run_node(BenchNode, args))
