"""
The bench's block step: the command in force and the load through a driver, to one block (no ROS).

A user's driver and our models (:class:`~de_hw_sim.driver.ModelDriver`) take the same step: the
command clipped to ``rated_voltage``, the load in the model's range, the safe command (0 V), the
counters; a non-finite block is simulated again at 0 V and no load, else the step fails.
"""

from __future__ import annotations

import math
import time
from typing import Any
from typing import Iterator

from de_node_common.codes import MODE_VOLTAGE
from de_node_common.codes import SAFE_LAST_INDEX
import numpy as np

from de_hw_sim.bench_model import BenchModelError
from de_hw_sim.bench_model import BlockOutput
from de_hw_sim.bench_model import Command
from de_hw_sim.models import clip_to_rating
from de_hw_sim.models import non_finite
from de_hw_sim.watchdog import CommandWatchdog

TIMEOUT_LOG_PERIOD = 30.0  # s wall between two lockstep-timeout warnings (each with the count)


class BenchStep:
    """
    One bench's command, load, safe state, counters and blocks, through ``driver``; a command
    heard feeds ``watchdog``; ``rated_voltage``: the terminal's bound, V; ``command_limit``: the
    largest VOLTAGE command magnitude applied, V (the rating less the probe that rides on top;
    None: the rating); ``name`` (the transducer) for log lines.
    """

    def __init__(self, driver: Any, watchdog: CommandWatchdog, *, block_size: int,
                 rated_voltage: float, unmeasured: frozenset[str], name: str,
                 log: Any, command_limit: float | None = None) -> None:
        self.driver = driver
        self.model = getattr(driver, 'model', driver)
        self.watchdog = watchdog
        self.block_size = block_size
        self.rated_voltage = rated_voltage
        self.command_limit = rated_voltage if command_limit is None else command_limit
        self.unmeasured = unmeasured
        self.name = name
        self.load_range = getattr(self.model, 'load_range', (-math.inf, math.inf))
        self._sets_load = callable(getattr(driver, 'set_load', None))
        self._log = log
        self.command = Command()
        self.load_force = 0.0  # N
        self.safe = False  # the safe command (0 V) of the watchdog or of a lockstep stop holds
        self.failed = False  # the model could not give a finite block: nothing more published
        self.output_safe = False  # the terminal was seen at 0 V on the way out
        self.safe_blocks = 0  # blocks simulated under the safe command
        self.timeouts = 0
        self.safe_stops = 0  # lockstep: 0 V after safe_after_timeouts timeouts in a row
        self.model_refusals = 0  # blocks whose command or load the model refused
        self.commands_clipped = 0  # VOLTAGE commands beyond command_limit
        self.loads_refused = 0  # load forces outside the model's range or not finite
        self.protection_events = 0  # over-voltage protection trips of the power stage
        self._quiet_timeouts = 0  # lockstep timeouts since the last accepted command

    def on_load(self, force: float) -> bool:
        """Take a load force, N; False (counted, the last one kept) outside the model's range."""
        low, high = self.load_range
        if not (math.isfinite(force) and low <= force <= high):
            self.loads_refused += 1
            self._log.warning(
                f'load: refused {force:g} N (not finite, or outside the '
                f'{self.name} model\'s {low:.4g} .. {high:g} N); keeping '
                f'{self.load_force:g} N ({self.loads_refused} refused so far)',
                throttle_duration_sec=1.0)
            return False
        self.load_force = force
        return True

    def on_command(self, msg: Any, sender: str | None, now: float) -> None:
        """Apply an accepted command (an ``ActuatorCommand``'s fields) from the next block on."""
        if msg.last_index == SAFE_LAST_INDEX:
            self._log.info(
                f'{sender or "the controller"} stops: it commands the safe output '
                f'({msg.voltage:g} V) and nothing after it')
        self.watchdog.heard(now)
        self._quiet_timeouts = 0
        if self.safe:
            self.safe = False
            self._log.info(
                'commands are back: the safe command is released '
                f'({self.watchdog.trips + self.safe_stops} fall-back(s) so far, said at most '
                'once a second)', throttle_duration_sec=1.0)
        try:
            command = Command(
                mode=msg.mode, voltage=msg.voltage, power=msg.power,
                peak_current=msg.peak_current)
        except BenchModelError as err:
            self._log.warning(
                f'command: rejected ({err}); holding the last command',
                throttle_duration_sec=1.0)
            return
        self.command, clipped = clip_to_rating(command, self.command_limit)
        if clipped:
            self.commands_clipped += 1
            probe = self.rated_voltage - self.command_limit
            self._log.warning(
                f'command {msg.voltage:g} V is beyond the {self.command_limit:g} V the {self.name} '
                f'takes (rated {self.rated_voltage:g} V at the terminal'
                + (f', less the {probe:g} V probe' if probe > 0.0 else '')
                + f'): clipped to {self.command.voltage:g} V '
                f'({self.commands_clipped} clipped so far)', throttle_duration_sec=1.0)

    def command_safe(self) -> None:
        """The safe command (0 V) from the next block on, until a command releases it."""
        self.safe = True
        self.command = Command(mode=MODE_VOLTAGE, voltage=0.0)

    def trip(self, now: float) -> None:
        """The watchdog tripped at ``now``: the safe command, said at most once a second."""
        self.command_safe()
        self._log.error(
            f'no command for {self.watchdog.silence(now) * 1e3:.0f} ms (limit '
            f'{self.watchdog.timeout * 1e3:.0f} ms): commanding 0 V until a command arrives '
            f'({self.watchdog.trips} watchdog trip(s) so far, said at most once a second)',
            throttle_duration_sec=1.0)

    def on_lockstep_timeout(self, block: int, timeout: float, safe_after: int) -> None:
        """No answer to ``block`` within ``timeout`` s: hold, or 0 V at the ``safe_after``-th."""
        self.timeouts += 1
        self._quiet_timeouts += 1
        if self._quiet_timeouts >= safe_after and not self.safe:
            self.command_safe()
            self.safe_stops += 1
            self._log.error(
                f'no command for {self._quiet_timeouts} lockstep timeouts in a row '
                f'(block {block}): commanding 0 V until a command arrives')
            return
        # One line with the count, not one per block: a graph that never answers
        # (no estimate, no controller) times out on every block.
        self._log.warning(
            f'no command answered block {block} within {timeout:g} s: '
            + ('0 V held' if self.safe else 'holding the last command')
            + f' ({self.timeouts} lockstep timeout(s) so far, said at most every '
            f'{TIMEOUT_LOG_PERIOD:g} s)', throttle_duration_sec=TIMEOUT_LOG_PERIOD)

    def simulate(self, command: Command, load_force: float) -> BlockOutput:
        """One block of the driver; a block with a non-finite value is a BenchModelError."""
        driver = self.driver
        driver.write(command)
        if self._sets_load:
            driver.set_load(load_force)
        out = driver.read_block(self.block_size)
        bad = non_finite(out, self.unmeasured)
        if bad:
            msg = f'non-finite {", ".join(bad)}'
            raise BenchModelError(msg)
        return out

    def compute(self, block: int) -> BlockOutput | None:
        """Block ``block`` under the command in force (0 V and no load if the model refuses)."""
        try:
            return self.simulate(self.command, self.load_force)
        except BenchModelError as err:
            # said at most once a second with the count (a POWER command to the tube is
            # refused at every block it is held)
            self.model_refusals += 1
            self._log.error(
                f'block {block}: the model refused the command or load ({err}); '
                f'applying 0 V and no load instead ({self.model_refusals} block(s) so far)',
                throttle_duration_sec=1.0)
            self.command = Command()
            self.load_force = 0.0
        try:
            return self.simulate(self.command, 0.0)
        except BenchModelError as again:
            self.failed = True
            self._log.fatal(
                f'block {block}: the model fails at 0 V and no load too '
                f'({again}): the bench stops publishing')
            return None

    def published(self, block: int) -> None:
        """Count block ``block`` as published: the safe blocks, the protection trips (said)."""
        trips = getattr(self.model, 'protection_events', 0)
        if trips > self.protection_events:
            self.protection_events = trips
            self._log.warning(
                f'block {block}: over-voltage protection: the field energy or '
                'v_p is beyond the cut-off, the power stage discharges whatever the command '
                f'({trips} trip(s) so far)', throttle_duration_sec=1.0)
        if self.safe:
            self.safe_blocks += 1

    def close(self) -> bool:
        """The driver to its safe output and closed, once; False if it failed (said)."""
        driver, self.driver = self.driver, None
        try:
            driver.safe()
            driver.close()
        except Exception as err:  # a user's driver: say it, and go on shutting down
            self._log.error(f'driver: safe()/close() failed on shutdown: {err}')
            return False
        return True

    def to_safe_output(self) -> None:
        """The safe command in force and the driver put to its safe output, now."""
        self.command_safe()
        self.driver.safe()

    def blocks_until_safe(self, reason: str, level: float,
                          most: int) -> Iterator[tuple[float, BlockOutput]]:
        """(start time, block) under the command until one's mean is within ``level`` V of 0."""
        for _ in range(most):
            if self.failed:
                return
            t_started = time.monotonic()
            try:
                out = self.simulate(self.command, self.load_force)
            except Exception as err:  # a model or a user's driver: the stop goes on
                self._log.error(f'{reason}: a block at 0 V failed ({err})')
                return
            yield t_started, out
            if abs(float(np.mean(out.voltage))) <= level:
                self.output_safe = True
                return
