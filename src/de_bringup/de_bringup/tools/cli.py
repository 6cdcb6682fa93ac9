"""
What the command-line tools share: their parser and its ``--namespace`` check, the one-line
failure, outputs not overwritten without ``--force`` and checked writable before the work,
progress lines, the command as run, the JSON they write, and a number option's parse.
"""

from __future__ import annotations

import argparse
from collections.abc import Iterable
import errno
import json
import math
import os
from pathlib import Path
import sys
import tempfile
from typing import Callable


def command_parser(prog: str, description: str, example: str = '') -> argparse.ArgumentParser:
    """The argument parser of a command-line tool: its name, what it does, one example."""
    return argparse.ArgumentParser(prog=prog, description=description,
                                   epilog=f'example: {example}' if example else None)


def namespace_problem(namespace: str) -> str:
    """
    Why rclpy would refuse ``namespace`` as a node's namespace, in one line ('' if it takes
    it: '' is the root, a relative one is made absolute).
    """
    if not namespace:
        return ''
    # Imported here: the tools that take no namespace start without rclpy.
    from rclpy.exceptions import NameValidationException
    from rclpy.validate_namespace import validate_namespace

    from de_node_common.node_main import one_line_error
    try:
        validate_namespace(namespace if namespace.startswith('/') else '/' + namespace)
    except NameValidationException as err:
        return one_line_error(err)
    return ''


def parse_args(parser: argparse.ArgumentParser, argv: list[str] | None) -> argparse.Namespace:
    """``argv`` parsed; a ``--namespace`` rclpy refuses is a usage error (exit status 2)."""
    args = parser.parse_args(argv)
    problem = namespace_problem(args.namespace)
    if problem:
        parser.error(f'--namespace: {problem}')
    return args


def number(text: str) -> float:
    """``text`` as a float; NaN when it is not a number (a range check then refuses it)."""
    try:
        return float(text)
    except ValueError:
        return math.nan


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
