"""
rosbag2 files of this project, written and read with ``rosbags`` (no rclpy here).

Writing: :class:`BagWriter` keeps one ``rosbags`` writer open outside any ``with`` block and
closes it explicitly, because rosbags 0.11.9 aborts (deletes) a bag when an exception passes
through ``with Writer(...)``. A failed write is counted and reported, never allowed to take
the recording with it; :meth:`BagWriter.close` is idempotent and is called on SIGINT, SIGTERM
and normal end by the recorder node. An MCAP bag is written by :class:`LeanWriter`, rosbags'
writer with a message record packed in one call (:class:`LeanMcapStorage`): the recorder
writes every message of a rig, and rosbags' own MCAP ``write`` made about 25 Python calls per
message; the files are byte for byte the ones rosbags writes (test/test_bag_writer.py).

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

What a bag keeps of its topics, as rosbag2 on Jazzy keeps it (metadata version 9): each topic's
``offered_qos_profiles``, the QoS its publishers offered (:func:`offered_qos`, set with
:meth:`BagWriter.set_offered_qos` before the topic's first message), in ``metadata.yaml`` as a
list of mappings and in the MCAP channel metadata (SQLite3: the topics table) as a YAML
string; a replay offers them again (:func:`replay_qos`, ``de_bag play``). DDS discovery does
not carry a publisher's history and depth: rmw reports them as ``unknown`` and 0, and so
does the bag, as rosbag2's. The message definitions are the ``.msg`` files as written, comments
(the units) included, each dependency after a line of 80 ``=`` and ``MSG: pkg/Name``
(:func:`message_definition`, rosbag2's ``ros2msg`` encoding); rosbags' own would drop the
comments.

Reading: :func:`open_bag` opens an MCAP or SQLite3 bag with the Jazzy typestore and our
``de_interfaces`` types, and turns every way a bag can be missing or broken into a
:class:`BagError` with a one-line message. A segment left over by a killed recorder is
skipped with one warning line (logger ``de_bringup.bag``); :func:`bag_segments` lists the
segments. A file given for a bag is refused, never read as the bag of its folder, and a
``metadata.yaml`` whose counts, times or file names have the wrong type
(``message_count: lots``) is refused naming the field.

Recovery: :func:`recover_bag` takes one bag directory, reads every message that can be read
from each of its storage files (what metadata.yaml lists, and what a killed recorder left
beside it; a torn MCAP up to where it is torn) and writes them into a new, complete bag beside
it (``NAME_recovered``) or where asked. It never writes, moves or deletes anything in the bag:
a folder of bags, a file or anything else but one bag directory is refused untouched, and a
healthy bag is left as it is, with nothing written.
"""

from __future__ import annotations

from binascii import crc32
import contextlib
import copy
import logging
import math
import os
from pathlib import Path
import shutil
import sqlite3
import struct
import tempfile
from typing import Iterator
from typing import NamedTuple
import urllib.parse

from rosbags.highlevel import AnyReader
from rosbags.interfaces import Nodetype
from rosbags.interfaces import Qos
from rosbags.interfaces import QosDurability
from rosbags.interfaces import QosHistory
from rosbags.interfaces import QosLiveliness
from rosbags.interfaces import QosReliability
from rosbags.interfaces import QosTime
from rosbags.rosbag2 import StoragePlugin
from rosbags.rosbag2 import Writer
from rosbags.typesys import get_types_from_msg
from rosbags.typesys import Stores
from rosbags.typesys import get_typestore
from rosbags.typesys.store import Typestore
import yaml

from de_bringup.bag.durable import DurableMcapStorage
from de_bringup.bag.durable import DurableSqlite3Storage
from de_bringup.bag.durable import DurableWriter
from de_bringup.bag.durable import failure_text
from de_bringup.bag.durable import WRITE_FAILURES
from de_bringup.bag.durable import WriteStopped

INTERFACE_PACKAGE = 'de_interfaces'
STORAGES = {'mcap': StoragePlugin.MCAP, 'sqlite3': StoragePlugin.SQLITE3}
STORAGE_SUFFIXES = ('.mcap', '.db3')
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


_DELIMITER = '=' * 80 + '\n'


def _msg_file(msgtype: str) -> Path | None:
    """The installed ``.msg`` file of ``pkg/msg/Name`` (None if there is none)."""
    pkg, _, name = msgtype.split('/')
    if pkg == INTERFACE_PACKAGE:
        path = interface_msg_dir() / f'{name}.msg'
        return path if path.is_file() else None
    try:
        from ament_index_python.packages import get_package_share_directory
        path = Path(get_package_share_directory(pkg)) / 'msg' / f'{name}.msg'
    except Exception:  # noqa: BLE001 - no ament index, or no such package: none
        return None
    return path if path.is_file() else None


def _dependencies(typestore: Typestore, msgtype: str) -> list[str]:
    """The message types ``msgtype``'s fields name directly, sorted (rosbag2's order)."""
    found = set()
    for _, desc in typestore.fielddefs[msgtype][1]:
        while desc[0] in (Nodetype.ARRAY, Nodetype.SEQUENCE):
            desc = desc[1][0]
        if desc[0] == Nodetype.NAME:
            found.add(desc[1])
    return sorted(found, key=lambda t: t.replace('/msg/', '/'))


def message_definition(typestore: Typestore, msgtype: str) -> str:
    """
    The ``ros2msg`` definition of ``msgtype`` as rosbag2 writes it: the ``.msg`` file as it is
    (comments, and so the units, kept), then each type it uses, depth first, after a line of 80
    ``=`` and ``MSG: pkg/Name``. A type whose ``.msg`` file is not installed gets rosbags'
    text (without comments).

    :raises KeyError: ``msgtype`` is not in ``typestore``.
    """
    generated: dict[str, str] = {}

    def text(name: str) -> str:
        path = _msg_file(name)
        if path is not None:
            return path.read_text()
        if not generated:  # rosbags' sections: the type first, then 'MSG: pkg/Name' ones
            head, *rest = typestore.generate_msgdef(msgtype, ros_version=2)[0].split(_DELIMITER)
            generated[msgtype] = head
            for section in rest:
                title, _, body = section.partition('\n')
                pkg, _, short = title.removeprefix('MSG: ').partition('/')
                generated[f'{pkg}/msg/{short}'] = body
        return generated.get(name, '')

    seen: set[str] = set()

    def definition(name: str) -> str:
        result = text(name)
        for dep in _dependencies(typestore, name):
            if dep not in seen:
                seen.add(dep)
                result += '\n' + _DELIMITER + 'MSG: ' + dep.replace('/msg/', '/') + '\n'
                result += definition(dep)
        return result

    return definition(msgtype)


def _duration(value) -> QosTime:
    """A QoS duration (an rclpy Duration, or ns) as rosbag2 writes it: sec and nsec."""
    ns = int(getattr(value, 'nanoseconds', value))
    return QosTime(ns // 1_000_000_000, ns % 1_000_000_000)


def offered_qos(profile) -> Qos:
    """
    One offered QoS profile as a bag keeps it.

    :param profile: an object with the attributes of rclpy's ``QoSProfile`` (what
        ``Node.get_publishers_info_by_topic`` gives in ``TopicEndpointInfo.qos_profile``):
        ``history``, ``depth``, ``reliability``, ``durability``, ``liveliness`` (enums or
        their rmw values), ``deadline``, ``lifespan``, ``liveliness_lease_duration``
        (Durations or ns) and ``avoid_ros_namespace_conventions``.
    """
    def policy(enum, value):
        try:
            return enum(int(value))
        except ValueError:
            return enum['UNKNOWN']

    return Qos(policy(QosHistory, profile.history), int(profile.depth),
               policy(QosReliability, profile.reliability),
               policy(QosDurability, profile.durability), _duration(profile.deadline),
               _duration(profile.lifespan), policy(QosLiveliness, profile.liveliness),
               _duration(profile.liveliness_lease_duration),
               bool(profile.avoid_ros_namespace_conventions))


def replay_qos(profiles, default_depth: int) -> Qos | None:
    """
    The QoS to offer when a topic is replayed, chosen from its recorded offers as ``ros2 bag
    play`` chooses (rosbag2's ``adapt_offer_to_recorded_offers``).

    :param profiles: the topic's recorded ``offered_qos_profiles`` (rosbags ``Qos``).
    :param default_depth: the keep-last depth used where the recorded history is not known
        (discovery gives none: ``unknown``, depth 0).
    :returns: the one profile all publishers offered (the policies that decide whether a
        subscription matches: reliability, durability, deadline, liveliness and its lease), with
        the recorded history and depth where they are known; None (the player's default:
        reliable, volatile) when nothing was recorded or the publishers differed.
    """
    profiles = list(profiles)
    if not profiles:
        return None
    first = profiles[0]
    if any((p.reliability, p.durability, p.deadline, p.liveliness, p.liveliness_lease_duration)
           != (first.reliability, first.durability, first.deadline, first.liveliness,
               first.liveliness_lease_duration) for p in profiles[1:]):
        return None
    if first.history == QosHistory.KEEP_ALL or (
            first.history == QosHistory.KEEP_LAST and first.depth > 0):
        return first
    return first._replace(history=QosHistory.KEEP_LAST, depth=default_depth)


# libyaml's emitter: metadata.yaml is rewritten at every rotation and lists every segment.
_YAML_LOADER = getattr(yaml, 'CSafeLoader', yaml.SafeLoader)
_YAML_DUMPER = getattr(yaml, 'CSafeDumper', yaml.SafeDumper)


def _count(where: str, value) -> int:
    """A message count of metadata.yaml: an integer >= 0, else the field is named."""
    if isinstance(value, bool) or not isinstance(value, int) or value < 0:
        raise ValueError(f'{where} must be a message count (an integer >= 0), got {value!r}')
    return value


def _nanoseconds(where: str, entry, key: str) -> None:
    if entry is None:
        return
    value = entry.get(key) if isinstance(entry, dict) else entry
    if isinstance(value, bool) or not isinstance(value, int):
        raise ValueError(f'{where}.{key} must be an integer number of nanoseconds, '
                         f'got {value!r}')


def _check_metadata(info) -> None:
    """
    The fields of ``rosbag2_bagfile_information`` the tools read have the types rosbag2
    writes (counts and times integers, file paths strings), else :class:`ValueError` naming
    the first field that has not: rosbags would pass ``message_count: lots`` on as it is.
    """
    if not isinstance(info, dict):
        raise ValueError('rosbag2_bagfile_information is not a mapping')
    if 'message_count' in info:
        _count('message_count', info['message_count'])
    _nanoseconds('starting_time', info.get('starting_time'), 'nanoseconds_since_epoch')
    _nanoseconds('duration', info.get('duration'), 'nanoseconds')
    paths = info.get('relative_file_paths', [])
    if not isinstance(paths, list) or not all(isinstance(n, str) and n for n in paths):
        raise ValueError(f'relative_file_paths must be a list of file names, got {paths!r}')
    for key in ('topics_with_message_count', 'files'):
        entries = info.get(key) or []
        if not isinstance(entries, list) or not all(isinstance(e, dict) for e in entries):
            raise ValueError(f'{key} must be a list of mappings')
        for k, entry in enumerate(entries):
            if 'message_count' in entry:
                _count(f'{key}[{k}].message_count', entry['message_count'])
    for k, entry in enumerate(info.get('files') or []):
        if not isinstance(entry.get('path', ''), str):
            raise ValueError(f'files[{k}].path must be a file name, got {entry["path"]!r}')
        _nanoseconds(f'files[{k}].starting_time', entry.get('starting_time'),
                     'nanoseconds_since_epoch')
        _nanoseconds(f'files[{k}].duration', entry.get('duration'), 'nanoseconds')


def _load_metadata(path: Path) -> dict:
    """
    The ``rosbag2_bagfile_information`` of a ``metadata.yaml``, its counts, times and file
    names checked (:func:`_check_metadata`).
    """
    try:
        info = yaml.load(path.read_text(), Loader=_YAML_LOADER)['rosbag2_bagfile_information']
    except Exception as err:  # noqa: BLE001 - YAML and key errors alike
        msg = f'{path}: unreadable rosbag2 metadata ({type(err).__name__}: {err})'
        raise BagError(msg.replace('\n', ' ')) from None
    try:
        _check_metadata(info)
    except ValueError as err:
        raise BagError(f'{path}: unusable rosbag2 metadata: {err}'.replace('\n', ' ')) from None
    return info


def bag_custom_data(path: Path | str) -> dict[str, str]:
    """The ``custom_data`` of a bag's ``metadata.yaml`` (empty without one, or unreadable)."""
    try:
        info = _load_metadata(_bag_directory(path) / 'metadata.yaml')
    except (BagError, OSError):
        return {}
    custom = info.get('custom_data') or {}
    return {str(k): str(v) for k, v in custom.items()} if isinstance(custom, dict) else {}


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
        custom = {**(total.get('custom_data') or {}), **(segment.get('custom_data') or {})}
        if custom:  # a key set while a later segment was written (the recorder's bench info)
            merged['custom_data'] = custom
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


# An MCAP Message record's head: opcode 0x05, record length (uint64), channel id (uint16),
# sequence (uint32), log time and publish time (uint64 ns); the serialised message follows.
_MCAP_MESSAGE = struct.Struct('<BQHIQQ')
_MCAP_MESSAGE_FIELDS = 2 + 4 + 8 + 8  # the record length without the message
_MCAP_CHUNK_BYTES = 2**20  # rosbags closes a chunk once it holds more than this


class LeanMcapStorage(DurableMcapStorage):
    """
    rosbags' MCAP storage (schemas, channels, chunks, indexes, summary: all its own) with
    :meth:`write` packing a message record in one ``struct`` call: the same bytes in the same
    chunk, the same message index entry and statistics as rosbags' ``McapWriter.write``; a
    chunk is written whole or not at all (:class:`~de_bringup.bag.durable.DurableMcapStorage`).
    """

    def write(self, connection, timestamp: int, data: bytes) -> None:
        """Append one serialised message (``timestamp`` ns) to the open chunk."""
        chunk = self.chunk
        bio = chunk.bio
        cid = connection.id
        self.message_start_time = min(timestamp, self.message_start_time)
        self.message_end_time = max(timestamp, self.message_end_time)
        self.channel_stats[cid] += 1
        chunk.message_start_time = min(timestamp, chunk.message_start_time)
        chunk.message_end_time = max(timestamp, chunk.message_end_time)
        offset = bio.tell()
        chunk.msgs[cid].append((timestamp, offset))
        bio.write(_MCAP_MESSAGE.pack(0x05, _MCAP_MESSAGE_FIELDS + len(data), cid, 0, timestamp,
                                     timestamp))
        bio.write(data)
        if bio.tell() > _MCAP_CHUNK_BYTES:
            self.close_chunk()


class LeanWriter(DurableWriter):
    """
    rosbags' rosbag2 writer (metadata.yaml, connections), MCAP by :class:`LeanMcapStorage`,
    SQLite3 committed at a bounded interval (:mod:`de_bringup.bag.durable`).
    """

    STORAGE_PLUGINS = {**Writer.STORAGE_PLUGINS, StoragePlugin.MCAP: LeanMcapStorage,
                       StoragePlugin.SQLITE3: DurableSqlite3Storage}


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

    A topic's connection (MCAP schema and channel, SQLite3 topic row) is written with its first
    message, or when the storage file is closed if it has none, so that the QoS its publishers
    offered, known once one is there, goes with it (:meth:`set_offered_qos`).

    A write that fails for the storage (disk full, any ``OSError``: :data:`WRITE_FAILURES`)
    stops the recording: the bag is closed at the storage's last commit (an MCAP chunk, an
    SQLite3 transaction of at most 256 KiB or 1 s), ``counts`` are what it holds, ``stopped``
    says why in one line and ``stop_note`` what could not be finished ('' when metadata.yaml
    was written; else ``de_bag recover`` reads the bag). No segment is opened after it, and
    later writes return False (counted in ``not_written``, not in ``failures``).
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
        if self.path.exists() or self.path.is_symlink():
            msg = f'{self.path} exists already: choose another bag name or remove it'
            raise BagError(msg)
        self._typestore = typestore
        self._storage = storage
        self._segment_ns = int(round(segment_duration * 1e9))
        self._segment_start: int | None = None
        self._topics: dict[str, str] = {}
        self._definitions: dict[str, tuple[str, str]] = {}  # msgtype -> (msgdef, RIHS01)
        self._qos: dict[str, tuple[Qos, ...]] = {}
        self._connections: dict[str, object] = {}  # of the storage file being written
        self.counts: dict[str, int] = {}
        self.segments = 0  # closed segments
        self.failures = 0
        self.last_error = ''
        self.closed = False
        self.stopped = ''  # why a failed write ended the recording ('' while it goes on)
        self.stop_note = ''  # what could not be finished then ('' : metadata.yaml written)
        self.not_written = 0  # messages given after it stopped
        self.kept_end_ns: int | None = None  # then: the stamp of the last message kept
        self._writer: Writer | None = None
        self._metadata: dict | None = None  # of the closed segments, as on disk
        self._custom: dict[str, str] = {}  # metadata.yaml custom_data, of every segment
        try:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            if self._segment_ns:
                self.path.mkdir()
                self._open_segment()
            else:
                self._writer = LeanWriter(self.path, version=9,
                                          storage_plugin=STORAGES[storage])
                self._writer.open()
        except OSError as err:  # read-only, /sys, a file on the way, no permission, disk full
            self._remove_if_empty()
            msg = f'{self.path}: cannot create the bag ({err.strerror or err})'
            raise BagError(msg) from None

    def _remove_if_empty(self) -> None:
        """Remove what a failed start created: the bag directory, if nothing is in it."""
        for directory in (self.path / f'{self.path.name}_0', self.path):
            with contextlib.suppress(OSError):
                if directory.is_dir() and not directory.is_symlink() and not any(
                        directory.iterdir()):
                    directory.rmdir()

    @property
    def segment_duration(self) -> float:
        """s of receive time per segment (0: one storage file)."""
        return self._segment_ns * 1e-9

    def _open_segment(self) -> None:
        writer = LeanWriter(self.path / f'{self.path.name}_{self.segments}', version=9,
                            storage_plugin=STORAGES[self._storage])
        writer.open()
        for key, value in self._custom.items():
            writer.set_custom_data(key, value)
        self._writer = writer
        self._connections = {}
        self._segment_start = None

    def _connection(self, topic: str):
        """The topic's connection in the storage file being written, added at first use."""
        conn = self._connections.get(topic)
        if conn is None:
            msgtype = self._topics[topic]
            msgdef, digest = self._definitions[msgtype]
            conn = self._writer.add_connection(topic, msgtype, msgdef=msgdef, rihs01=digest,
                                               offered_qos_profiles=self._qos[topic])
            self._connections[topic] = conn
        return conn

    def _finish_connections(self) -> None:
        """Add the topics that had no message, so that the file lists every topic."""
        for topic in self._topics:
            try:
                self._connection(topic)
            except WRITE_FAILURES:
                raise  # the storage rolled back to its last commit: the recording stops
            except Exception as err:  # noqa: BLE001 - the file must be closed whatever this does
                self.failures += 1
                self.last_error = f'{topic}: {type(err).__name__}: {err}'

    def _close_segment(self) -> None:
        writer = self._writer
        if writer is None:
            return
        self._finish_connections()
        writer.close()  # a failed write leaves it in self._writer, for _stop
        self._writer = None
        self._metadata = _fold_segment(self.path, writer.path, self._metadata)
        self.segments += 1

    def _rotate(self) -> None:
        try:
            self._close_segment()
        except WRITE_FAILURES:
            raise  # the disk: the recording stops here (write), no new segment
        except Exception as err:  # noqa: BLE001 - a lost segment must not end the recording
            self.failures += 1
            self.last_error = f'closing segment {self.segments}: {type(err).__name__}: {err}'
            self.segments += 1
            self._writer = None
        try:
            self._open_segment()
        except WRITE_FAILURES as err:  # nothing in it yet: leave no directory behind
            directory = self.path / f'{self.path.name}_{self.segments}'
            shutil.rmtree(directory, ignore_errors=True)
            msg = f'{directory}: cannot open segment {self.segments}: {failure_text(err)}'
            raise WriteStopped(msg) from None

    def _stop(self, err: BaseException) -> None:
        """A write failed for the storage: close the bag at its last commit, write no more."""
        self.closed = True
        self.stopped = failure_text(err)
        if str(self.path) not in self.stopped:  # rosbags' metadata.yaml gives no file name
            self.stopped = f'{self.path}: {self.stopped}'
        writer, self._writer = self._writer, None
        if self._metadata is not None and self._metadata['message_count']:
            self.kept_end_ns = (self._metadata['starting_time']['nanoseconds_since_epoch']
                                + self._metadata['duration']['nanoseconds'])
        if writer is None:  # failed between closing a segment and indexing it, or opening one
            if self._segment_ns and any(
                    (self.path / f'{self.path.name}_{self.segments}').glob('*')):
                self.stop_note = f'segment {self.segments} not indexed'
            return
        lost = writer.uncommitted()
        for topic, conn in self._connections.items():
            self.counts[topic] -= lost.get(conn.id, 0)
        self.stop_note = writer.close_after_failure()
        if sum(writer.counts.values()):
            self.kept_end_ns = max(writer.max_timestamp, self.kept_end_ns or 0)
        if self._segment_ns and not self.stop_note:
            try:
                self._metadata = _fold_segment(self.path, writer.path, self._metadata)
                self.segments += 1
            except (OSError, BagError) as fold_err:
                self.stop_note = (f'segment {self.segments} not indexed '
                                  f'({failure_text(fold_err)})')
        elif self._segment_ns:
            self.stop_note = f'segment {self.segments} {self.stop_note}'

    def add_topic(self, topic: str, msgtype: str, offered_qos_profiles=()) -> None:
        """
        Register ``topic`` with its type (``pkg/msg/Name``) before writing to it.

        :param offered_qos_profiles: what its publishers offer (rosbags ``Qos``, see
            :func:`offered_qos`), if known already; else :meth:`set_offered_qos` later.
        """
        if topic in self._topics:
            return
        if msgtype not in self._typestore.types:
            msg = f'{topic}: type {msgtype} is unknown to the typestore'
            raise BagError(msg)
        if msgtype not in self._definitions:
            self._definitions[msgtype] = (message_definition(self._typestore, msgtype),
                                          self._typestore.hash_rihs01(msgtype))
        self._topics[topic] = msgtype
        self._qos[topic] = tuple(offered_qos_profiles)
        self.counts[topic] = 0

    def set_offered_qos(self, topic: str, profiles) -> None:
        """
        The QoS profiles the publishers of ``topic`` offer (one per publisher, rosbags ``Qos``:
        :func:`offered_qos`), kept in the bag as rosbag2 keeps them. Give them before the
        topic's first message: the storage file holds them from then on.

        :raises BagError: ``topic`` is not registered or has messages written already.
        """
        if topic not in self._topics:
            raise BagError(f'{topic}: not a topic of this bag (add_topic first)')
        if self.counts[topic] or topic in self._connections:
            raise BagError(f'{topic}: messages are already written: its offered QoS is fixed')
        self._qos[topic] = tuple(profiles)

    def set_custom_data(self, key: str, value: str) -> None:
        """Set ``key: value`` in the bag's ``custom_data`` (metadata.yaml) before it closes."""
        self._custom[key] = value
        if self._writer is not None:
            self._writer.set_custom_data(key, value)

    def write(self, topic: str, timestamp_ns: int, data: bytes) -> bool:
        """
        Write one serialized message; a failure is counted, not raised.

        :returns: True if the message was written.
        """
        if self.closed:
            self.not_written += bool(self.stopped)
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
            self._writer.write(self._connection(topic), timestamp_ns, data)
        except WRITE_FAILURES as err:  # the disk is full: stop at the last commit
            self._stop(err)
            self.not_written += 1
            return False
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
        try:
            if self._segment_ns:
                self._close_segment()
            else:
                self._finish_connections()
                self._writer.close()
        except WRITE_FAILURES as err:  # the disk filled at the end: close at the last commit
            self._stop(err)
        self.closed = True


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
        try:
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
        except FileNotFoundError:
            # a live recorder moved it while we looked (a segment is renamed into place
            # when it closes): it is in the next listing
            continue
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
    path = _bag_directory(path)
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


ROS1_MAGIC = b'#ROSBAG V2.0'


def _is_ros1_bag(path: Path) -> bool:
    try:
        with open(path, 'rb') as handle:
            return handle.read(len(ROS1_MAGIC)) == ROS1_MAGIC
    except OSError:
        return False


def ros1_bag_error(path: Path | str) -> BagError | None:
    """
    The one-line error for a ROS 1 bag given as a bag (the file, or a folder holding such
    files and no rosbag2 metadata), else None: a ROS 1 bag is neither broken nor a killed
    recording, it needs converting.
    """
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
        f'{path} holds ROS 1 bags ({_names([p.name for p in found])}), no rosbag2 bag')
    return BagError(f'{where}: the tools read rosbag2 bags (MCAP or SQLite3); convert it '
                    f'first: rosbags-convert --src {found[0]} --dst {found[0].with_suffix("")}')


def _bag_directory(path: Path | str) -> Path:
    """
    ``path`` as a bag directory to read; a missing path or a file is refused in one line.

    A file is never taken for the directory it lies in: that directory may be another bag,
    or none (a file path silently read as its folder's bag gave the wrong data). A ROS 1
    bag is named as one (:func:`ros1_bag_error`).
    """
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


def open_bag(path: Path | str) -> AnyReader:
    """
    Open a bag for reading (MCAP or SQLite3); close it with :func:`closing_bag` or ``close()``.

    A segmented bag reads as one bag, its closed segments in order; a segment a killed
    recorder left is skipped with one warning line.

    :raises BagError: the bag is missing, empty, truncated or not a rosbag2 recording.
    """
    path = _bag_directory(path)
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


# Recovery (de_bag recover): one bag directory in, a new bag out. Nothing here writes, moves or
# deletes anything in the bag given; the new bag is written in a staging directory of its own
# beside the output and renamed into place when it is complete.

RECOVERED_SUFFIX = '_recovered'
MCAP_MAGIC = b'\x89MCAP0\r\n'
SQLITE_MAGIC = b'SQLite format 3\x00'
_TORN = 'torn: it ends without its footer (written at a kill, or cut short)'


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


class _Channel(NamedTuple):
    topic: str
    msgtype: str
    encoding: str    # serialization format, cdr
    msgdef: str      # '' if the file has none
    qos: str         # offered_qos_profiles as stored ('' if none)
    digest: str      # RIHS01 hash ('' if the file does not give it)


def _is_storage_file(path: Path) -> bool:
    return path.suffix in STORAGE_SUFFIXES and path.is_file() and not path.is_symlink()


def _bag_like(path: Path) -> bool:
    """A directory with a storage file or a metadata.yaml directly inside."""
    try:
        return any(_is_storage_file(p) or p.name == 'metadata.yaml' for p in path.iterdir())
    except OSError:
        return False


def _names(names: list[str]) -> str:
    return ', '.join(names[:4]) + (f' and {len(names) - 4} more' if len(names) > 4 else '')


def _recovery_sources(bag: Path) -> tuple[dict | None, str, list[tuple[Path, str, int]]]:
    """
    Check that ``bag`` is one bag directory and list its storage files, reading nothing else.

    A bag directory holds ``metadata.yaml`` and/or storage files (``.mcap``, ``.db3``) directly,
    or the segment directory a killed recorder leaves (``NAME_K/NAME_K.mcap``, NAME the prefix
    of the bag's segments; the recorder leaves one at most, so two or more are bags). A
    sub-directory without storage files or metadata.yaml is the user's and is left alone; one
    that is a bag itself makes ``bag`` a folder of bags, which is refused.

    :returns: (metadata or None, a note on unreadable metadata, [(file, state, listed count)]).
    :raises BagError: ``bag`` is missing, a file, not a bag directory or holds other bags.
    """
    bag = _bag_directory(bag)
    entries = sorted(bag.iterdir(), key=lambda p: _segment_order(p.name))
    direct = [e for e in entries if _is_storage_file(e)]
    meta = bag / 'metadata.yaml'
    info, note = None, ''
    if meta.is_file():
        try:
            info = _load_metadata(meta)
            listed_names = [Path(n).name for n in info['relative_file_paths']]
        except (BagError, KeyError, TypeError) as err:
            info, note = None, f'metadata.yaml unreadable ({type(err).__name__})'
    if info is None:
        listed_names = []
    prefixes = {bag.name} | {_segment_order(n)[0] for n in listed_names + [e.name for e in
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
            raise BagError(f'{bag} is a folder of bags ({_names(bags)}), not a bag: recover '
                           f'takes one bag directory, e.g. {bag / bags[0]}; nothing changed')
        raise BagError(f'{bag} holds other bags ({_names(bags)}): recover takes one bag '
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
                         for f in _load_metadata(entry / 'metadata.yaml').get('files', [])}
        for path in sorted(p for p in entry.iterdir() if _is_storage_file(p)):
            if path.name not in seen:  # moved up at a rotation: read once, from the top
                seen.add(path.name)
                others.append((path, state, -1 if state == 'incomplete'
                               else inner.get(path.name, -1)))
    others.sort(key=lambda s: _segment_order(s[0].name))
    return info, note, sources + others


def _string(buf, pos: int) -> tuple[str, int]:
    (size,) = struct.unpack_from('<I', buf, pos)
    end = pos + 4 + size
    if end > len(buf):
        raise ValueError('string past the end of its record')
    return bytes(buf[pos + 4:end]).decode(), end


class _McapScan:
    """
    Read the records of an MCAP file one by one, tolerating a torn end and damaged chunks.

    :param sink: called with (channel, log time, data) for every message (None: count only).
    """

    def __init__(self, sink) -> None:
        self.sink = sink
        self.schemas: dict[int, tuple[str, str, str]] = {}
        self.channels: dict[int, _Channel] = {}
        self.messages = 0
        self.orphans = 0  # messages of a channel (or schema) never seen
        self.notes: list[str] = []

    def record(self, op: int, body) -> None:
        if op == 0x03:  # Schema
            (sid,) = struct.unpack_from('<H', body, 0)
            name, pos = _string(body, 2)
            encoding, pos = _string(body, pos)
            (size,) = struct.unpack_from('<I', body, pos)
            self.schemas[sid] = (name, encoding,
                                 bytes(body[pos + 4:pos + 4 + size]).decode(errors='replace'))
        elif op == 0x04:  # Channel
            cid, sid = struct.unpack_from('<HH', body, 0)
            topic, pos = _string(body, 4)
            encoding, pos = _string(body, pos)
            (size,) = struct.unpack_from('<I', body, pos)
            pos, end, meta = pos + 4, pos + 4 + size, {}
            while pos < end:
                key, pos = _string(body, pos)
                meta[key], pos = _string(body, pos)
            schema = self.schemas.get(sid)
            if schema is not None:
                self.channels[cid] = _Channel(topic, schema[0], encoding or 'cdr', schema[2],
                                              meta.get('offered_qos_profiles', ''), '')
        elif op == 0x05:  # Message
            cid, _, log_time, _ = struct.unpack_from('<HIQQ', body, 0)
            channel = self.channels.get(cid)
            if channel is None:
                self.orphans += 1
                return
            if self.sink is not None:
                self.sink(channel, log_time, bytes(body[22:]))
            self.messages += 1

    def records(self, buf) -> int:
        """Read the complete records at the start of ``buf``; returns the bytes read."""
        pos = 0
        while pos + 9 <= len(buf):
            (size,) = struct.unpack_from('<Q', buf, pos + 1)
            if pos + 9 + size > len(buf):
                break
            try:
                self.record(buf[pos], buf[pos + 9:pos + 9 + size])
            except (struct.error, ValueError):
                self.notes.append('a damaged record')
                break
            pos += 9 + size
        return pos

    def chunk(self, body, torn: bool) -> int:
        """Read the records of a chunk (``torn``: cut short); returns the bytes of it read."""
        try:
            _, _, size, crc = struct.unpack_from('<QQQI', body, 0)
            compression, pos = _string(body, 28)
            (length,) = struct.unpack_from('<Q', body, pos)
        except (struct.error, ValueError):
            return 0
        pos += 8
        records = body[pos:pos + length]
        whole = len(records) == length
        if compression:
            from rosbags.rosbag2.storage_mcap import decompress
            if not whole:
                self.notes.append(f'a {compression} chunk cut short cannot be read in part')
                return 0
            try:
                records = decompress(bytes(records), compression, size, crc)
            except Exception as err:  # noqa: BLE001 - unknown codec, bad data or checksum
                self.notes.append(f'an unreadable chunk ({type(err).__name__}: {err})')
                return 0
            return len(body) if self.records(records) == len(records) else 0
        if whole and crc and crc32(records) != crc:
            self.notes.append('a chunk with a wrong checksum')
            return 0
        read = self.records(records)
        return len(body) if whole and read == length else pos + read


def _scan_mcap(path: Path, sink) -> tuple[int, int, str]:
    """
    Every readable message of an MCAP file, in file order.

    :param sink: called with (channel, log time, data) for every message (None: count only).
    :returns: (messages, bytes unreadable, '' or why not all could be read).
    """
    scan = _McapScan(sink)
    with open(path, 'rb') as handle:
        size = os.fstat(handle.fileno()).st_size
        if not size:
            return 0, 0, 'empty (0 bytes)'
        if handle.read(8) != MCAP_MAGIC:
            return 0, size, 'not an MCAP file (no MCAP magic at its start)'
        read, pos, torn = 8, 8, True
        while True:
            head = handle.read(9)
            if len(head) < 9:
                break
            op = head[0]
            (length,) = struct.unpack_from('<Q', head, 1)
            body = handle.read(min(length, max(0, size - pos - 9)))
            if len(body) < length:
                got = scan.chunk(body, torn=True) if op == 0x06 else 0
                read += 9 + got if got else 0
                break
            pos += 9 + length
            if op == 0x06:
                got = scan.chunk(body, torn=False)
                read += 9 + got if got else 0
            elif op == 0x02:  # Footer, then the closing magic
                read += 9 + length
                if handle.read(8) == MCAP_MAGIC:
                    read, torn = read + 8, False
                break
            else:
                try:
                    scan.record(op, body)
                    read += 9 + length
                except (struct.error, ValueError):
                    scan.notes.append('a damaged record')
    notes = ([_TORN] if torn else []) + sorted(set(scan.notes))
    if scan.orphans:
        notes.append(f'{scan.orphans} message(s) of a channel whose record is lost')
    return scan.messages, size - read, '; '.join(notes)


def _sqlite_rows(conn: sqlite3.Connection, notes: list[str]) -> Iterator[tuple]:
    """
    (topic id, timestamp, data) of every message that can be read, by id.

    One scan of the table first; where it breaks (a page missing or damaged), the ids from
    there on are read in blocks, and a block that fails id by id, until 64 blocks in a row
    give no message.
    """
    last = 0
    try:
        for mid, tid, stamp, data in conn.execute(
                'SELECT id, topic_id, timestamp, data FROM messages ORDER BY id'):
            last = mid
            yield tid, stamp, data
        return
    except sqlite3.DatabaseError as err:
        reason = str(err)
    block, empty, failed = 256, 0, []
    query = 'SELECT id, topic_id, timestamp, data FROM messages WHERE '
    while empty < 64:
        start = last + 1 + empty * block
        try:
            rows = conn.execute(query + 'id >= ? AND id < ? ORDER BY id',
                                (start, start + block)).fetchall()
        except sqlite3.DatabaseError:
            rows = []
            for mid in range(start, start + block):
                try:
                    rows += conn.execute(query + 'id = ?', (mid,)).fetchall()
                except sqlite3.DatabaseError:
                    failed.append(mid)
        if rows:
            empty, last = 0, rows[-1][0]
            for _, tid, stamp, data in rows:
                yield tid, stamp, data
        else:
            empty += 1
    inside = sum(1 for mid in failed if mid < last)
    notes.append(f'damaged ({reason}): '
                 + (f'{inside} message id(s) unreadable between readable ones, ' if inside
                    else '') + f'none readable after id {last}')


def _scan_sqlite(path: Path, sink) -> tuple[int, int, str]:
    """
    Every message of an SQLite3 storage file that can be read, in the order written.

    The file is opened ``immutable`` (SQLite writes nothing, not even a lock). If a journal of
    a killed writer lies beside it, or the file is shorter than its header says (cut short),
    a copy in a temporary directory is opened instead: SQLite's rollback of an uncommitted
    part happens to the copy, and a short copy is padded with zeros to its size, so that the
    pages that are there can be read.

    :returns: (messages, bytes unreadable (-1: an unknown part), '' or why not all were read).
    """
    size = path.stat().st_size
    if not size:
        return 0, 0, 'empty (0 bytes)'
    with open(path, 'rb') as handle:
        header = handle.read(100)
    if header[:16] != SQLITE_MAGIC or len(header) < 100:
        return 0, size, 'not an SQLite3 database'
    page = struct.unpack_from('>H', header, 16)[0]
    page = 65536 if page == 1 else page
    expected = page * struct.unpack_from('>I', header, 28)[0]
    sidecars = [path.with_name(path.name + s) for s in ('-journal', '-wal')
                if path.with_name(path.name + s).is_file()]
    count, orphans, notes = 0, 0, []
    with tempfile.TemporaryDirectory(prefix='de_bag_recover_') as tmp:
        if sidecars or size < expected:
            for src in [path, *sidecars]:
                shutil.copyfile(src, Path(tmp) / src.name)
            if size < expected:
                with open(Path(tmp) / path.name, 'r+b') as handle:
                    handle.truncate(expected)
                notes.append(f'cut short: {expected - size} of its {expected} bytes missing')
            if sidecars:
                notes.append(f'a killed writer left {sidecars[0].name}: its uncommitted '
                             'messages are lost')
            uri = f'file:{urllib.parse.quote(str(Path(tmp) / path.name))}'
        else:
            uri = f'file:{urllib.parse.quote(str(path.resolve()))}?immutable=1'
        try:
            conn = sqlite3.connect(uri, uri=True)
        except sqlite3.Error as err:
            return 0, size, f'cannot open the SQLite3 database ({err})'
        try:
            tables = {r[0] for r in conn.execute("SELECT name FROM sqlite_master WHERE type = "
                                                 "'table'")}
            columns = {r[1] for r in conn.execute('PRAGMA table_info(topics)')}
            digest = 'type_description_hash' if 'type_description_hash' in columns else "''"
            qos = 'offered_qos_profiles' if 'offered_qos_profiles' in columns else "''"
            defs = {}
            if 'message_definitions' in tables:
                defs = {t: d for t, d in conn.execute(
                    'SELECT topic_type, encoded_message_definition FROM message_definitions')}
            channels = {
                tid: _Channel(name, msgtype, fmt or 'cdr', defs.get(msgtype, ''), q or '',
                              h or '')
                for tid, name, msgtype, fmt, q, h in conn.execute(
                    f'SELECT id, name, type, serialization_format, {qos}, {digest} '
                    'FROM topics')}
        except sqlite3.Error as err:
            conn.close()
            return 0, size, '; '.join(notes + [f'its tables cannot be read ({err})'])
        try:
            for tid, stamp, data in _sqlite_rows(conn, notes):
                channel = channels.get(tid)
                if channel is None:
                    orphans += 1
                    continue
                if sink is not None:
                    sink(channel, stamp, bytes(data))
                count += 1
        finally:
            conn.close()
    if orphans:
        notes.append(f'{orphans} message(s) of an unknown topic id')
    damaged = any(n.startswith('damaged') for n in notes) or size < expected
    return count, -1 if damaged else 0, '; '.join(notes)


def _scan(path: Path, sink) -> tuple[int, int, str]:
    try:
        if path.suffix == '.db3':
            return _scan_sqlite(path, sink)
        return _scan_mcap(path, sink)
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
                           f'{_names(foreign)}); nothing changed')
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

    def _connection(self, channel: _Channel):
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

    def __call__(self, channel: _Channel, stamp: int, data: bytes) -> None:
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

    The bag's storage files are read in order: the ones metadata.yaml lists, then the ones it
    does not (a file a killed recorder left, the segment directories of a kill during a
    rotation or while a segment was written). An MCAP file is read record by record up to
    where it is torn, the readable part of a torn last chunk included; an SQLite3 file gives
    its committed messages. If every file is whole and holds what metadata.yaml says, the bag
    is healthy and nothing is written. Otherwise the messages go, in that order, into one
    storage file (MCAP; SQLite3 if every file read is one) of a new bag at ``output``, with its
    metadata.yaml.

    :param path: the bag directory.
    :param output: the new bag's directory (default: ``NAME_recovered`` beside the bag).
    :param force: replace ``output`` if it exists and is a bag (only its metadata.yaml and
        storage files inside), never anything else.
    :raises BagError: ``path`` is not one bag directory (missing, a file, not a bag, or holding
        other bags); nothing in it can be read; the output is inside the bag, exists (without
        ``force``) or is not a bag; the new bag cannot be written.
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
