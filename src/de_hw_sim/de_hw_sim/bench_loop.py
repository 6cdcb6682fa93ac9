"""
The bench's events to blocks: a command heard, a poll, a real-time tick, a paced read (no ROS).

Lockstep: the answer to the last block steps the next; a poll ``timeout`` s without it holds or
commands 0 V (:meth:`BenchStep.on_lockstep_timeout`). Real time: a tick simulates the blocks
due (:class:`RealtimePacing`); a paced driver's reads run in a thread, judged under a lock.
"""

from __future__ import annotations

import threading
import time
from typing import Any
from typing import Callable

from de_node_common.codes import MODE_VOLTAGE
from de_node_common.codes import SAFE_LAST_INDEX

from de_hw_sim.bench_model import BlockOutput
from de_hw_sim.bench_step import BenchStep
from de_hw_sim.command_arbiter import ACCEPTED
from de_hw_sim.command_arbiter import CommandArbiter
from de_hw_sim.lockstep import BlockClock
from de_hw_sim.lockstep import BlockClockConfig
from de_hw_sim.lockstep import BlockTiming
from de_hw_sim.models import non_finite
from de_hw_sim.pacing import CATCH_UP_MAX
from de_hw_sim.pacing import LOOK_AGAIN_PERIOD
from de_hw_sim.pacing import RealtimePacing
from de_hw_sim.watchdog import LOOK_AGAIN
from de_hw_sim.watchdog import TRIP

SHUTDOWN_BLOCKS_MAX = 50  # blocks the bench runs at 0 V on its way out, at most
SAFE_LEVEL = 0.05  # of rated_voltage: the block mean at which the output counts as safe
RUN_COMPLETE_COUNTS = ('commands_ignored', 'model_refusals', 'commands_unidentified',
                       'duplicate_answers', 'commands_clipped', 'loads_refused', 'safe_stops',
                       'watchdog_trips', 'safe_blocks', 'blocks_late')
# The reported counters that are a fall-back mid-run but the stop itself after a clean stop.
STOP_COUNTS = ('watchdog_trips', 'safe_blocks', 'safe_stops', 'lockstep_timeouts')


class CleanStops:
    """
    The reported fall-back counters less what came during a clean stop: from the commander's
    safe command (``last_index`` ``SAFE_LAST_INDEX``: 0 V and nothing after it) or the bench's
    own stop (:meth:`BenchLoop.to_safe_output`) until the next command, the watchdog's trip and
    the blocks at 0 V are the stop that was asked for, not a fall-back: ``stopped_blocks``.
    A trip while commands still come (mid-run) is counted as ever.
    """

    def __init__(self) -> None:
        self.since: dict[str, int] | None = None  # the raw counters when this stop began
        self.excused = dict.fromkeys(STOP_COUNTS, 0)  # what earlier stops counted
        self.stopped_blocks = 0  # blocks published during earlier stops

    def begin(self, raw: dict[str, int]) -> None:
        """A clean stop begins (a second begin during one changes nothing)."""
        if self.since is None:
            self.since = {name: raw[name] for name in (*STOP_COUNTS, 'blocks')}

    def end(self, raw: dict[str, int]) -> None:
        """A command after a stop: what follows counts again."""
        if self.since is not None:
            for name in STOP_COUNTS:
                self.excused[name] += raw[name] - self.since[name]
            self.stopped_blocks += raw['blocks'] - self.since['blocks']
            self.since = None

    def report(self, raw: dict[str, int]) -> dict[str, int]:
        """``raw`` with the stops' counts taken out of :data:`STOP_COUNTS` (``stopped_blocks``)."""
        now = {name: 0 for name in (*STOP_COUNTS, 'blocks')} if self.since is None else {
            name: raw[name] - since for name, since in self.since.items()}
        out = dict(raw)
        for name in STOP_COUNTS:
            out[name] = raw[name] - self.excused[name] - now[name]
        stopped = self.stopped_blocks + now['blocks']
        if stopped:
            out['stopped_blocks'] = stopped
        return out


class BenchLoop:
    """
    A bench's block loop over its parts. ``sink`` publishes (``publish_clock(index)``,
    ``publish_block(out, first, last)``: a :class:`~de_hw_sim.block_publisher.BlockPublisher`);
    ``log`` is an rclpy-like logger; ``timeout`` (s) and ``safe_after`` are lockstep's.
    """

    def __init__(self, step: BenchStep, arbiter: CommandArbiter, pacing: RealtimePacing,
                 config: BlockClockConfig, sink: Any, log: Any, *,
                 publish_status: Callable[[], None], lockstep: bool, timeout: float,
                 safe_after: int) -> None:
        self.step, self.arbiter, self.pacing = step, arbiter, pacing
        self.config = config
        self.blocks = BlockClock(config)
        self._sink, self._log, self._publish_status = sink, log, publish_status
        self.lockstep, self.timeout, self.safe_after = lockstep, timeout, safe_after
        self.started = False
        self.finished_at: float | None = None  # monotonic time of "run complete"
        self.waiting_since = 0.0  # monotonic time the last block was published
        self.lost_blocks = 0  # blocks a paced source failed to deliver (0 for a model)
        self.timing: BlockTiming | None = None  # diagnostic, see BlockTiming
        self.paced_stop = threading.Event()
        self.stops = CleanStops()

    @property
    def finished(self) -> bool:
        """True once the configured duration has been simulated."""
        return self.blocks.finished

    def counts(self) -> dict[str, int]:
        """Every part's counters by name."""
        step, arbiter = self.step, self.arbiter
        return {'blocks_late': self.pacing.blocks_late,
                'watchdog_trips': self.pacing.watchdog.trips, 'safe_blocks': step.safe_blocks,
                'lost_blocks': self.lost_blocks, 'timeouts': step.timeouts,
                'safe_stops': step.safe_stops, 'commands_ignored': arbiter.commands_ignored,
                'commands_unidentified': arbiter.commands_unidentified,
                'duplicate_answers': arbiter.duplicate_answers,
                'commands_clipped': step.commands_clipped, 'loads_refused': step.loads_refused,
                'model_refusals': step.model_refusals,
                'protection_events': step.protection_events}

    def health(self) -> dict[str, int]:
        """
        The counters reported on ``/diagnostics``: blocks, lateness, fall-backs (less those of
        a clean stop, :class:`CleanStops`), refusals.
        """
        return self.stops.report(self._raw_health())

    def _raw_health(self) -> dict[str, int]:
        c = self.counts()
        counts = {'blocks': self.blocks.block, 'blocks_late': c['blocks_late'],
                  'watchdog_trips': c['watchdog_trips'], 'safe_blocks': c['safe_blocks'],
                  'lost_blocks': c['lost_blocks'], 'lockstep_timeouts': c['timeouts'],
                  'safe_stops': c['safe_stops']}
        for name in ('commands_ignored', 'commands_unidentified', 'duplicate_answers',
                     'commands_clipped', 'loads_refused', 'model_refusals',
                     'protection_events'):
            if c[name]:
                counts[name] = c[name]
        return counts

    def on_command(self, msg: Any, sender: str | None, gid: bytes | None) -> None:
        """A command (an ``ActuatorCommand``'s fields) from ``sender`` (None: unknown)."""
        if self.arbiter.judge(msg.last_index, sender, gid, self.blocks.first_index) != ACCEPTED:
            return
        if msg.last_index == SAFE_LAST_INDEX:
            self.stops.begin(self._raw_health())
        elif self.stops.since is not None:
            self.stops.end(self._raw_health())
        now = time.monotonic()
        if self.timing is not None:
            self.timing.answered.setdefault(msg.last_index, now)
        self.step.on_command(msg, sender, now)
        if self.lockstep and self.started and self.blocks.answers(msg.last_index):
            self.next_block()

    def on_poll(self, now: float) -> None:
        """Lockstep: no answer within ``timeout``: the next block under the step's decision."""
        if (self.lockstep and not self.blocks.finished and not self.step.failed
                and now - self.waiting_since > self.timeout):
            self.step.on_lockstep_timeout(self.blocks.block - 1, self.timeout, self.safe_after)
            self.next_block()

    def tick(self, now: float) -> str:
        """Real time: simulate the blocks due at ``now``; the watchdog's verdict."""
        verdict, behind = self.pacing.tick(now, self.blocks.block)
        if verdict == LOOK_AGAIN:
            # the bench itself was late: its own callbacks and the middleware's threads may
            # hold the command; simulate nothing until it has looked again (watchdog.py)
            return verdict
        if verdict == TRIP:
            self.step.trip(now)
        if behind > 1:
            self._log.warning(
                f'real time: {behind - 1} block(s) behind ({self.pacing.blocks_late} late '
                'block(s) so far, said at most once a second)', throttle_duration_sec=1.0)
        for _ in range(min(behind, CATCH_UP_MAX)):
            if self.blocks.finished or self.step.failed:
                break
            self.pacing.count_late(now, self.blocks.block)
            self.next_block()
        return verdict

    def read_paced(self, lock: threading.Lock, take_commands: Callable[[], None]) -> None:
        """A paced driver's thread: write the newest command, read, judge and publish (locked)."""
        driver = self.step.driver
        while not self.paced_stop.is_set():
            try:
                driver.write(self.step.command)
                out = driver.read_block(self.config.block_size)
            except Exception as err:  # the user's hardware: its failure ends the run, said
                with lock:
                    self.stop_paced(f'read_block failed ({err})')
                return
            read_at = time.monotonic()
            while True:
                with lock:
                    if self.paced_stop.is_set():
                        return
                    take_commands()
                    verdict = self._paced_block(read_at, out, time.monotonic())
                if verdict != LOOK_AGAIN:
                    break
                time.sleep(LOOK_AGAIN_PERIOD)  # the executor and the middleware run meanwhile

    def _paced_block(self, read_at: float, out: BlockOutput, now: float) -> str:
        verdict = self.pacing.judge_read(now, read_at)
        if verdict == LOOK_AGAIN:
            return verdict
        if verdict == TRIP:
            self.step.trip(now)
        bad = non_finite(out, self.step.unmeasured)
        if bad:
            self.stop_paced(f'a block with non-finite {", ".join(bad)}')
            return verdict
        self.pacing.count_late_read(now, read_at)
        self.lost_blocks = int(getattr(self.step.driver, 'lost_blocks', 0))
        self.emit(out, read_at)
        if self.blocks.finished:
            self.paced_stop.set()
            self.step.driver.safe()
        return verdict

    def stop_paced(self, why: str) -> None:
        """The paced driver failed (``why``): nothing more published, the driver made safe."""
        self.step.failed = True
        self.paced_stop.set()
        self._log.fatal(f'driver: {why}: the bench stops publishing; the driver is put '
                        'to the safe output')
        try:
            self.step.driver.safe()
        except Exception as err:  # the user's driver: said, nothing more to do
            self._log.fatal(f'driver: safe() failed too ({err})')

    def next_block(self) -> None:
        """Simulate and publish the next block (nothing after the end or a failure)."""
        if self.blocks.finished or self.step.failed:
            return
        t_started = time.monotonic()
        out = self.step.compute(self.blocks.block)
        if out is not None:
            self.emit(out, t_started)

    def emit(self, out: BlockOutput, t_started: float) -> None:
        """Publish one block (and /clock in lockstep); count it; say "run complete" at the end."""
        self.step.published(self.blocks.block)
        first, last = self.blocks.advance()
        if self.lockstep:
            self._sink.publish_clock(first + self.config.block_size)
        if self.timing is not None:
            self.timing.started[last] = t_started
            self.timing.published[last] = time.monotonic()
        self._sink.publish_block(out, first, last)
        self.waiting_since = time.monotonic()
        if not self.blocks.finished:
            return
        self.finished_at = self.waiting_since
        wall = self.waiting_since - self.pacing.wall_start
        sim = self.blocks.time_of(self.blocks.first_index)
        c = self.counts()
        counts = [f'{c["protection_events"]} over-voltage protection trip(s)'] if (
            c['protection_events']) else []
        counts += [f'{c[name]} {name.replace("_", " ")}' for name in RUN_COMPLETE_COUNTS
                   if c[name]]
        self._publish_status()
        self._log.info(
            f'run complete: {self.blocks.block} blocks, {sim:g} s sim in {wall:.2f} s wall '
            f'(real-time factor {sim / max(wall, 1e-9):.2g}), {c["timeouts"]} timeout(s)'
            + (f', {", ".join(counts)}' if counts else ''))

    def to_safe_output(self, reason: str) -> tuple[int, float]:
        """
        The safe command; before the end, its blocks until the terminal is within ``SAFE_LEVEL``
        of the rating from 0 V (at most ``SHUTDOWN_BLOCKS_MAX``): (blocks, that level in V).
        """
        self.stops.begin(self._raw_health())
        self.step.to_safe_output()
        level = SAFE_LEVEL * self.step.rated_voltage
        published = 0
        if not self.blocks.finished:  # a finished run publishes nothing after its end
            for t_started, out in self.step.blocks_until_safe(reason, level,
                                                              SHUTDOWN_BLOCKS_MAX):
                self.emit(out, t_started)
                published += 1
        return published, level

    def check_commander(self) -> None:
        """Say once when the commander's publisher leaves the graph, and what then holds."""
        if not self.arbiter.commander_left():
            return
        c = self.step.command
        held = (f'{c.voltage:g} V' if c.mode == MODE_VOLTAGE else
                f'power {c.power:+d} at {c.peak_current:g} A')
        self._log.warning(
            f'the commander {self.arbiter.commander} left the graph; its last command '
            f'({held}) holds until ' + ('the lockstep timeouts command 0 V' if self.lockstep
                                        else 'the watchdog commands 0 V'))
