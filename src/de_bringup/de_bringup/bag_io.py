"""
rosbag2 files of this project, written and read with ``rosbags`` (no rclpy here).

Writing: :class:`BagWriter` keeps one ``rosbags`` writer open outside any ``with`` block and
closes it explicitly, because rosbags 0.11.9 aborts (deletes) a bag when an exception passes
through ``with Writer(...)``. A failed write is counted and reported, never allowed to take
the recording with it; :meth:`BagWriter.close` is idempotent and is called on SIGINT, SIGTERM
and normal end by the recorder node.

Segments (``segment_duration`` > 0): rosbags writes a storage file's summary and the bag's
``metadata.yaml`` only when it closes, so a SIGKILLed writer leaves nothing readable. A
segmented bag is therefore closed and reopened every ``segment_duration`` seconds of receive
time, and is laid out as ``ros2 bag record --max-bag-duration`` lays out a split bag: one
rosbag2 directory with one storage file per segment::

    BAG/metadata.yaml        every closed segment, rewritten atomically after each rotation
    BAG/BAG_0.mcap           closed segments: complete MCAP (or SQLite3 .db3) files
    BAG/BAG_1.mcap
    BAG/BAG_2/BAG_2.mcap     the segment being written, in a directory of its own

At a rotation the current segment is closed in its directory (a complete rosbag2 bag there),
its storage file moved up beside the others, its metadata folded into ``BAG/metadata.yaml``
(written to a temporary file and renamed) and its directory removed. A SIGKILL thus loses at
most the segment being written: what a reader sees is always a valid split bag. Readers of
rosbag2 (``ros2 bag``, rosbags, :func:`open_bag`) read it as one bag in segment order, and any
closed ``.mcap`` also opens on its own. With ``segment_duration`` 0 (the default) a bag is one
storage file, ``BAG/BAG.mcap``, as always.

Reading: :func:`open_bag` opens an MCAP or SQLite3 bag with the Jazzy typestore and our
``de_interfaces`` types, and turns every way a bag can be missing or broken into a
:class:`BagError` with a one-line message. A segment left over by a killed recorder is
skipped with one warning line (logger ``de_bringup.bag``); :func:`bag_segments` lists the
segments and :func:`recover_bag` indexes a segment closed during a kill and salvages the
complete chunks of a partially written MCAP.
"""

from __future__ import annotations

import contextlib
import copy
import io
import logging
import math
import os
from pathlib import Path
import shutil
from typing import Iterator
from typing import NamedTuple

from rosbags.highlevel import AnyReader
from rosbags.rosbag2 import StoragePlugin
from rosbags.rosbag2 import Writer
from rosbags.typesys import get_types_from_msg
from rosbags.typesys import Stores
from rosbags.typesys import get_typestore
from rosbags.typesys.store import Typestore
import yaml

INTERFACE_PACKAGE = 'de_interfaces'
STORAGES = {'mcap': StoragePlugin.MCAP, 'sqlite3': StoragePlugin.SQLITE3}
STORAGE_SUFFIXES = ('.mcap', '.db3')
KILLED_SUFFIX = '.killed'
LOG = logging.getLogger('de_bringup.bag')
_warned: set[str] = set()


class BagError(Exception):
    """A bag could not be written or read; the message is one line for the user."""


def interface_msg_dir() -> Path:
    """Directory of the installed ``de_interfaces`` ``.msg`` files."""
    try:
        from ament_index_python.packages import get_package_share_directory
        from ament_index_python.packages import PackageNotFoundError
    except ImportError:  # pragma: no cover - ament_index_python comes with any ROS 2
        get_package_share_directory = None
    if get_package_share_directory is not None:
        try:
            path = Path(get_package_share_directory(INTERFACE_PACKAGE)) / 'msg'
            if path.is_dir():
                return path
        except (PackageNotFoundError, ValueError, KeyError):
            pass
    # A source checkout (symlink install resolves here): src/de_interfaces/msg.
    path = Path(__file__).resolve().parents[2] / INTERFACE_PACKAGE / 'msg'
    if path.is_dir():
        return path
    msg = f'cannot find the {INTERFACE_PACKAGE} .msg files: source install/setup.bash first'
    raise BagError(msg)


def make_typestore() -> Typestore:
    """The ROS 2 Jazzy typestore with every ``de_interfaces`` message registered."""
    store = get_typestore(Stores.ROS2_JAZZY)
    types = {}
    for path in sorted(interface_msg_dir().glob('*.msg')):
        name = f'{INTERFACE_PACKAGE}/msg/{path.stem}'
        types.update(get_types_from_msg(path.read_text(), name))
    store.register(types)
    return store


# libyaml's emitter: metadata.yaml is rewritten at every rotation and lists every segment.
_YAML_LOADER = getattr(yaml, 'CSafeLoader', yaml.SafeLoader)
_YAML_DUMPER = getattr(yaml, 'CSafeDumper', yaml.SafeDumper)


def _load_metadata(path: Path) -> dict:
    """The ``rosbag2_bagfile_information`` of a ``metadata.yaml``."""
    try:
        info = yaml.load(path.read_text(), Loader=_YAML_LOADER)['rosbag2_bagfile_information']
    except Exception as err:  # noqa: BLE001 - YAML and key errors alike
        msg = f'{path}: unreadable rosbag2 metadata ({type(err).__name__}: {err})'
        raise BagError(msg.replace('\n', ' ')) from None
    return info


def _write_metadata(bag: Path, info: dict) -> None:
    """Write ``bag/metadata.yaml`` atomically (a temporary file renamed over the old one)."""
    text = yaml.dump({'rosbag2_bagfile_information': info}, Dumper=_YAML_DUMPER,
                     default_flow_style=False)
    tmp = bag / 'metadata.yaml.tmp'
    tmp.write_text(text, 'utf8')
    with open(tmp, 'rb') as handle:
        os.fsync(handle.fileno())
    tmp.replace(bag / 'metadata.yaml')


def merge_metadata(total: dict | None, segment: dict) -> dict:
    """
    The metadata of a split bag after ``segment`` is appended to it.

    :param total: ``rosbag2_bagfile_information`` of the bag so far (None: no segment yet).
    :param segment: ``rosbag2_bagfile_information`` of the one-file bag of the new segment.
    :returns: a new dict; files, topics and counts summed, start and duration over all files.
    """
    if total is None:
        merged = copy.deepcopy(segment)
    else:  # shallow: the file entries of total are shared, never changed
        merged = dict(total)
        merged['topics_with_message_count'] = copy.deepcopy(total['topics_with_message_count'])
        merged['relative_file_paths'] = (
            list(total['relative_file_paths']) + list(segment['relative_file_paths']))
        merged['files'] = list(total.get('files', [])) + copy.deepcopy(segment.get('files', []))
        merged['message_count'] = total['message_count'] + segment['message_count']
        topics = merged['topics_with_message_count']
        for entry in segment['topics_with_message_count']:
            meta = entry['topic_metadata']
            same = next((t for t in topics if t['topic_metadata']['name'] == meta['name']
                         and t['topic_metadata']['type'] == meta['type']), None)
            if same is None:
                topics.append(copy.deepcopy(entry))
            else:
                same['message_count'] += entry['message_count']
    spans = [(f['starting_time']['nanoseconds_since_epoch'], f['duration']['nanoseconds'])
             for f in merged.get('files', []) if f.get('message_count', 0) > 0]
    if spans:
        start = min(s for s, _ in spans)
        merged['starting_time'] = {'nanoseconds_since_epoch': start}
        merged['duration'] = {'nanoseconds': max(s + d for s, d in spans) - start}
    return merged


def _fold_segment(bag: Path, segment_dir: Path, total: dict | None = None) -> dict:
    """
    Move the storage file of the closed one-file bag ``segment_dir`` into ``bag`` and index it.

    Safe to repeat after an interruption at any step: a file already indexed is not added
    twice.

    :param total: the bag's metadata as last written (None: read ``bag/metadata.yaml``).
    :returns: the bag's metadata afterwards.
    """
    segment = _load_metadata(segment_dir / 'metadata.yaml')
    top = bag / 'metadata.yaml'
    if total is None and top.is_file():
        total = _load_metadata(top)
    for name in segment['relative_file_paths']:
        src = segment_dir / Path(name).name
        if src.exists():
            src.replace(bag / Path(name).name)
    listed = set() if total is None else {Path(n).name for n in total['relative_file_paths']}
    if not listed.intersection(Path(n).name for n in segment['relative_file_paths']):
        total = merge_metadata(total, segment)
        _write_metadata(bag, total)
    shutil.rmtree(segment_dir)
    return total


class BagWriter:
    """
    One rosbag2 recording, written message by message from raw CDR bytes.

    :param path: the bag directory to create; it must not exist.
    :param storage: ``mcap`` or ``sqlite3``.
    :param typestore: a typestore that knows every type to be written.
    :param segment_duration: s of receive time per segment; 0 writes one storage file. A
        segment ends at the first message stamped ``segment_duration`` or more after the
        segment's start (boundaries on a grid from the first message; a stamp earlier than
        the segment's start, as when stamps switch from system to sim time, restarts it).
    """

    def __init__(self, path: Path | str, storage: str, typestore: Typestore,
                 segment_duration: float = 0.0) -> None:
        if storage not in STORAGES:
            msg = f'storage must be one of {sorted(STORAGES)}, got {storage!r}'
            raise BagError(msg)
        if not (math.isfinite(segment_duration) and segment_duration >= 0.0):
            msg = f'segment_duration must be >= 0 s (0: one file), got {segment_duration!r}'
            raise BagError(msg)
        self.path = Path(path)
        if self.path.exists():
            msg = f'{self.path} exists already: choose another bag name or remove it'
            raise BagError(msg)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._typestore = typestore
        self._storage = storage
        self._segment_ns = int(round(segment_duration * 1e9))
        self._segment_start: int | None = None
        self._topics: dict[str, str] = {}
        self._connections: dict[str, object] = {}
        self.counts: dict[str, int] = {}
        self.segments = 0  # closed segments
        self.failures = 0
        self.last_error = ''
        self.closed = False
        self._writer: Writer | None = None
        self._metadata: dict | None = None  # of the closed segments, as on disk
        if self._segment_ns:
            self.path.mkdir()
            self._open_segment()
        else:
            self._writer = Writer(self.path, version=9, storage_plugin=STORAGES[storage])
            self._writer.open()

    @property
    def segment_duration(self) -> float:
        """s of receive time per segment (0: one storage file)."""
        return self._segment_ns * 1e-9

    def _open_segment(self) -> None:
        writer = Writer(self.path / f'{self.path.name}_{self.segments}', version=9,
                        storage_plugin=STORAGES[self._storage])
        writer.open()
        self._writer = writer
        self._connections = {}
        for topic, msgtype in self._topics.items():
            self._connections[topic] = writer.add_connection(
                topic, msgtype, typestore=self._typestore)
        self._segment_start = None

    def _close_segment(self) -> None:
        writer, self._writer = self._writer, None
        if writer is None:
            return
        writer.close()
        self._metadata = _fold_segment(self.path, writer.path, self._metadata)
        self.segments += 1

    def _rotate(self) -> None:
        try:
            self._close_segment()
        except Exception as err:  # noqa: BLE001 - a lost segment must not end the recording
            self.failures += 1
            self.last_error = f'closing segment {self.segments}: {type(err).__name__}: {err}'
            self.segments += 1
        self._open_segment()

    def add_topic(self, topic: str, msgtype: str) -> None:
        """Register ``topic`` with its type (``pkg/msg/Name``) before writing to it."""
        if topic in self._topics:
            return
        if msgtype not in self._typestore.types:
            msg = f'{topic}: type {msgtype} is unknown to the typestore'
            raise BagError(msg)
        self._connections[topic] = self._writer.add_connection(
            topic, msgtype, typestore=self._typestore)
        self._topics[topic] = msgtype
        self.counts[topic] = 0

    def write(self, topic: str, timestamp_ns: int, data: bytes) -> bool:
        """
        Write one serialized message; a failure is counted, not raised.

        :returns: True if the message was written.
        """
        if self.closed:
            return False
        try:
            if self._segment_ns:
                start = self._segment_start
                if start is None or timestamp_ns < start:
                    self._segment_start = timestamp_ns
                elif timestamp_ns - start >= self._segment_ns:
                    self._rotate()
                    steps = (timestamp_ns - start) // self._segment_ns
                    self._segment_start = start + steps * self._segment_ns
            self._writer.write(self._connections[topic], timestamp_ns, data)
        except Exception as err:  # noqa: BLE001 - keep the recording whatever one write does
            self.failures += 1
            self.last_error = f'{topic}: {type(err).__name__}: {err}'
            return False
        self.counts[topic] += 1
        return True

    def close(self) -> None:
        """Finish the bag (MCAP footer, SQLite commit, metadata.yaml); safe to call twice."""
        if self.closed:
            return
        self.closed = True
        if self._segment_ns:
            self._close_segment()
        else:
            self._writer.close()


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
    Segments a killed recorder left in ``bag`` besides the indexed storage files ``listed``.

    A directory with a storage file is a segment: ``unindexed`` if it has its own
    ``metadata.yaml`` (it was closed, the kill came before it was indexed), else
    ``incomplete``. A storage file beside an absent ``metadata.yaml`` is the ``incomplete``
    single file of an unsegmented bag; other unlisted files are not ours and left alone.
    """
    found = []
    claimed: set[str] = set()
    entries = sorted(bag.iterdir(), key=lambda p: _segment_order(p.name))
    for entry in entries:
        if not entry.is_dir():
            continue
        if (entry / 'metadata.yaml').is_file():
            names = {Path(n).name for n in
                     _load_metadata(entry / 'metadata.yaml')['relative_file_paths']}
            claimed |= names
            if not names <= listed:
                found.append(BagSegment(entry.name, 'unindexed', -1, 0, 0))
        elif any(p.suffix in STORAGE_SUFFIXES for p in entry.iterdir()):
            found.append(BagSegment(entry.name, 'incomplete', -1, 0, 0))
    if not listed and not (bag / 'metadata.yaml').exists():
        found += [BagSegment(e.name, 'incomplete', -1, 0, 0) for e in entries
                  if e.is_file() and e.suffix in STORAGE_SUFFIXES and e.name not in claimed]
    return sorted(found, key=lambda s: _segment_order(s.name))


def _segment_order(name: str) -> tuple:
    stem = name.split('.')[0]
    head, _, tail = stem.rpartition('_')
    return (head, int(tail)) if tail.isdigit() else (stem, -1)


def bag_segments(path: Path | str) -> list[BagSegment]:
    """
    The storage files of a bag in order: the closed ones, then what a killed recorder left.

    :raises BagError: no such bag.
    """
    path = Path(path)
    if not path.exists():
        raise BagError(f'{path}: no such bag')
    if path.is_file():
        path = path.parent
    listed: list[BagSegment] = []
    if (path / 'metadata.yaml').is_file():
        info = _load_metadata(path / 'metadata.yaml')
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


def open_bag(path: Path | str) -> AnyReader:
    """
    Open a bag for reading (MCAP or SQLite3); close it with :func:`closing_bag` or ``close()``.

    A segmented bag reads as one bag, its closed segments in order; a segment a killed
    recorder left is skipped with one warning line.

    :raises BagError: the bag is missing, empty, truncated or not a rosbag2 recording.
    """
    path = Path(path)
    if not path.exists():
        msg = f'{path}: no such bag'
        raise BagError(msg)
    if path.is_file():
        path = path.parent
    if not (path / 'metadata.yaml').is_file():
        strays = _stray_segments(path, set())
        if strays:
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


def _complete_prefix(data: bytes) -> int:
    """Length of the part of an MCAP byte string that ends on a complete top-level record."""
    pos = 8  # magic
    end = pos
    while pos + 9 <= len(data):
        length = int.from_bytes(data[pos + 1:pos + 9], 'little')
        if pos + 9 + length > len(data):
            break
        pos += 9 + length
        end = pos
    return end


def _salvage_mcap(path: Path) -> tuple[list, int]:
    """
    Messages of the complete chunks of a partially written MCAP.

    :returns: ([(topic, msgtype, timestamp_ns, data), ...], bytes dropped at the torn end).
    """
    from mcap.exceptions import EndOfFile
    from mcap.exceptions import McapError
    from mcap.records import Channel
    from mcap.records import Message
    from mcap.records import Schema
    from mcap.stream_reader import StreamReader

    data = path.read_bytes()
    if len(data) < 8 or data[:8] != b'\x89MCAP0\r\n':
        return [], len(data)
    end = _complete_prefix(data)
    schemas: dict[int, str] = {}
    channels: dict[int, tuple[str, str]] = {}
    messages = []
    try:
        for record in StreamReader(io.BytesIO(data[:end])).records:
            if isinstance(record, Schema):
                schemas[record.id] = record.name
            elif isinstance(record, Channel):
                channels[record.id] = (record.topic, schemas.get(record.schema_id, ''))
            elif isinstance(record, Message) and record.channel_id in channels:
                topic, msgtype = channels[record.channel_id]
                messages.append((topic, msgtype, record.log_time, record.data))
    except EndOfFile:
        pass
    except (McapError, ValueError, IndexError) as err:
        raise BagError(f'{path}: cannot salvage ({type(err).__name__}: {err})') from None
    return messages, len(data) - end


def recover_bag(path: Path | str) -> list[str]:
    """
    Repair a bag whose recorder was killed; one line per segment touched.

    A segment closed during the kill but not yet indexed is added to ``metadata.yaml``. The
    complete chunks of a partially written MCAP are written as a new closed segment (rosbags
    keeps up to 1 MiB of messages in memory, so a short segment usually has none); a
    partial SQLite3 file has nothing to salvage (it commits only when closed).

    :raises BagError: no such bag, or a segment that cannot be read.
    """
    bag = Path(path)
    if not bag.is_dir():
        raise BagError(f'{bag}: no such bag directory')
    report = []
    typestore = None
    for seg in bag_segments(bag):
        if seg.state == 'closed':
            continue
        entry = bag / seg.name
        if entry.is_dir() and (entry / 'metadata.yaml').is_file():
            _fold_segment(bag, entry)
            report.append(f'{seg.name}: closed segment indexed')
            continue
        if entry.is_dir():
            files = sorted(p for p in entry.iterdir() if p.suffix in STORAGE_SUFFIXES)
            if not files:
                continue
            storage_file = files[0]
        else:
            storage_file = entry
        if storage_file.suffix == '.db3':
            report.append(f'{seg.name}: nothing to salvage (SQLite3 commits only when closed)')
            continue
        messages, dropped = _salvage_mcap(storage_file)
        if not messages:
            report.append(f'{seg.name}: nothing to salvage (no complete chunk in '
                          f'{storage_file.stat().st_size} bytes)')
            continue
        if typestore is None:
            typestore = make_typestore()
        killed = bag / (storage_file.name + KILLED_SUFFIX)
        storage_file.replace(killed)
        if storage_file.parent != bag:
            shutil.rmtree(storage_file.parent)
        target = bag / storage_file.stem
        writer = Writer(target, version=9, storage_plugin=StoragePlugin.MCAP)
        writer.open()
        conns = {}
        try:
            for topic, msgtype, stamp, raw in messages:
                if topic not in conns:
                    if msgtype not in typestore.types:
                        raise BagError(f'{seg.name}: {topic}: type {msgtype} is unknown')
                    conns[topic] = writer.add_connection(topic, msgtype, typestore=typestore)
                writer.write(conns[topic], stamp, raw)
        except BaseException:
            writer.abort()
            shutil.rmtree(target, ignore_errors=True)
            storage_file.parent.mkdir(exist_ok=True)
            killed.replace(storage_file)
            raise
        writer.close()
        _fold_segment(bag, target)
        killed.unlink()
        report.append(f'{seg.name}: salvaged {len(messages)} message(s), dropped the torn '
                      f'last {dropped} bytes')
    return report
