"""
What the command-line tools share: the one-line failure, outputs not overwritten without
``--force`` and checked writable before the work, progress lines, the command as run, and the
JSON they write.
"""

from __future__ import annotations

from collections.abc import Iterable
import errno
import json
import os
from pathlib import Path
import sys
import tempfile
from typing import Callable


def fail(prog: str, error: object) -> int:
    """Print ``PROG: error: ERROR`` on stderr; returns 1, the tool's exit status."""
    print(f'{prog}: error: {error}', file=sys.stderr)
    return 1


def refuse_existing(paths: Iterable[Path | None], force: bool) -> None:
    """FileExistsError for the first of ``paths`` that exists, unless ``force``."""
    for path in paths:
        if path is not None and path.exists() and not force:
            raise FileExistsError(f'{path} exists (use --force to overwrite)')


def check_writable(path: Path | None) -> None:
    """OSError, before the work, for an output ``path`` that cannot be written."""
    if path is None:
        return
    if path.is_dir():
        raise IsADirectoryError(f'{path}: a directory, not a file to write')
    folder = path.parent if str(path.parent) else Path('.')
    if not folder.is_dir():
        raise FileNotFoundError(f'{path}: its folder {folder} does not exist')
    try:  # a file made and removed there: what a read-only mount or /proc refuses, even root
        with tempfile.TemporaryFile(dir=folder):
            pass
        if path.exists() and not os.access(path, os.W_OK):
            raise PermissionError(errno.EACCES, 'no permission to write the file')
    except OSError as err:
        raise PermissionError(f'{path}: cannot write there ({err.strerror or err})') from None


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
