"""
Which publisher may feed an input stream: one claimed node, every other ignored (no rclpy).

The claimed node is the one named, else the first heard (warned); by node name, so a
restarted one is taken again. Others' messages are ignored and counted, warned once each.
"""

from __future__ import annotations


class SourceClaim:
    """The claimed publisher of stream ``what`` (a full name, or None: the first heard)."""

    def __init__(self, what: str, claimed: str | None, parameter: str) -> None:
        self.what = what
        self.claimed = claimed
        self.parameter = parameter
        self.ignored = 0
        self._warned: set[str] = set()

    def decide(self, sender: str) -> tuple[bool, str]:
        """Whether ``sender``'s message is taken, and a warning to log ('' none)."""
        if self.claimed is None:
            self.claimed = sender
            return True, (f'{self.what}: from {sender}, the first node heard (set parameter '
                          f'{self.parameter} to name it); any other node\'s are ignored and '
                          'counted')
        if sender == self.claimed:
            return True, ''
        self.ignored += 1
        if sender in self._warned:
            return False, ''
        self._warned.add(sender)
        return False, (f'{self.what} from {sender} ignored: taken from {self.claimed} only '
                       f'(parameter {self.parameter}); its further ones are counted, not logged')
