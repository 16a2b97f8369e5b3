"""A lean MCAP writer: chunked, zstd, CRCs, message and chunk indexes, a full summary.

Why not ``mcap.writer.Writer``: it builds every record field by field through a
``BytesIO`` (a ``struct.pack`` and a seek per field), which on these cores costs
~7-17 µs a message and ~1 ms a chunk in Python, on the control loop's thread (the
recorder writes ~280 messages and 10 chunks an episode; ``maple-agent bench logging``
reports both writers side by side). Here a message is one ``struct.pack`` into the chunk
and one into its channel's index. The file is the same MCAP: the records and their
order follow the mcap library's writer (schemas and channels inside the chunk that first
uses them; each chunk followed by its message indexes; summary: schemas, channels,
statistics, chunk indexes, metadata indexes, then the summary offsets and the footer),
and the tests read it back with the official reader as well as our own scanner.
"""

from __future__ import annotations

import struct
import zlib
from collections import Counter
from dataclasses import dataclass
from typing import BinaryIO

import zstandard

MAGIC = b"\x89MCAP0\r\n"
HEADER, FOOTER, SCHEMA, CHANNEL, MESSAGE, CHUNK, MESSAGE_INDEX, CHUNK_INDEX = 0x01, 0x02, 0x03, 0x04, 0x05, 0x06, 0x07, 0x08
STATISTICS, METADATA, METADATA_INDEX, SUMMARY_OFFSET, DATA_END = 0x0B, 0x0C, 0x0D, 0x0E, 0x0F
ZSTD_LEVEL = 3  # the mcap library's (zstandard's default)

_MESSAGE = struct.Struct("<BQHIQQ")  # opcode, length, channel id, sequence, log time, publish time
_ENTRY = struct.Struct("<QQ")  # a message index entry: log time, offset in the chunk's records


def _string(text: str) -> bytes:
    data = text.encode()
    return struct.pack("<I", len(data)) + data


def _map(pairs: dict[str, str]) -> bytes:
    body = b"".join(_string(k) + _string(v) for k, v in pairs.items())
    return struct.pack("<I", len(body)) + body


def record(opcode: int, body: bytes) -> bytes:
    return struct.pack("<BQ", opcode, len(body)) + body


@dataclass(frozen=True)
class _ChunkIndex:
    start_time: int
    end_time: int
    offset: int
    length: int
    index_offsets: dict[int, int]
    index_length: int
    compressed_size: int
    uncompressed_size: int

    def encode(self) -> bytes:
        offsets = b"".join(struct.pack("<HQ", c, o) for c, o in self.index_offsets.items())
        return record(CHUNK_INDEX, struct.pack("<QQQQI", self.start_time, self.end_time, self.offset, self.length, len(offsets))
                      + offsets + struct.pack("<Q", self.index_length) + _string("zstd")
                      + struct.pack("<QQ", self.compressed_size, self.uncompressed_size))


class McapWriter:
    """The calls of ``mcap.writer.Writer`` the recorder uses, with the same meaning:
    ``flush`` finishes the chunk in progress and hands everything to the stream."""

    def __init__(self, stream: BinaryIO, chunk_size: int = 1024 * 1024, level: int = ZSTD_LEVEL) -> None:
        self._stream = stream
        self._chunk_size = chunk_size
        self._compressor = zstandard.ZstdCompressor(level=level)
        self._offset = 0  # bytes handed to the stream so far
        self._data_crc = 0
        self._pending = bytearray()  # written, not yet handed to the stream
        self._chunk = bytearray()  # the chunk in progress, uncompressed
        self._indexes: dict[int, bytearray] = {}  # channel id -> its index entries in this chunk
        self._chunk_times: tuple[int, int] | None = None
        self._schemas: dict[int, bytes] = {}
        self._channels: dict[int, bytes] = {}
        self._chunk_indexes: list[_ChunkIndex] = []
        self._metadata_indexes: list[bytes] = []
        self._counts: Counter[int] = Counter()
        self._times: tuple[int, int] | None = None

    def start(self, profile: str = "", library: str = "maple-agent") -> None:
        self._write(MAGIC + record(HEADER, _string(profile) + _string(library)))

    def register_schema(self, name: str, encoding: str, data: bytes) -> int:
        schema_id = len(self._schemas) + 1
        self._schemas[schema_id] = record(SCHEMA, struct.pack("<H", schema_id) + _string(name) + _string(encoding)
                                          + struct.pack("<I", len(data)) + bytes(data))
        self._chunk += self._schemas[schema_id]
        return schema_id

    def register_channel(self, topic: str, message_encoding: str, schema_id: int, metadata: dict[str, str] | None = None) -> int:
        channel_id = len(self._channels) + 1
        self._channels[channel_id] = record(CHANNEL, struct.pack("<HH", channel_id, schema_id) + _string(topic)
                                            + _string(message_encoding) + _map(metadata or {}))
        self._chunk += self._channels[channel_id]
        return channel_id

    def add_message(self, channel_id: int, log_time: int, data: bytes, publish_time: int, sequence: int = 0) -> None:
        chunk = self._chunk
        index = self._indexes.get(channel_id)
        if index is None:
            index = self._indexes[channel_id] = bytearray()
        index += _ENTRY.pack(log_time, len(chunk))
        chunk += _MESSAGE.pack(MESSAGE, 22 + len(data), channel_id, sequence, log_time, publish_time)
        chunk += data
        self._counts[channel_id] += 1
        times = self._chunk_times
        self._chunk_times = (log_time, log_time) if times is None else (min(times[0], log_time), max(times[1], log_time))
        if len(chunk) > self._chunk_size:
            self._finish_chunk()

    def add_metadata(self, name: str, data: dict[str, str]) -> None:
        self._finish_chunk()
        body = record(METADATA, _string(name) + _map(data))
        self._metadata_indexes.append(record(METADATA_INDEX, struct.pack("<QQ", self._offset + len(self._pending), len(body)) + _string(name)))
        self._write(body)

    def flush(self) -> None:
        self._finish_chunk()
        self._hand_over()
        self._stream.flush()

    def finish(self) -> None:
        """The data end, the summary, the summary offsets and the footer; the stream stays open."""
        self._finish_chunk()
        self._write(record(DATA_END, struct.pack("<I", self._data_crc_with_pending())))
        summary_start = self._offset + len(self._pending)
        summary = bytearray()
        offsets = bytearray()
        start, end = self._times or (0, 0)
        counts = b"".join(struct.pack("<HQ", c, n) for c, n in sorted(self._counts.items()))
        statistics = record(STATISTICS, struct.pack("<QHIIIIQQI", sum(self._counts.values()), len(self._schemas), len(self._channels), 0,
                                                    len(self._metadata_indexes), len(self._chunk_indexes), start, end, len(counts)) + counts)
        groups = ((SCHEMA, list(self._schemas.values())), (CHANNEL, list(self._channels.values())), (STATISTICS, [statistics]),
                  (CHUNK_INDEX, [c.encode() for c in self._chunk_indexes]), (METADATA_INDEX, self._metadata_indexes))
        for opcode, records in groups:
            if records:
                group = b"".join(records)
                offsets += record(SUMMARY_OFFSET, struct.pack("<BQQ", opcode, summary_start + len(summary), len(group)))
                summary += group
        offset_start = summary_start + len(summary)
        summary += offsets
        footer = struct.pack("<BQQQ", FOOTER, 20, summary_start, offset_start)
        crc = zlib.crc32(footer, zlib.crc32(summary))
        self._pending += summary + footer + struct.pack("<I", crc) + MAGIC
        self._hand_over()
        self._stream.flush()

    # -- internals ------------------------------------------------------------------------
    def _write(self, data: bytes) -> None:
        self._pending += data

    def _data_crc_with_pending(self) -> int:
        return zlib.crc32(self._pending, self._data_crc)

    def _hand_over(self) -> None:
        if self._pending:
            self._data_crc = zlib.crc32(self._pending, self._data_crc)
            self._stream.write(self._pending)
            self._offset += len(self._pending)
            self._pending = bytearray()

    def _finish_chunk(self) -> None:
        """The chunk in progress (if it holds a message) and its message indexes."""
        if self._chunk_times is None:
            return
        records = self._chunk
        compressed = self._compressor.compress(records)
        start, end = self._chunk_times
        body = struct.pack("<QQQI", start, end, len(records), zlib.crc32(records)) + _string("zstd") + struct.pack("<Q", len(compressed))
        chunk_offset = self._offset + len(self._pending)
        self._write(struct.pack("<BQ", CHUNK, len(body) + len(compressed)) + body)
        self._write(compressed)
        index_start = self._offset + len(self._pending)
        index_offsets = {}
        for channel_id, entries in self._indexes.items():
            index_offsets[channel_id] = self._offset + len(self._pending)
            self._write(struct.pack("<BQHI", MESSAGE_INDEX, 6 + len(entries), channel_id, len(entries)) + entries)
        self._chunk_indexes.append(_ChunkIndex(start, end, chunk_offset, index_start - chunk_offset, index_offsets,
                                               self._offset + len(self._pending) - index_start, len(compressed), len(records)))
        self._times = self._chunk_times if self._times is None else (min(self._times[0], start), max(self._times[1], end))
        self._chunk, self._indexes, self._chunk_times = bytearray(), {}, None
