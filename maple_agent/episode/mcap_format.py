"""The MCAP format as this package reads it: magic, opcodes, the records' little-endian
primitives, and the schema, channel and message records.

MCAP spec: magic, then ``opcode u8, length u64, body`` records; chunks hold schemas,
channels and messages, compressed, with a CRC32 of the uncompressed bytes.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass

MAGIC = b"\x89MCAP0\r\n"
OPCODES = {
    0x01: "Header",
    0x02: "Footer",
    0x03: "Schema",
    0x04: "Channel",
    0x05: "Message",
    0x06: "Chunk",
    0x07: "MessageIndex",
    0x08: "ChunkIndex",
    0x09: "Attachment",
    0x0A: "AttachmentIndex",
    0x0B: "Statistics",
    0x0C: "Metadata",
    0x0D: "MetadataIndex",
    0x0E: "SummaryOffset",
    0x0F: "DataEnd",
}
FOOTER_SIZE = 1 + 8 + 20


@dataclass(frozen=True)
class Schema:
    id: int
    name: str
    encoding: str
    data: bytes


@dataclass(frozen=True)
class Channel:
    id: int
    schema_id: int
    topic: str
    message_encoding: str
    metadata: dict


@dataclass(frozen=True)
class Message:
    channel_id: int
    sequence: int
    log_time: int
    publish_time: int
    data: bytes
    offset: int  # file offset of the record (or of its chunk)



class Truncated(Exception):
    pass


class Body:
    """A cursor over one record's body (little-endian MCAP primitives)."""

    __slots__ = ("buf", "pos", "end")

    def __init__(self, buf: memoryview, pos: int, end: int) -> None:
        self.buf, self.pos, self.end = buf, pos, end

    def take(self, n: int) -> memoryview:
        if self.pos + n > self.end:
            raise Truncated
        view = self.buf[self.pos : self.pos + n]
        self.pos += n
        return view

    def u8(self) -> int:
        return self.take(1)[0]

    def u16(self) -> int:
        return struct.unpack_from("<H", self.take(2))[0]

    def u32(self) -> int:
        return struct.unpack_from("<I", self.take(4))[0]

    def u64(self) -> int:
        return struct.unpack_from("<Q", self.take(8))[0]

    def string(self) -> str:
        return bytes(self.take(self.u32())).decode("utf-8", errors="replace")

    def bytes32(self) -> bytes:
        return bytes(self.take(self.u32()))

    def string_map(self) -> dict:
        n = self.u32()
        inner = Body(self.buf, self.pos, self.pos + n)
        self.take(n)
        out = {}
        while inner.pos < inner.end:
            key = inner.string()
            out[key] = inner.string()
        return out

    def rest(self) -> bytes:
        return bytes(self.take(self.end - self.pos))


def chunk_length(buf: memoryview, body: int, end: int) -> int | None:
    """The body length a Chunk's own fields describe (times, sizes, CRC, compression,
    records): how the official streaming reader reads it. None if it does not fit."""
    fixed = 8 + 8 + 8 + 4
    if body + fixed + 4 > end:
        return None
    compression = struct.unpack_from("<I", buf, body + fixed)[0]
    records_at = body + fixed + 4 + compression
    if records_at + 8 > end:
        return None
    length = fixed + 4 + compression + 8 + struct.unpack_from("<Q", buf, records_at)[0]
    return length if body + length <= end else None


def iter_records(buf: memoryview, start: int, end: int):
    """(offset, opcode, body_start, body_end) of the whole records in buf[start:end];
    stops at the first record that does not fit and yields (offset, None, needed, 0).

    A Chunk whose length field disagrees with its own fields is read by its fields when
    a record (or the end) follows them: a damaged length field alone loses nothing."""
    pos = start
    while pos < end:
        if pos + 9 > end:
            yield pos, None, 9, 0
            return
        opcode = buf[pos]
        length = struct.unpack_from("<Q", buf, pos + 1)[0]
        if opcode == 0x06:
            own = chunk_length(buf, pos + 9, end)
            follows = own is not None and (pos + 9 + own == end or buf[pos + 9 + own] in OPCODES)
            if own != length and follows:
                length = own
        if pos + 9 + length > end:
            yield pos, None, 9 + length, opcode
            return
        yield pos, opcode, pos + 9, pos + 9 + length
        pos += 9 + length


def statistics(body: Body) -> dict:
    """A Statistics record's counts, with its per-channel message counts."""
    stats = {
        "message_count": body.u64(),
        "schema_count": body.u16(),
        "channel_count": body.u32(),
        "attachment_count": body.u32(),
        "metadata_count": body.u32(),
        "chunk_count": body.u32(),
        "message_start_time": body.u64(),
        "message_end_time": body.u64(),
    }
    n = body.u32()
    counts = Body(body.buf, body.pos, body.pos + n)
    per_channel = {}
    while counts.pos < counts.end:
        channel = counts.u16()
        per_channel[channel] = counts.u64()
    stats["channel_message_counts"] = per_channel
    return stats
