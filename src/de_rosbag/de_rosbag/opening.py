"""
Opening a bag to read (MCAP or SQLite3, one file or segments), every failure one :class:`BagError` line.

A segment a killed recorder left is skipped with one warning (logger ``de_rosbag``); a file
given for a bag is refused, never read as the bag of its folder; a ROS 1 bag is named as one.
"""

from __future__ import annotations

import contextlib
import logging
from pathlib import Path
from typing import Iterator
from typing import NamedTuple

from rosbags.highlevel import AnyReader

from de_rosbag.metadata import load_metadata
from de_rosbag.scan_mcap import scan_mcap
from de_rosbag.scan_sqlite import scan_sqlite
from de_rosbag.typestore import BagError
from de_rosbag.typestore import make_typestore

STORAGE_SUFFIXES = ('.mcap', '.db3')
LOG = logging.getLogger('de_rosbag')
# What a recorder killed before any message reached the disk leaves: a segment without one. In
# memory until then: what comes before the time base is known (stamps auto: clock_wait s at
# most), the open MCAP chunk (1 MiB), the open SQLite3 transaction (256 KiB or 1 s).
KILLED_BEFORE_FIRST_MESSAGE = ('the recording was killed before any message reached the disk '
                               '(held until its time base was known, or in the open chunk): '
                               'no message to read or recover')
_warned: set[str] = set()
def bag_custom_data(path: Path | str) -> dict[str, str]:
    """The ``custom_data`` of a bag's ``metadata.yaml`` (empty without one, or unreadable)."""
    try:
        info = load_metadata(bag_directory(path) / 'metadata.yaml')
    except (BagError, OSError):
        return {}
    custom = info.get('custom_data') or {}
    return {str(k): str(v) for k, v in custom.items()} if isinstance(custom, dict) else {}


class BagSegment(NamedTuple):
    """One storage file of a bag, as :func:`bag_segments` finds it."""

    name: str           # file name (closed) or directory / file left by a killed recorder
    state: str          # closed, unindexed (closed during a kill, not yet in metadata.yaml)
    #                     or incomplete (being written when the recording stopped)
    messages: int       # -1 if unknown (not closed)
    start_ns: int
    duration_ns: int


def _stray_segments(bag: Path, listed: set[str]) -> list[BagSegment]:
    """
    Segments a killed recorder left beside ``listed``: a directory with a storage file
    (``unindexed`` or ``incomplete``), or an unsegmented bag's single file.
    """
    found = []
    claimed: set[str] = set()
    entries = sorted(bag.iterdir(), key=lambda p: segment_order(p.name))
    for entry in entries:
        try:
            if not entry.is_dir():
                continue
            if (entry / 'metadata.yaml').is_file():
                names = {Path(n).name for n in
                         load_metadata(entry / 'metadata.yaml')['relative_file_paths']}
                claimed |= names
                if not names <= listed:
                    found.append(BagSegment(entry.name, 'unindexed', -1, 0, 0))
            elif any(p.suffix in STORAGE_SUFFIXES for p in entry.iterdir()):
                found.append(BagSegment(entry.name, 'incomplete', -1, 0, 0))
        except FileNotFoundError:
            # a live recorder moved it while we looked (a segment is renamed into place
            # when it closes): it is in the next listing
            continue
    if not listed and not (bag / 'metadata.yaml').exists():
        found += [BagSegment(e.name, 'incomplete', -1, 0, 0) for e in entries
                  if e.is_file() and e.suffix in STORAGE_SUFFIXES and e.name not in claimed]
    return sorted(found, key=lambda s: segment_order(s.name))


def segment_order(name: str) -> tuple:
    stem = name.split('.')[0]
    head, _, tail = stem.rpartition('_')
    return (head, int(tail)) if tail.isdigit() else (stem, -1)


def bag_segments(path: Path | str) -> list[BagSegment]:
    """A bag's storage files in order, closed ones first, then a killed recorder's (BagError)."""
    path = bag_directory(path)
    listed: list[BagSegment] = []
    if (path / 'metadata.yaml').is_file():
        info = load_metadata(path / 'metadata.yaml')
        files = {Path(f['path']).name: f for f in info.get('files', [])}
        for name in info['relative_file_paths']:
            name = Path(name).name
            f = files.get(name, {})
            count = f.get('message_count', -1)
            listed.append(BagSegment(
                name, 'closed', count,
                f.get('starting_time', {}).get('nanoseconds_since_epoch', 0) if count else 0,
                f.get('duration', {}).get('nanoseconds', 0) if count else 0))
    return listed + _stray_segments(path, {s.name for s in listed})


def names_text(names: list[str]) -> str:
    """At most four names, then how many more."""
    return ', '.join(names[:4]) + (f' and {len(names) - 4} more' if len(names) > 4 else '')


ROS1_MAGIC = b'#ROSBAG V2.0'


def _is_ros1_bag(path: Path) -> bool:
    try:
        with open(path, 'rb') as handle:
            return handle.read(len(ROS1_MAGIC)) == ROS1_MAGIC
    except OSError:
        return False


def ros1_bag_error(path: Path | str) -> BagError | None:
    """The one-line error for a ROS 1 bag (it needs converting), else None."""
    path = Path(path)
    if path.is_dir():
        if (path / 'metadata.yaml').exists():
            return None
        found = sorted(p for p in path.iterdir() if p.is_file() and _is_ros1_bag(p))
    else:
        found = [path] if _is_ros1_bag(path) else []
    if not found:
        return None
    where = f'{path} is a ROS 1 bag' if found == [path] else (
        f'{path} holds ROS 1 bags ({names_text([p.name for p in found])}), no rosbag2 bag')
    return BagError(f'{where}: the tools read rosbag2 bags (MCAP or SQLite3); convert it '
                    f'first: rosbags-convert --src {found[0]} --dst {found[0].with_suffix("")}')


def bag_directory(path: Path | str) -> Path:
    """``path`` as a bag directory; a missing path, a file or a ROS 1 bag refused in one line."""
    path = Path(path)
    if not path.exists():
        raise BagError(f'{path}: no such bag')
    ros1 = ros1_bag_error(path)
    if ros1 is not None:
        raise ros1
    if not path.is_dir():
        hint = f': {path.parent}?' if (path.parent / 'metadata.yaml').is_file() else ''
        raise BagError(f'{path} is a file, not a bag: give the bag directory (the one holding '
                       f'metadata.yaml and the .mcap or .db3 files){hint}')
    return path


def _warn_once(text: str) -> None:
    if text not in _warned:
        _warned.add(text)
        LOG.warning(text)


def _describe(strays: list[BagSegment]) -> str:
    parts = []
    for s in strays:
        if s.state == 'incomplete':
            parts.append(f'{s.name} (was being written when the recording stopped)')
        else:
            parts.append(f'{s.name} (closed but not indexed: de_bag recover adds it)')
    return ', '.join(parts)


def _stray_messages(entry: Path) -> int:
    """The messages readable in a stray segment (a directory or a storage file)."""
    files = sorted(entry.iterdir()) if entry.is_dir() else [entry]
    return sum((scan_sqlite if f.suffix == '.db3' else scan_mcap)(f, None)[0]
               for f in files if f.suffix in STORAGE_SUFFIXES and f.is_file())


def open_bag(path: Path | str) -> AnyReader:
    """
    Open a bag for reading (close it, or :func:`closing_bag`), segments as one bag, a killed
    recorder's segment skipped with a warning.

    :raises BagError: the bag is missing, empty, truncated or not a rosbag2 recording.
    """
    path = bag_directory(path)
    if not (path / 'metadata.yaml').is_file():
        strays = _stray_segments(path, set())
        if strays and not any(_stray_messages(path / s.name) for s in strays):
            msg = f'{path}: {KILLED_BEFORE_FIRST_MESSAGE}'
        elif strays:
            msg = (f'{path}: no closed segment to read, the recording was killed: '
                   f'{_describe(strays)}; try de_bag recover')
        else:
            msg = f'{path}: not a rosbag2 directory (no metadata.yaml; was the recording closed?)'
        raise BagError(msg)
    segments = bag_segments(path)
    strays = [s for s in segments if s.state != 'closed']
    if strays:
        _warn_once(f'warning: {path}: skipping {_describe(strays)}')
    try:
        reader = AnyReader([path], default_typestore=make_typestore())
        reader.open()
    except BagError:
        raise
    except Exception as err:  # noqa: BLE001 - rosbags raises many types for broken files
        msg = f'{path}: cannot read the bag ({type(err).__name__}: {err})'.replace('\n', ' ')
        raise BagError(msg) from None
    return reader


@contextlib.contextmanager
def closing_bag(path: Path | str) -> Iterator[AnyReader]:
    """Open a bag for reading and close it afterwards."""
    reader = open_bag(path)
    try:
        yield reader
    finally:
        reader.close()


