"""
Every readable message of an SQLite3 storage file, by id, a killed writer's journal and a cut file tolerated.

The file is opened ``immutable`` (nothing written, not even a lock); with a journal beside it or
cut short, a copy is opened instead (rolled back, padded with zeros to its size).
"""

from __future__ import annotations

from pathlib import Path
import shutil
import sqlite3
import struct
import tempfile
from typing import Iterator
import urllib.parse

from de_rosbag.scan_mcap import Channel

SQLITE_MAGIC = b'SQLite format 3\x00'


def _sqlite_rows(conn: sqlite3.Connection, notes: list[str]) -> Iterator[tuple]:
    """
    (topic id, timestamp, data) of every readable message by id; past a break, blocks of ids (a
    failing one id by id) until 64 give nothing.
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


def scan_sqlite(path: Path, sink) -> tuple[int, int, str]:
    """
    Every readable message of an SQLite3 storage file, in the order written (opened ``immutable``,
    or a rolled-back, padded copy).

    :returns: (messages, bytes unreadable (-1: unknown), '' or why not all were read).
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
                tid: Channel(name, msgtype, fmt or 'cdr', defs.get(msgtype, ''), q or '',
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


