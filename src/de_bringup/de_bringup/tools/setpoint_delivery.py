"""
Who has a setpoint ``de_setpoint`` sent (no rclpy here): the subscribers the graph shows, what
their acknowledgements say (:class:`Delivery`), and which controllers refused it
(:class:`Refusals`, from the :data:`REFUSED` count of their reports on ``/diagnostics``).
"""

from __future__ import annotations

import dataclasses

UNKNOWN_NODE = '_NODE_NAME_UNKNOWN_'  # rmw's name of a node not discovered yet
# s, the longest wait for the reliable subscribers' acknowledgements after the linger: with
# this process's 50 ms heartbeat they come within about 0.1 s; 3.5 s covers Fast DDS's default
# 3 s heartbeat too, where the tool's profile cannot apply (another profile of the user's).
ACK_TIMEOUT = 3.5
# The counter a controller's diagnostics count a refused setpoint in (de_controllers).
REFUSED = 'setpoint_refused'


@dataclasses.dataclass(frozen=True)
class Subscriber:
    """
    One subscription as the graph shows it: node, GID, ``reliable`` (acknowledges), ``durable``
    (transient-local), ``compatible`` (QoS matches the publisher's).
    """

    node: str
    gid: bytes
    reliable: bool
    durable: bool
    compatible: bool


def full_node_name(namespace: str, name: str) -> str:
    """``/ns/name`` from a namespace (``/`` for the root) and a node name."""
    return f'{namespace.rstrip("/")}/{name}'


def all_named(subs: list[Subscriber]) -> bool:
    """True when the graph names the node of every subscriber (not ``_NODE_NAME_UNKNOWN_``)."""
    return not any(UNKNOWN_NODE in s.node for s in subs)


def listing(names) -> str:
    """Node names, sorted, and how many subscribers the graph has not named yet."""
    named = sorted(n for n in names if UNKNOWN_NODE not in n)
    unnamed = sum(UNKNOWN_NODE in n for n in names)
    return ', '.join(named + ([f'{unnamed} node(s) not named in the graph yet'] if unnamed
                              else []))


def all_matched(subs: list[Subscriber], matched: int) -> bool:
    """True when every compatible subscriber seen is matched (and there is one)."""
    wanted = sum(s.compatible for s in subs)
    return wanted > 0 and matched >= wanted


@dataclasses.dataclass
class Delivery:
    """What became of one setpoint: node names by outcome."""

    received: set[str] = dataclasses.field(default_factory=set)
    unconfirmed: dict[str, str] = dataclasses.field(default_factory=dict)  # node -> why

    def judge(self, subs: list[Subscriber], sent_to: set[bytes], matched: bool,
              acked: bool) -> None:
        """
        Add one look after the send: ``subs`` seen now, ``sent_to`` the GIDs matched at the send,
        ``matched`` all compatible ones matched, ``acked`` all acknowledged.
        """
        for s in subs:
            why = None
            if not s.compatible:
                why = 'incompatible QoS, never connects'
            elif not s.reliable:
                why = 'best effort, cannot acknowledge'
            elif s.gid not in sent_to and not s.durable:
                why = 'volatile, joined after the send: not delivered'
            elif not matched:
                why = 'seen but not matched'
            elif not acked:
                why = f'no acknowledgement within {ACK_TIMEOUT:g} s'
            if why is None:
                self.received.add(s.node)
            else:
                self.unconfirmed.setdefault(s.node, why)
        for name in self.received:
            self.unconfirmed.pop(name, None)

    def left(self, seen: dict[bytes, Subscriber], now: list[Subscriber]) -> None:
        """Subscribers seen after the send that left the graph before confirming it."""
        present = {s.gid for s in now}
        for gid, s in seen.items():
            if gid not in present and s.node not in self.received:
                self.unconfirmed[s.node] = 'left the graph before it acknowledged'


class Refusals:
    """
    The receivers' :data:`REFUSED` counts before the send; who refused it since, and why. A node
    first heard after the send has no count before it: its report names a refusal only by its
    message, which leads with the reason counted since its last report.
    """

    def __init__(self) -> None:
        self.sent = False
        self.before: dict[str, int] = {}
        self.refused: dict[str, str] = {}  # node -> reason

    def heard(self, node: str, counts: dict[str, int], message: str, last: str = '') -> None:
        """
        One report of ``node`` on ``/diagnostics``: its counters, its message and the last
        refusal's reason it carries (``last_reason``), which names a refusal whose own report
        this reader missed.
        """
        count = counts.get(REFUSED, 0)
        if not self.sent:
            self.before[node] = count
            return
        prefix = f'{REFUSED}: '
        if node not in self.before:
            self.before[node] = count
            if message.startswith(prefix):
                self.refused[node] = message.removeprefix(prefix)
        elif count > self.before[node]:
            said = message if message.startswith(prefix) else last
            self.refused[node] = (said.removeprefix(prefix) if said.startswith(prefix)
                                  else f'{REFUSED} {count}: see its /diagnostics (de_diag)')
