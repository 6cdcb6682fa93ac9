"""
The real-time bench's command watchdog: when the controller is silent, not the bench late.

The bench commands 0 V itself when its commander has been silent for ``command_timeout``
(bench_node's module docstring). Silent means: a block went out and no command came after it.
The silence is therefore timed from the first block published after the last accepted
command, not from that command: a bench that is late by itself (its process starved, its timer
fired late) has published nothing to answer, and on the tick that finds it late the answers to
its last blocks may still wait in its own queue behind that tick. Timed from the command,
every lateness of the bench's own beyond half a block tripped the watchdog and put 0 V on the
actuator for a block (issue 23: 8 trips in 120 s of a real-time tube run on 2 cores, 3 with
nothing else running). A tick that finds the bench ``late`` blocks behind grants that lateness
as extra time, up to ``MAX_LATE_GRANT`` blocks, so a dead controller beside a bench that
cannot keep up still trips within that many blocks more.
"""

from __future__ import annotations

import dataclasses

MAX_LATE_GRANT = 3  # blocks of the bench's own lateness granted to the controller, at most


@dataclasses.dataclass
class CommandWatchdog:
    """
    Decides when the commander is silent (module docstring). Times in s of one monotonic clock.

    :param timeout: ``command_timeout``, s, > 0.
    :param block_period: the bench's block period, s, > 0.
    """

    timeout: float
    block_period: float
    unanswered_since: float | None = None  # the first block published after the last command

    def command_accepted(self) -> None:
        """The commander answered: nothing is unanswered."""
        self.unanswered_since = None

    def block_published(self, now: float) -> None:
        """A block went out at ``now``; the first after the last command starts the silence."""
        if self.unanswered_since is None:
            self.unanswered_since = now

    def silent(self, now: float, late: int = 1) -> bool:
        """
        True when the commander has been silent past the timeout.

        :param now: the time of the tick.
        :param late: blocks due at this tick (1: on time; more: the bench is behind).
        """
        if self.unanswered_since is None:
            return False
        grant = min(max(late - 1, 0), MAX_LATE_GRANT) * self.block_period
        return now - self.unanswered_since > self.timeout + grant
