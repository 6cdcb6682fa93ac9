"""
What the command-line tools share: the one-line failure, outputs not overwritten without
``--force``, progress lines, the command as run, and the JSON they write.
"""

from __future__ import annotations

from collections.abc import Iterable
import json
from pathlib import Path
import sys
from typing import Callable


def fail(prog: str, error: object) -> int:
    """Print ``PROG: error: ERROR`` on stderr; returns 1, the tool's exit status."""
    print(f'{prog}: error: {error}', file=sys.stderr)
    return 1


def refuse_existing(paths: Iterable[Path | None], force: bool) -> None:
    """
    Refuse to overwrite: the first of ``paths`` that exists, unless ``force``.

    :param paths: the outputs (None: not asked for).
    :raises FileExistsError: with ``PATH exists (use --force to overwrite)``.
    """
    for path in paths:
        if path is not None and path.exists() and not force:
            raise FileExistsError(f'{path} exists (use --force to overwrite)')


def progress(quiet: bool) -> Callable[[str], None]:
    """The progress printer of a tool: each line flushed at once, none with ``--quiet``."""
    if quiet:
        return lambda line: None
    return lambda line: print(line, flush=True)


def command_line(prog: str, argv: list[str] | None) -> list[str]:
    """The command as run: ``prog`` and its arguments (``argv``, or the process's)."""
    return [prog, *(sys.argv[1:] if argv is None else argv)]


def write_json(path: Path, document: object) -> Path:
    """Write ``document`` as indented JSON with a final newline; returns ``path``."""
    path.write_text(json.dumps(document, indent=2) + '\n')
    return path
