"""
Who may command the bench, and which of its commands apply (no ROS here).

One node: ``commander``, or the first node heard; a publisher's GID is named by the graph (one
not named within ``PENDING_TIMEOUT`` is dropped). The first answer to a block applies; a later
one, or one to an older block, is a duplicate (docs/SAFETY.md, "Who may command the rig").
"""

from __future__ import annotations

from typing import Any
from typing import Callable

PENDING_TIMEOUT = 5.0  # s wall: how long a command of a publisher the graph cannot name waits
PENDING_MAX = 100  # commands held per such publisher
ACCEPTED = 'accepted'
NOT_COMMANDER = 'not the commander'
DUPLICATE = 'duplicate answer'


class CommandArbiter:
    """
    The commander claim, the publishers' names, the held commands and the answered blocks;
    ``publishers()`` gives GID (16 bytes) -> node name (None: not named yet) from the graph.
    """

    def __init__(self, commander: str | None, block_size: int,
                 publishers: Callable[[], dict[bytes, str | None]], log: Any) -> None:
        self.commander = commander
        self.block_size = block_size
        self._publishers = publishers
        self._log = log
        self.senders: dict[bytes, str | None] = {}
        self.commands_ignored = 0  # from a node other than the commander
        self.commands_unidentified = 0  # from a publisher the graph did not name in time
        self.duplicate_answers = 0  # a second answer to a block already answered
        self.pending: dict[bytes, list[tuple[float, Any]]] = {}
        self._commander_gid: bytes | None = None
        self.warned: set[bytes | None] = set()  # publishers warned of, once each
        self._last_answer = -1  # last_index of the newest block answer applied
        self._present = False

    def refresh(self) -> None:
        """Read the publishers' names from the graph again."""
        self.senders = self._publishers()

    def route(self, gid: bytes, payload: Any, now: float) -> str | None:
        """The node name of a tagged command's publisher, or None: held until the graph names it."""
        queue = self.pending.get(gid)
        if queue is None:
            sender = self.senders.get(gid)
            if sender is None:
                self.refresh()
                sender = self.senders.get(gid)
            if sender is not None:
                return sender
            queue = self.pending[gid] = []
        queue.append((now, payload))
        if len(queue) > PENDING_MAX:
            queue.pop(0)
            self.commands_unidentified += 1
        return None

    def flush(self, now: float) -> list[tuple[Any, str, bytes]]:
        """The held commands whose publisher is named now, (payload, sender, gid); drops the old."""
        self.refresh()
        ready = []
        for gid in list(self.pending):
            queue = self.pending[gid]
            sender = self.senders.get(gid)
            if sender is not None:
                del self.pending[gid]
                ready += [(payload, sender, gid) for _, payload in queue]
                continue
            while queue and now - queue[0][0] > PENDING_TIMEOUT:
                queue.pop(0)
                self.commands_unidentified += 1
                self._warn_once(
                    gid, f'command from a publisher the graph has not named within '
                    f'{PENDING_TIMEOUT:g} s: ignored, and its further ones counted '
                    f'({self.commands_unidentified} so far)')
            if not queue:
                del self.pending[gid]
        return ready

    def judge(self, last_index: int, sender: str | None, gid: bytes | None,
              first_index: int) -> str:
        """
        :data:`ACCEPTED`, :data:`NOT_COMMANDER` or :data:`DUPLICATE`, before the block from
        ``first_index``; a ``sender`` of None (no publisher identity here) is accepted.
        """
        if not self._accept_sender(sender, gid):
            return NOT_COMMANDER
        ends_block = (last_index + 1) % self.block_size == 0
        if ends_block and last_index < first_index:
            if last_index <= self._last_answer:
                self.duplicate_answers += 1
                self._log.warning(
                    f'command answering block {last_index // self.block_size} '
                    f'(last_index {last_index}) after an answer to it or a later block: '
                    f'dropped, the first answer applies ({self.duplicate_answers} duplicate(s) '
                    'so far)', throttle_duration_sec=1.0)
                return DUPLICATE
            self._last_answer = last_index
        return ACCEPTED

    def ready(self) -> tuple[bool, str]:
        """Whether the graph names the commander (or, unclaimed, any command publisher)."""
        self.refresh()
        names = set(self.senders.values())
        if self.commander is not None:
            return self.commander in names, f'no command publisher named {self.commander} yet'
        return bool(names - {None}), 'the graph has not named the command publisher yet'

    def commander_left(self) -> bool:
        """True once when the commander's publisher has left the graph."""
        if self.commander is None:
            return False
        self.refresh()
        present = self.commander in self.senders.values()
        left = self._present and not present
        self._present = present
        return left

    def _warn_once(self, gid: bytes | None, message: str) -> None:
        if gid not in self.warned:
            self.warned.add(gid)
            self._log.warning(message)

    def _accept_sender(self, sender: str | None, gid: bytes | None) -> bool:
        if sender is None:
            return True  # no publisher identity here (said at start)
        if self.commander is None:
            # a warning: whoever publishes command first on the domain takes the bench
            # (de_run names its controller; a bench started alone has only this)
            self.commander = sender
            self._log.warning(
                f'commander: {sender}, the first node heard (set parameter commander to name '
                'it); commands from any other node are ignored and counted')
        if sender != self.commander:
            self.commands_ignored += 1
            self._warn_once(
                gid, f'command from {sender} ignored: this bench takes commands from '
                f'{self.commander} only (parameter commander); that publisher\'s further '
                f'commands are counted, not logged ({self.commands_ignored} ignored so far)')
            return False
        if gid != self._commander_gid:
            previous, self._commander_gid = self._commander_gid, gid
            if previous is not None and previous in self.senders:
                self._warn_once(
                    gid, f'a second publisher of command in {sender} (two nodes of that name, '
                    'or a restart the graph has not noticed yet): the first answer to each '
                    'block applies, later ones are counted as duplicates')
            elif previous is not None:
                self._log.info(f'{sender} commands again (a new publisher: restarted)')
        return True
