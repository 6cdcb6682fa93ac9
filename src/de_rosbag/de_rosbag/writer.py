"""
One rosbag2 recording written message by message, in one storage file or in segments.

A segmented bag (``segment_duration`` > 0 s of receive time) is laid out as ``ros2 bag record
--max-bag-duration`` does: ``BAG/metadata.yaml``, closed ``BAG/BAG_K.mcap`` and the open
``BAG/BAG_N/BAG_N.mcap`` (a bag of its own until folded in), so a SIGKILL loses at most the open
segment. MCAP records byte for byte rosbags' (docs/BAGS.md).
"""

from __future__ import annotations

import contextlib
import math
from pathlib import Path
import shutil
import struct

from rosbags.interfaces import Qos
from rosbags.rosbag2 import StoragePlugin
from rosbags.rosbag2 import Writer
from rosbags.typesys.store import Typestore

from de_rosbag.durable import DurableMcapStorage
from de_rosbag.durable import DurableSqlite3Storage
from de_rosbag.durable import DurableWriter
from de_rosbag.durable import failure_text
from de_rosbag.durable import WRITE_FAILURES
from de_rosbag.durable import WriteStopped
from de_rosbag.metadata import fold_segment
from de_rosbag.typestore import BagError
from de_rosbag.typestore import message_definition

STORAGES = {'mcap': StoragePlugin.MCAP, 'sqlite3': StoragePlugin.SQLITE3}
# An MCAP Message record's head: opcode 0x05, record length (uint64), channel id (uint16),
# sequence (uint32), log time and publish time (uint64 ns); the serialised message follows.
_MCAP_MESSAGE = struct.Struct('<BQHIQQ')
_MCAP_MESSAGE_FIELDS = 2 + 4 + 8 + 8  # the record length without the message
_MCAP_CHUNK_BYTES = 2**20  # rosbags closes a chunk once it holds more than this


class LeanMcapStorage(DurableMcapStorage):
    """rosbags' MCAP storage, a record packed in one ``struct`` call: the same bytes."""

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
    """rosbags' rosbag2 writer: MCAP by :class:`LeanMcapStorage`, SQLite3 durable."""

    STORAGE_PLUGINS = {**Writer.STORAGE_PLUGINS, StoragePlugin.MCAP: LeanMcapStorage,
                       StoragePlugin.SQLITE3: DurableSqlite3Storage}


class BagWriter:
    """
    One rosbag2 recording, written message by message from raw CDR bytes.

    :param path: the bag directory to create; it must not exist.
    :param storage: ``mcap`` or ``sqlite3``; ``typestore``: knows every type to be written.
    :param segment_duration: s of receive time per segment (0: one file), on a grid from the first
        message (an earlier stamp restarts it).

    A topic's connection is written with its first message (or at close), with its offered QoS. A
    failing write (:data:`WRITE_FAILURES`) stops the recording at the last commit: ``counts`` are
    what the bag holds, ``stopped`` says why, ``stop_note`` what is unfinished; later writes return
    False.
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
        self._metadata = fold_segment(self.path, writer.path, self._metadata)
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
                self._metadata = fold_segment(self.path, writer.path, self._metadata)
                self.segments += 1
            except (OSError, BagError) as fold_err:
                self.stop_note = (f'segment {self.segments} not indexed '
                                  f'({failure_text(fold_err)})')
        elif self._segment_ns:
            self.stop_note = f'segment {self.segments} {self.stop_note}'

    def add_topic(self, topic: str, msgtype: str, offered_qos_profiles=()) -> None:
        """Register ``topic`` with its type (``pkg/msg/Name``) and, if known, its QoS."""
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
        The QoS each publisher of ``topic`` offers, before its first message.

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
        """Write one serialized message; True if written (a failure is counted, not raised)."""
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


