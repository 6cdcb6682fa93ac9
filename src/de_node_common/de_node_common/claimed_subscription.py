"""
A subscription that hands on only the messages of the stream's claimed publisher.

Each message is taken with its publisher's GID (:class:`PublisherTaggedReader`; a raw
subscription is the doorbell), the GID named by the graph and judged by a
:class:`SourceClaim`; an unnamed GID's messages wait up to ``HOLD_TIMEOUT``. Without GIDs
(another rmw) every message is taken, said at start.
"""

from __future__ import annotations

import time
from typing import Callable

from rclpy.clock import Clock
from rclpy.clock import ClockType
from rclpy.node import Node
from rclpy.serialization import deserialize_message

from de_node_common.publisher_tagged_reader import PublisherTaggedReader
from de_node_common.publisher_tagged_reader import qualified_node_name
from de_node_common.params import NodeParameterError
from de_node_common.source_claim import SourceClaim
from de_node_common.status import NodeStatus

HOLD_TIMEOUT = 5.0  # s wall: how long a message of a publisher the graph cannot name waits
HOLD_MAX = 100  # messages held per such publisher
RETRY_PERIOD = 0.0005  # s: the tagged reader can lag the doorbell (two readers, one sample)


class ClaimedSubscription:
    """
    ``topic`` from the ``claimed`` node only ('': the first heard) to ``callback``; ``status``
    counts ``<topic>_ignored`` and ``<topic>_unidentified``; NodeParameterError for a bad name.
    """

    def __init__(self, node: Node, msg_type, topic: str, callback: Callable, qos, *,
                 claimed: str, parameter: str, status: NodeStatus) -> None:
        self._node, self._type, self._callback = node, msg_type, callback
        self._status = status
        try:
            name = (qualified_node_name(claimed, node.get_namespace(), parameter) if claimed
                    else None)
        except ValueError as err:
            raise NodeParameterError(str(err)) from None
        self.claim = SourceClaim(topic, name, parameter)
        self._topic = node.resolve_topic_name(topic)
        self._names: dict[bytes, str | None] = {}
        self._held: dict[bytes, list[tuple[float, bytes]]] = {}
        self._doorbells = self._taken = 0
        self._lag_since: float | None = None
        try:
            self._reader: PublisherTaggedReader | None = PublisherTaggedReader(
                node, topic, msg_type)
        except (OSError, AttributeError, TypeError) as err:
            self._reader = None
            node.get_logger().warning(f'the publisher of {topic} cannot be identified here '
                                      f'({err}): messages of every publisher are taken')
            self.subscription = node.create_subscription(msg_type, topic, callback, qos)
            return
        self.subscription = node.create_subscription(msg_type, topic, self._on_doorbell, qos,
                                                     raw=True)
        steady = Clock(clock_type=ClockType.STEADY_TIME)
        self._retry = node.create_timer(RETRY_PERIOD, self._take, clock=steady)
        self._retry.cancel()
        self._retry_armed = False
        self._flush = node.create_timer(0.05, self._flush_held, clock=steady)
        self._flush.cancel()

    def _on_doorbell(self, raw: bytes) -> None:
        if self._reader is None:  # the tagged reader failed: the message itself, as it is
            self._callback(deserialize_message(raw, self._type))
            return
        self._doorbells += 1
        self._take()

    def _take(self) -> None:
        if self._reader is None:
            return
        try:
            tagged = self._reader.take()
        except OSError as err:
            self._node.get_logger().error(f'the tagged reader of {self._topic} failed ({err}): '
                                          'from now on messages of every publisher are taken')
            self._reader.close()
            self._reader = None
            self._retry.cancel()
            return
        for gid, raw in tagged:
            self._taken += 1
            self._route(gid, raw)
        if self._taken >= self._doorbells:
            self._doorbells = self._taken  # the doorbell's history may drop some
            self._lag_since = None
            if self._retry_armed:
                self._retry.cancel()
                self._retry_armed = False
        elif self._lag_since is None:
            self._lag_since = time.monotonic()
            self._retry.reset()
            self._retry_armed = True
        elif time.monotonic() - self._lag_since > 0.05:
            self._taken = self._doorbells  # it reached the doorbell only (matched earlier)

    def _refresh_names(self) -> None:
        names = {}
        for info in self._node.get_publishers_info_by_topic(self._topic):
            known = info.node_name and info.node_name != '_NODE_NAME_UNKNOWN_'
            names[bytes(info.endpoint_gid[:16])] = (
                info.node_namespace.rstrip('/') + '/' + info.node_name if known else None)
        self._names = names

    def _route(self, gid: bytes, raw: bytes) -> None:
        held = self._held.get(gid)
        if held is None:
            sender = self._names.get(gid)
            if sender is None:
                self._refresh_names()
                sender = self._names.get(gid)
            if sender is not None:
                self._deliver(sender, raw)
                return
            held = self._held[gid] = []
            self._flush.reset()
        held.append((time.monotonic(), raw))
        if len(held) > HOLD_MAX:
            held.pop(0)
            self._ignored('unidentified', '')

    def _deliver(self, sender: str, raw: bytes) -> None:
        taken, warning = self.claim.decide(sender)
        if taken:
            if warning:
                self._node.get_logger().warning(warning)
            self._callback(deserialize_message(raw, self._type))
        else:
            self._ignored('ignored', warning)

    def _ignored(self, kind: str, warning: str) -> None:
        """Count a message not taken; warn (the first of a publisher in full, then throttled)."""
        what = self.claim.what
        n = self._status.count(f'{what}_{kind}', warning)
        if warning:
            self._node.get_logger().warning(warning)
        else:
            self._node.get_logger().warning(
                f'{what}: {n} message(s) {kind}, taken from {self.claim.claimed} only',
                throttle_duration_sec=2.0)

    def _flush_held(self) -> None:
        """Held messages on once their publisher is named, dropped after HOLD_TIMEOUT."""
        self._refresh_names()
        now = time.monotonic()
        for gid in list(self._held):
            held, sender = self._held[gid], self._names.get(gid)
            if sender is not None:
                del self._held[gid]
                for _, raw in held:
                    self._deliver(sender, raw)
                continue
            while held and now - held[0][0] > HOLD_TIMEOUT:
                held.pop(0)
                self._ignored('unidentified', f'{self._topic}: a message of a publisher '
                                 f'the graph has not named within {HOLD_TIMEOUT:g} s dropped')
            if not held:
                del self._held[gid]
        if not self._held:
            self._flush.cancel()

    def close(self) -> None:
        """Finalise the tagged reader (before the node is destroyed); idempotent."""
        if self._reader is not None:
            self._reader.close()
