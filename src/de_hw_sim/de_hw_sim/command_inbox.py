"""
The bench's commands in: a raw subscription rings, a publisher-tagged reader names the sender.

Commands are taken with their publisher's GID (rclpy does not pass it on), or, where no GID is
available, from the raw subscription, every publisher's. In lockstep a command the doorbell
rang for that the tagged reader lacks is looked for every ``RETRY_PERIOD``.
"""

from __future__ import annotations

import threading
import time
from typing import Callable

from de_interfaces.msg import ActuatorCommand
from rclpy.clock import Clock
from rclpy.clock import ClockType
from rclpy.serialization import deserialize_message

from de_hw_sim.command_arbiter import CommandArbiter

RETRY_PERIOD = 0.0005  # s wall: the tagged reader can lag the doorbell by microseconds
RETRY_MAX = 0.05  # s wall: a lag this long was a sample that reached the doorbell only


def command_publishers(node, topic: str) -> dict[bytes, str | None]:
    """GID (16 bytes) -> node name (None: not named yet) of every publisher of ``topic``."""
    names = {}
    for info in node.get_publishers_info_by_topic(topic):
        name = info.node_name
        known = name and name != '_NODE_NAME_UNKNOWN_'
        names[bytes(info.endpoint_gid[:16])] = (
            info.node_namespace.rstrip('/') + '/' + name if known else None)
    return names


class CommandInbox:
    """A bench's commands from ``reader`` (None: none) to ``deliver(msg, sender, gid)``."""

    def __init__(self, node, reader, arbiter: CommandArbiter,
                 deliver: Callable, lock: threading.Lock, lockstep: bool) -> None:
        self.reader = reader
        self._arbiter, self._deliver, self._lock = arbiter, deliver, lock
        self._lockstep = lockstep
        self._log = node.get_logger()
        self._doorbells = self._taken = 0
        self._lag_since: float | None = None
        self._retry = node.create_timer(RETRY_PERIOD, self._on_retry,
                                        clock=Clock(clock_type=ClockType.STEADY_TIME))
        self._retry.cancel()
        self._retry_armed = False

    def on_doorbell(self, raw: bytes) -> None:
        """A command arrived: take it (and any others) from the tagged reader."""
        with self._lock:
            if self.reader is None:  # no publisher identity: the message, sender unknown
                self._deliver(deserialize_message(raw, ActuatorCommand), None, None)
                return
            self._doorbells += 1
            self.take()

    def _on_retry(self) -> None:
        with self._lock:
            if self._lag_since is not None and time.monotonic() - self._lag_since > RETRY_MAX:
                self._taken = self._doorbells  # it reached the doorbell only (matched earlier)
            self.take()

    def take(self) -> None:
        """Hand on every command the tagged reader holds (nothing without a reader)."""
        if self.reader is None:
            return
        try:
            tagged = self.reader.take()
        except OSError as err:
            self._log.error(
                f'the tagged command reader failed ({err}): from now on commands from every '
                'publisher are taken')
            self.close()
            return
        for gid, raw in tagged:
            self._taken += 1
            sender = self._arbiter.route(gid, raw, time.monotonic())
            if sender is not None:
                self._deliver(deserialize_message(raw, ActuatorCommand), sender, gid)
        if not self._lockstep:
            return  # real time: every tick takes what waits; a lag costs at most a block
        if self._taken >= self._doorbells:
            self._doorbells = self._taken  # the doorbell's shallower history may drop some
            self._lag_since = None
            if self._retry_armed:
                self._retry.cancel()
                self._retry_armed = False
        elif not self._retry_armed:
            self._lag_since = time.monotonic()
            self._retry.reset()
            self._retry_armed = True

    def flush(self, now: float) -> None:
        """Hand on the held commands whose publisher the graph names now."""
        if self._arbiter.pending:
            for raw, sender, gid in self._arbiter.flush(now):
                self._deliver(deserialize_message(raw, ActuatorCommand), sender, gid)

    def close(self) -> None:
        """Finalise the tagged reader (it lives on the node's rcl node)."""
        if self.reader is not None:
            self.reader.close()
            self.reader = None
