"""
Recovery of one bag directory: every readable message of its storage files into a new, complete bag.

Read are the files metadata.yaml lists, then what a killed recorder left beside them; a torn
MCAP up to where it is torn, an SQLite3 file's committed messages. Nothing in the bag is ever
written, moved or deleted; a healthy bag is left as it is with nothing written; the new bag is
written in a staging directory beside the output and renamed into place when complete.
"""

from __future__ import annotations

import contextlib
from pathlib import Path
import shutil
import tempfile
from typing import NamedTuple

from rosbags.rosbag2 import Writer
from rosbags.typesys.store import Typestore

from de_rosbag.metadata import load_metadata
from de_rosbag.opening import bag_directory
from de_rosbag.opening import KILLED_BEFORE_FIRST_MESSAGE
from de_rosbag.opening import closing_bag
from de_rosbag.opening import names_text
from de_rosbag.opening import segment_order
from de_rosbag.opening import STORAGE_SUFFIXES
from de_rosbag.scan_mcap import Channel
from de_rosbag.scan_mcap import scan_mcap
from de_rosbag.scan_sqlite import scan_sqlite
from de_rosbag.typestore import BagError
from de_rosbag.typestore import make_typestore
from de_rosbag.writer import STORAGES

RECOVERED_SUFFIX = '_recovered'


class RecoveredFile(NamedTuple):
    """What :func:`recover_bag` could read of one storage file of the bag."""

    name: str        # relative to the bag directory (in a segment directory: DIR/FILE)
    state: str       # closed (listed in metadata.yaml), unlisted (a file beside it that it
    #                  does not list), unindexed (a segment directory with its own
    #                  metadata.yaml), incomplete (one without: being written at a kill),
    #                  missing (listed but absent)
    messages: int    # messages read
    listed: int      # messages metadata.yaml lists for the file (-1: not listed)
    unreadable: int  # bytes that could not be read (-1: an unknown part, SQLite3)
    note: str        # why not all of it could be read ('' if it could)

    @property
    def complete(self) -> bool:
        """Read whole, and as many messages as metadata.yaml lists."""
        return (self.state == 'closed' and not self.note and self.unreadable == 0
                and self.messages == self.listed)


class Recovery(NamedTuple):
    """The result of :func:`recover_bag`."""

    bag: Path
    output: Path | None          # None: the bag is complete and readable, nothing written
    files: list[RecoveredFile]   # in the order read
    topics: dict[str, int]       # messages recovered (healthy: read) per topic
    listed: int                  # message_count of metadata.yaml (-1: none readable)
    note: str                    # about metadata.yaml, or why a complete-looking bag is not

    @property
    def messages(self) -> int:
        """Messages recovered (or, of a healthy bag, read)."""
        return sum(f.messages for f in self.files)

    @property
    def lost(self) -> int:
        """Messages the metadata lists (the bag's, a segment's own) that could not be read."""
        return sum(max(0, f.listed - f.messages) for f in self.files if f.listed >= 0)

    @property
    def unlisted(self) -> int:
        """Messages read from storage files the bag's metadata.yaml does not list."""
        return sum(f.messages for f in self.files if f.state not in ('closed', 'missing'))


def _is_storage_file(path: Path) -> bool:
    return path.suffix in STORAGE_SUFFIXES and path.is_file() and not path.is_symlink()


def _bag_like(path: Path) -> bool:
    """A directory with a storage file or a metadata.yaml directly inside."""
    try:
        return any(_is_storage_file(p) or p.name == 'metadata.yaml' for p in path.iterdir())
    except OSError:
        return False


def _recovery_sources(bag: Path) -> tuple[dict | None, str, list[tuple[Path, str, int]]]:
    """
    List the storage files of one bag directory (and at most one segment a killed recorder left),
    reading nothing else.

    :returns: (metadata or None, a note on unreadable metadata, [(file, state, listed count)]).
    :raises BagError: ``bag`` is missing, a file, not a bag directory or holds other bags.
    """
    bag = bag_directory(bag)
    entries = sorted(bag.iterdir(), key=lambda p: segment_order(p.name))
    direct = [e for e in entries if _is_storage_file(e)]
    meta = bag / 'metadata.yaml'
    info, note = None, ''
    if meta.is_file():
        try:
            info = load_metadata(meta)
            listed_names = [Path(n).name for n in info['relative_file_paths']]
        except (BagError, KeyError, TypeError) as err:
            info, note = None, f'metadata.yaml unreadable ({type(err).__name__})'
    if info is None:
        listed_names = []
    prefixes = {bag.name} | {segment_order(n)[0] for n in listed_names + [e.name for e in
                                                                            direct]}
    segment_dirs, bags = [], []
    for entry in entries:
        if not entry.is_dir() or entry.is_symlink() or not _bag_like(entry):
            continue
        head, _, tail = entry.name.rpartition('_')
        if tail.isdigit() and head in prefixes:
            segment_dirs.append(entry)
        else:
            bags.append(entry.name)
    if len(segment_dirs) > 1:  # the recorder leaves one at most: these are bags named so
        bags, segment_dirs = sorted(bags + [e.name for e in segment_dirs]), []
    if bags:
        if not (direct or meta.is_file() or segment_dirs):
            raise BagError(f'{bag} is a folder of bags ({names_text(bags)}), not a bag: recover '
                           f'takes one bag directory, e.g. {bag / bags[0]}; nothing changed')
        raise BagError(f'{bag} holds other bags ({names_text(bags)}): recover takes one bag '
                       'directory, not one with bags inside; nothing changed')
    if not (direct or meta.is_file() or segment_dirs):
        raise BagError(f'{bag}: not a bag directory (no metadata.yaml, no .mcap or .db3 file '
                       'in it)')
    counts = {Path(f.get('path', '')).name: f.get('message_count', -1)
              for f in (info or {}).get('files', []) or []}
    if not counts and len(listed_names) == 1:  # metadata of a one-file bag without files:
        counts = {listed_names[0]: info.get('message_count', -1)}
    sources: list[tuple[Path, str, int]] = []
    for name in listed_names:
        sources.append((bag / name, 'closed' if (bag / name).is_file() else 'missing',
                        counts.get(name, -1)))
    others: list[tuple[Path, str, int]] = []
    seen = set(listed_names)
    for entry in direct:
        if entry.name not in seen:
            seen.add(entry.name)
            others.append((entry, 'unlisted', -1))
    for entry in segment_dirs:
        state, inner = 'incomplete', {}
        if (entry / 'metadata.yaml').is_file():
            state = 'unindexed'
            with contextlib.suppress(BagError, KeyError, TypeError):
                inner = {Path(f['path']).name: f.get('message_count', -1)
                         for f in load_metadata(entry / 'metadata.yaml').get('files', [])}
        for path in sorted(p for p in entry.iterdir() if _is_storage_file(p)):
            if path.name not in seen:  # moved up at a rotation: read once, from the top
                seen.add(path.name)
                others.append((path, state, -1 if state == 'incomplete'
                               else inner.get(path.name, -1)))
    others.sort(key=lambda s: segment_order(s[0].name))
    return info, note, sources + others


def _scan(path: Path, sink) -> tuple[int, int, str]:
    try:
        if path.suffix == '.db3':
            return scan_sqlite(path, sink)
        return scan_mcap(path, sink)
    except OSError as err:
        return 0, -1, f'cannot read it ({type(err).__name__}: {err.strerror or err})'


def _scan_bag(bag: Path, sources, sink=None) -> list[RecoveredFile]:
    files = []
    for path, state, listed in sources:
        name = str(path.relative_to(bag))
        if state == 'missing':
            files.append(RecoveredFile(name, state, 0, listed, 0,
                                       'listed in metadata.yaml but not in the directory'))
            continue
        messages, unreadable, note = _scan(path, sink)
        if path.suffix == '.db3' and not messages and state != 'closed':
            note = ('no committed message (the recorder commits SQLite3 every 256 KiB or 1 s; '
                    'older bags only when closed)' + (f'; {note}' if note else ''))
        files.append(RecoveredFile(name, state, messages, listed, unreadable, note))
    return files


def _output_dir(bag: Path, output: Path | str | None, force: bool) -> Path:
    """The directory to write the recovered bag to, checked; nothing is created here."""
    out = Path(output) if output is not None else bag.parent / f'{bag.name}{RECOVERED_SUFFIX}'
    real, real_out = bag.resolve(), out.resolve()
    if real_out == real or real in real_out.parents or real_out in real.parents:
        raise BagError(f'{out}: the output must lie outside the bag and not contain it (the '
                       'original is never changed)')
    if out.exists() or out.is_symlink():
        if not force:
            raise BagError(f'{out} exists already (use --force to replace it, or -o DIR)')
        if out.is_symlink() or not out.is_dir():
            raise BagError(f'{out} is not a bag directory: --force replaces only a bag; '
                           'nothing changed')
        foreign = sorted(p.name for p in out.iterdir()
                         if not (p.name == 'metadata.yaml' or _is_storage_file(p)))
        if foreign:
            raise BagError(f'{out} is not a bag that --force may replace (it holds '
                           f'{names_text(foreign)}); nothing changed')
    return out


class _BagSink:
    """Writes the messages :func:`_scan_bag` reads into a new bag, opened at the first one."""

    def __init__(self, target: Path, storage: str, digests: dict) -> None:
        self.target = target
        self.storage = storage
        self.digests = digests
        self.writer: Writer | None = None
        self.typestore: Typestore | None = None
        self.conns: dict[tuple, object] = {}
        self.topics: dict[str, int] = {}

    def _connection(self, channel: Channel):
        from rosbags.rosbag2.metadata import parse_qos

        key = (channel.topic, channel.msgtype, channel.encoding)
        digest = channel.digest or self.digests.get(key[:2], '')
        if channel.msgdef and digest:
            kwargs = {'msgdef': channel.msgdef, 'rihs01': digest}
        else:
            if self.typestore is None:
                self.typestore = make_typestore()
            if channel.msgtype not in self.typestore.types:
                raise BagError(f'{channel.topic}: type {channel.msgtype} is unknown here and '
                               'the bag does not give its hash: cannot write it')
            kwargs = {'typestore': self.typestore}
        try:
            qos = parse_qos(channel.qos)
        except Exception:  # noqa: BLE001 - QoS is kept when it parses, else dropped
            qos = []
        conn = self.writer.add_connection(channel.topic, channel.msgtype,
                                          serialization_format=channel.encoding,
                                          offered_qos_profiles=qos, **kwargs)
        self.conns[key] = conn
        self.topics.setdefault(channel.topic, 0)
        return conn

    def __call__(self, channel: Channel, stamp: int, data: bytes) -> None:
        if self.writer is None:
            self.writer = Writer(self.target, version=9, storage_plugin=STORAGES[self.storage])
            self.writer.open()
        conn = self.conns.get((channel.topic, channel.msgtype, channel.encoding))
        if conn is None:
            conn = self._connection(channel)
        self.writer.write(conn, stamp, data)
        self.topics[channel.topic] += 1


def recover_bag(path: Path | str, output: Path | str | None = None,
                force: bool = False) -> Recovery:
    """
    Write every readable message of one bag into a new, complete bag; never change the bag.

    A torn MCAP is read up to the tear, an SQLite3 file's committed messages; a healthy bag writes
    nothing. The new bag (MCAP; SQLite3 if every file is) goes to ``output`` (default
    ``NAME_recovered``); ``force`` replaces an output bag.

    :raises BagError: not one bag directory, nothing readable, a bad ``output``, or the new bag
        cannot be written.
    """
    bag = Path(path)
    info, note, sources = _recovery_sources(bag)
    files = _scan_bag(bag, sources)
    listed = info.get('message_count', -1) if info else -1
    if info is not None and all(f.complete for f in files) and listed == sum(
            f.messages for f in files):
        try:
            with closing_bag(bag) as reader:
                topics = {c.topic: 0 for c in reader.connections}
                for c in reader.connections:
                    topics[c.topic] += c.msgcount
            return Recovery(bag, None, files, topics, listed, '')
        except BagError as err:
            note = f'the readers refuse it: {err}'
    if not any(f.messages for f in files):
        if info is None and files and all(f.state == 'incomplete' and f.unreadable == 0
                                          for f in files):
            raise BagError(f'{bag}: {KILLED_BEFORE_FIRST_MESSAGE}; nothing written')
        reasons = '; '.join(f'{f.name}: {f.note or "no message in it"}' for f in files)
        head = f' (metadata.yaml lists {listed} message(s))' if listed > 0 else ''
        raise BagError(f'{bag}: nothing could be recovered{head}: {reasons}; nothing written')
    out = _output_dir(bag, output, force)
    storage = ('sqlite3' if all(Path(f.name).suffix == '.db3' for f in files if f.messages)
               else 'mcap')
    digests = {}
    for entry in (info or {}).get('topics_with_message_count', []) or []:
        meta = entry.get('topic_metadata', {})
        if meta.get('type_description_hash'):
            digests[(meta.get('name'), meta.get('type'))] = meta['type_description_hash']
    try:  # a read-only mount (also the default BAG_recovered beside a bag on one), /proc
        out.parent.mkdir(parents=True, exist_ok=True)
        staging = Path(tempfile.mkdtemp(prefix=f'.{out.name}.recovering-', dir=out.parent))
    except OSError as err:
        raise BagError(f'{out}: cannot write the recovered bag there ({err.strerror or err}); '
                       'give another place with -o') from None
    sink = _BagSink(staging / out.name, storage, digests)
    try:
        written = _scan_bag(bag, sources, sink)
        sink.writer.close()
        with closing_bag(staging / out.name) as reader:
            if reader.message_count != sum(f.messages for f in written):
                raise BagError(f'{out}: the new bag holds {reader.message_count} of '
                               f'{sum(f.messages for f in written)} message(s) written')
        if out.exists():  # checked by _output_dir: a bag, and --force given
            out.replace(staging / f'{out.name}.old')
        (staging / out.name).replace(out)
    except BaseException as err:
        if sink.writer is not None and sink.writer.storage is not None:
            with contextlib.suppress(Exception):
                sink.writer.abort()
        shutil.rmtree(staging, ignore_errors=True)
        if isinstance(err, (BagError, KeyboardInterrupt, SystemExit)):
            raise
        raise BagError(f'{out}: cannot write the recovered bag ({type(err).__name__}: '
                       f'{err})'.replace('\n', ' ')) from None
    shutil.rmtree(staging, ignore_errors=True)
    return Recovery(bag, out, written, sink.topics, listed, note)
