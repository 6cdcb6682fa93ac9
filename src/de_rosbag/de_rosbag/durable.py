"""
Storage that survives a failed write (a full disk): what was committed before stays readable.

:class:`DurableSqlite3Storage` commits every :data:`COMMIT_BYTES` or :data:`COMMIT_SECONDS` and
rolls a failed transaction back; :class:`DurableMcapStorage` writes each chunk whole or not at all;
:class:`DurableWriter` closes file and ``metadata.yaml`` at the last commit. The bytes are rosbags'
(docs/BAGS.md, "A full disk").
"""

from __future__ import annotations

import contextlib
from io import BytesIO
import os
import sqlite3
import time

from rosbags.rosbag2 import Writer
from rosbags.rosbag2.storage_mcap import McapWriter
from rosbags.rosbag2.storage_sqlite3 import Sqlite3Writer

COMMIT_BYTES = 2**18  # of message data per SQLite3 transaction at most (256 KiB)
COMMIT_SECONDS = 1.0  # wall time an SQLite3 transaction stays open at most


class WriteStopped(Exception):
    """A write to the storage failed (disk full, I/O error): the recording cannot go on."""


# What a failed write of a storage file raises: the recording stops at the last commit.
WRITE_FAILURES = (WriteStopped, OSError, sqlite3.Error)


def failure_text(err: BaseException) -> str:
    """One line naming a failed write (``x.db3: database or disk is full``)."""
    if isinstance(err, OSError) and err.strerror:
        where = f'{err.filename}: ' if err.filename else ''
        return f'{where}{err.strerror}'
    return ' '.join(str(err).split()) or type(err).__name__


class _WholeWrites:
    """An unbuffered file that writes everything it is given or raises (no short writes)."""

    def __init__(self, raw) -> None:
        self.raw = raw
        self.name = raw.name

    def write(self, data) -> int:
        view = memoryview(data).cast('B')
        done = 0
        while done < len(view):
            try:
                done += os.write(self.raw.fileno(), view[done:])
            except OSError as err:
                raise OSError(err.errno, err.strerror, str(self.name)) from None
        return done

    def tell(self) -> int:
        return self.raw.tell()

    def truncate_to(self, size: int) -> None:
        with contextlib.suppress(OSError):
            os.ftruncate(self.raw.fileno(), size)
        self.raw.seek(size)

    def close(self) -> None:
        self.raw.close()


class _At(BytesIO):
    """A memory buffer whose ``tell`` counts from ``base``: a chunk rendered before written."""

    def __init__(self, base: int) -> None:
        super().__init__()
        self.base = base

    def tell(self) -> int:
        return self.base + super().tell()


class DurableMcapStorage(McapWriter):
    """rosbags' MCAP storage; a chunk is on disk whole or not at all (module docstring)."""

    def __init__(self, path, compression) -> None:
        super().__init__(path, compression)
        self.bio.flush()
        self.bio = _WholeWrites(self.bio.detach())
        self._good = self.bio.tell()  # the end of the last whole chunk
        self._kept = (dict(self.channel_stats), self.message_start_time, self.message_end_time)

    def add_connection(self, connection, offered_qos_profiles: str) -> None:
        super().add_connection(connection, offered_qos_profiles)
        self._kept[0].setdefault(connection.id, 0)

    def close_chunk(self) -> None:
        real = self.bio
        self.bio = _At(real.tell())
        try:
            super().close_chunk()
            data = self.bio.getbuffer()
        finally:
            self.bio = real
        try:
            real.write(data)
        except OSError as err:
            self.chunks.pop()
            self.discard_uncommitted()
            raise WriteStopped(failure_text(err)) from None
        self._good = real.tell()
        self._kept = (dict(self.channel_stats), self.message_start_time, self.message_end_time)

    def committed(self) -> tuple[dict[int, int], int, int]:
        """Messages per connection id, first and last stamp, in the whole chunks on disk."""
        return self._kept

    def discard_uncommitted(self) -> None:
        """Back to the last whole chunk: the file truncated there, its statistics restored."""
        self.bio.truncate_to(self._good)
        stats, start, end = self._kept
        self.channel_stats = dict(stats)
        self.message_start_time, self.message_end_time = start, end
        self.chunk.bio.seek(0)
        self.chunk.bio.truncate()
        self.chunk.msgs.clear()
        self.chunk.message_start_time, self.chunk.message_end_time = 2**63 - 1, 0


class DurableSqlite3Storage(Sqlite3Writer):
    """rosbags' SQLite3 storage, committed at a bounded interval (module docstring)."""

    def __init__(self, path, compression) -> None:
        super().__init__(path, compression)
        self._pending = 0
        self._since = time.monotonic()
        self._writes = 0

    def _commit(self) -> None:
        try:
            self.conn.commit()
        except sqlite3.Error as err:
            self.discard_uncommitted()
            raise WriteStopped(f'{self.path}: {failure_text(err)}') from None
        self._pending = 0
        self._since = time.monotonic()

    def add_connection(self, connection, offered_qos_profiles: str) -> None:
        try:
            super().add_connection(connection, offered_qos_profiles)
        except sqlite3.Error as err:
            self.discard_uncommitted()
            raise WriteStopped(f'{self.path}: {failure_text(err)}') from None
        self._commit()  # a topic row is never lost with a rolled back transaction

    def write(self, connection, timestamp: int, data) -> None:
        try:
            self.cursor.execute(
                'INSERT INTO messages (topic_id, timestamp, data) VALUES(?, ?, ?)',
                (connection.id, timestamp, data))
        except sqlite3.Error as err:
            self.discard_uncommitted()
            raise WriteStopped(f'{self.path}: {failure_text(err)}') from None
        self._pending += len(data)
        self._writes += 1
        if self._pending >= COMMIT_BYTES or (
                not self._writes & 15 and time.monotonic() - self._since >= COMMIT_SECONDS):
            self._commit()

    def committed(self) -> tuple[dict[int, int], int, int]:
        """Messages per connection id, first and last stamp, as committed (after a rollback)."""
        counts, start, end = {}, 2**63 - 1, 0
        with contextlib.suppress(sqlite3.Error):
            for cid, n, low, high in self.conn.execute(
                    'SELECT topic_id, COUNT(*), MIN(timestamp), MAX(timestamp) FROM messages '
                    'GROUP BY topic_id'):
                counts[cid] = n
                start, end = min(start, low), max(end, high)
        return counts, start, end

    def discard_uncommitted(self) -> None:
        """Roll the open transaction back: the file holds what was committed."""
        with contextlib.suppress(sqlite3.Error):
            self.conn.rollback()
        self._pending = 0

    def close(self, version: int, metadata: str) -> None:
        try:
            super().close(version, metadata)
        except sqlite3.Error as err:
            self.discard_uncommitted()
            raise WriteStopped(f'{self.path}: {failure_text(err)}') from None


class DurableWriter(Writer):
    """rosbags' rosbag2 writer that can close at its storage's last commit (module docstring)."""

    def uncommitted(self) -> dict[int, int]:
        """Messages per connection id written since the storage's last commit (lost)."""
        if self.storage is None:  # closed: everything is in the file
            return {}
        self.storage.discard_uncommitted()
        kept = self.storage.committed()[0]
        return {cid: n - kept.get(cid, 0) for cid, n in self.counts.items()}

    def close_after_failure(self) -> str:
        """
        Go back to the last commit and close the file and ``metadata.yaml`` there.

        :returns: '' if both are written, else one line on what is missing and why.
        """
        storage = self.storage
        if storage is None:  # the storage file closed whole, metadata.yaml failed
            return 'metadata.yaml not written'
        storage.discard_uncommitted()
        kept, start, end = storage.committed()
        self.counts = {cid: kept.get(cid, 0) for cid in self.counts}
        self.min_timestamp, self.max_timestamp = start, end
        try:
            self.close()
        except WRITE_FAILURES as err:
            with contextlib.suppress(Exception):
                if self.storage is not None:
                    self.storage.discard_uncommitted()
                self.abort()
            return f'not closed ({failure_text(err)}): metadata.yaml not written'
        return ''
