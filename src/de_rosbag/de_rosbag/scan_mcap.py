"""
Every readable message of an MCAP file, record by record, a torn end and damaged chunks tolerated.

The records are decoded by the ``mcap`` library's record classes; the framing is ours because
``mcap``'s StreamReader reads a chunk whole or not at all: of a bag torn inside its only chunk
it reads 0 messages where this scan reads 264 of 320 (docs/BAGS.md, "Recovery").
"""

from __future__ import annotations

from io import BytesIO
import os
from pathlib import Path
import struct
from typing import NamedTuple

from mcap.data_stream import ReadDataStream
from mcap.exceptions import McapError
from mcap.opcode import Opcode
from mcap.records import Channel as McapChannel
from mcap.records import Chunk as McapChunk
from mcap.records import Message as McapMessage
from mcap.records import Schema as McapSchema
from mcap.stream_reader import CRCValidationError
from mcap.stream_reader import get_chunk_data_stream

MCAP_MAGIC = b'\x89MCAP0\r\n'
TORN = 'torn: it ends without its footer (written at a kill, or cut short)'


class Channel(NamedTuple):
    """A topic of a storage file as recovery writes it again."""

    topic: str
    msgtype: str
    encoding: str    # serialization format, cdr
    msgdef: str      # '' if the file has none
    qos: str         # offered_qos_profiles as stored ('' if none)
    digest: str      # RIHS01 hash ('' if the file does not give it)


def _stream(body) -> ReadDataStream:
    return ReadDataStream(BytesIO(bytes(body)))


class _McapScan:
    """An MCAP file's records one by one, past a torn end and damaged chunks, to ``sink``."""

    def __init__(self, sink) -> None:
        self.sink = sink
        self.schemas: dict[int, McapSchema] = {}
        self.channels: dict[int, Channel] = {}
        self.messages = 0
        self.orphans = 0  # messages of a channel (or schema) never seen
        self.notes: list[str] = []

    def record(self, op: int, body) -> None:
        """Take one complete record (opcode, body); a damaged one raises."""
        if op == Opcode.SCHEMA:
            schema = McapSchema.read(_stream(body))
            self.schemas[schema.id] = schema
        elif op == Opcode.CHANNEL:
            channel = McapChannel.read(_stream(body))
            schema = self.schemas.get(channel.schema_id)
            if schema is not None:
                self.channels[channel.id] = Channel(
                    channel.topic, schema.name, channel.message_encoding or 'cdr',
                    schema.data.decode(errors='replace'),
                    channel.metadata.get('offered_qos_profiles', ''), '')
        elif op == Opcode.MESSAGE:
            message = McapMessage.read(_stream(body), len(body))
            channel = self.channels.get(message.channel_id)
            if channel is None:
                self.orphans += 1
                return
            if self.sink is not None:
                self.sink(channel, message.log_time, message.data)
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
            except (struct.error, ValueError, McapError):
                self.notes.append('a damaged record')
                break
            pos += 9 + size
        return pos

    def chunk(self, body) -> int:
        """Read the records of a chunk, whole or cut short; returns the bytes of it read."""
        try:
            (name_size,) = struct.unpack_from('<I', body, 28)
            pos = 40 + name_size  # the chunk's records start here
            (length,) = struct.unpack_from('<Q', body, pos - 8)
            chunk = McapChunk.read(_stream(body[:pos] + b'\0'))  # the head (data: 1 byte)
            chunk.data = bytes(body[pos:pos + length])
        except (struct.error, ValueError, McapError):
            return 0
        whole = len(chunk.data) == length
        if chunk.compression and not whole:
            self.notes.append(f'a {chunk.compression} chunk cut short cannot be read in part')
            return 0
        records = chunk.data
        if whole:
            try:
                stream, size = get_chunk_data_stream(chunk, validate_crc=True)
                records = stream.read(size)
            except CRCValidationError:
                self.notes.append('a chunk with a wrong checksum')
                return 0
            except Exception as err:  # noqa: BLE001 - unknown codec, bad data
                self.notes.append(f'an unreadable chunk ({type(err).__name__}: {err})')
                return 0
        read = self.records(records)
        if whole and read == len(records):
            return len(body)
        return 0 if chunk.compression else pos + read


def scan_mcap(path: Path, sink) -> tuple[int, int, str]:
    """Every readable MCAP message to ``sink``: (messages, bytes unreadable, '' or why not all)."""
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
                got = scan.chunk(body) if op == Opcode.CHUNK else 0
                read += 9 + got if got else 0
                break
            pos += 9 + length
            if op == Opcode.CHUNK:
                got = scan.chunk(body)
                read += 9 + got if got else 0
            elif op == Opcode.FOOTER:  # then the closing magic
                read += 9 + length
                if handle.read(8) == MCAP_MAGIC:
                    read, torn = read + 8, False
                break
            else:
                try:
                    scan.record(op, body)
                    read += 9 + length
                except (struct.error, ValueError, McapError):
                    scan.notes.append('a damaged record')
    notes = ([TORN] if torn else []) + sorted(set(scan.notes))
    if scan.orphans:
        notes.append(f'{scan.orphans} message(s) of a channel whose record is lost')
    return scan.messages, size - read, '; '.join(notes)


