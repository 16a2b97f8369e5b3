"""Our own ``mcap doctor``: read an MCAP file record by record, as far as it is whole, and
say exactly what was lost.

The official CLI is not installable from the registries we use, and the ``mcap`` Python
reader stops at the first damaged byte or trusts a summary that a killed process never
wrote. This module walks the file itself (``mcap_format``), and:

* checks every chunk's CRC and the data section's CRC, then the summary (statistics,
  chunk indexes) against what it counted, and the footer's summary CRC;
* reads a truncated file up to the last whole record, salvaging the whole records of a
  truncated chunk; skips a damaged chunk (bad CRC, undecompressable) and resynchronises
  on the next valid chunk when a record's framing is broken;
* reads a chunk by its own fields, as the official streaming reader does, so a chunk
  whose outer length field alone is damaged is kept;
* names channels and schemas from the data section's CRC-checked chunks; the summary's
  copies only fill in what the data section lacks, and never when the summary fails its
  CRC (one flipped bit there must not rename a channel);
* refuses a file that is not MCAP with ``NotMcapError``;
* ``mcap_recover.recover(path, out)`` rewrites whatever was whole into a finished,
  indexed file, and never over an existing one.
"""

from __future__ import annotations

import struct
import zlib
from collections import Counter
from dataclasses import dataclass, field
from datetime import datetime, timezone
from pathlib import Path

import zstandard

from maple_agent.episode.mcap_format import (
    FOOTER_SIZE,
    MAGIC,
    OPCODES,
    Body,
    Channel,
    Message,
    Schema,
    Truncated,
    chunk_length,
    iter_records,
    statistics,
)
from maple_agent.errors import MapleAgentError

RESYNC_WINDOW = 256 * 1024 * 1024


def _when(ns: int) -> str:
    """A log time for people: UTC date and time for wall-clock stamps, seconds otherwise."""
    if ns > 10**17:  # after 1973 in ns: a wall-clock stamp
        return datetime.fromtimestamp(ns / 1e9, timezone.utc).isoformat(timespec="milliseconds")
    return f"{ns / 1e9:.3f} s"


class NotMcapError(MapleAgentError):
    """The file is not an MCAP log at all (no MCAP magic)."""

    kind = "not_mcap"
    default_hint = "Pass an episode log written by maple-agent (logs/<episode>.mcap)."


@dataclass
class ScanReport:
    """What a scan found; ``problems`` says in words what is wrong and what was lost."""

    path: str
    size: int
    profile: str = ""
    library: str = ""
    records: Counter = field(default_factory=Counter)
    chunks: int = 0
    chunks_crc_checked: int = 0
    damaged_chunks: list[dict] = field(default_factory=list)
    messages: int = 0
    messages_by_topic: Counter = field(default_factory=Counter)
    message_start_ns: int | None = None
    message_end_ns: int | None = None
    data_end: bool = False
    data_crc: str = "absent"  # ok | mismatch | absent (writer did not compute one)
    footer: bool = False
    summary: bool = False
    summary_crc: str = "absent"
    summary_mismatches: list[str] = field(default_factory=list)
    whole_bytes: int = 0  # bytes from the start that parsed as whole records
    truncated_at: int | None = None
    salvaged_messages: int = 0
    skipped_bytes: int = 0
    problems: list[str] = field(default_factory=list)

    @property
    def complete(self) -> bool:
        """Closed properly: data end, summary and footer present."""
        return self.footer and self.data_end

    @property
    def ok(self) -> bool:
        return not self.problems and self.complete

    def describe(self) -> str:
        state = "complete" if self.complete else "UNFINISHED"
        lines = [
            f"{self.path}: {state} MCAP, {self.size / 1e6:.2f} MB, {self.chunks} chunks, {self.messages} messages"
            f" on {len(self.messages_by_topic)} topics (library {self.library or '?'})"
        ]
        lines += [f"  - {p}" for p in self.problems]
        return "\n".join(lines)

    def to_dict(self) -> dict:
        return {
            "path": self.path,
            "size_bytes": self.size,
            "complete": self.complete,
            "ok": self.ok,
            "library": self.library,
            "records": dict(self.records),
            "chunks": self.chunks,
            "chunks_crc_checked": self.chunks_crc_checked,
            "damaged_chunks": self.damaged_chunks,
            "messages": self.messages,
            "messages_by_topic": dict(self.messages_by_topic),
            "data_end": self.data_end,
            "data_crc": self.data_crc,
            "footer": self.footer,
            "summary": self.summary,
            "summary_crc": self.summary_crc,
            "summary_mismatches": self.summary_mismatches,
            "whole_bytes": self.whole_bytes,
            "truncated_at": self.truncated_at,
            "salvaged_messages": self.salvaged_messages,
            "skipped_bytes": self.skipped_bytes,
            "problems": self.problems,
        }


@dataclass
class McapContents:
    """Everything whole in a file: schemas, channels, messages in file order, and the report."""

    report: ScanReport
    schemas: dict[int, Schema]
    channels: dict[int, Channel]
    messages: list[Message]

    def topic(self, message: Message) -> str:
        return self.channels[message.channel_id].topic


class _Scanner:
    def __init__(self, path: Path) -> None:
        self.path = path
        data = path.read_bytes()
        self.buf = memoryview(data)
        self.report = ScanReport(path=str(path), size=len(data))
        self.schemas: dict[int, Schema] = {}
        self.channels: dict[int, Channel] = {}
        self.messages: list[Message] = []
        self.chunk_offsets: list[int] = []
        self.summary_stats: dict | None = None
        self.summary_chunks: list[dict] = []
        self.summary_schemas: dict[int, Schema] = {}  # fall-backs only: see _use_summary_names
        self.summary_channels: dict[int, Channel] = {}
        self.in_summary = False  # past the DataEnd record

    # -- records ---------------------------------------------------------------------------
    def _schema(self, body: Body, into: dict[int, Schema] | None = None) -> None:
        schema = Schema(body.u16(), body.string(), body.string(), body.bytes32())
        (self.schemas if into is None else into).setdefault(schema.id, schema)

    def _channel(self, body: Body, into: dict[int, Channel] | None = None) -> None:
        channel_id, schema_id = body.u16(), body.u16()
        channel = Channel(channel_id, schema_id, body.string(), body.string(), body.string_map())
        (self.channels if into is None else into).setdefault(channel.id, channel)

    def _use_summary_names(self) -> None:
        """The summary's schemas and channels, for ids the data section never defined, and
        only from a summary that passes its CRC (or has none to check)."""
        r = self.report
        missing = ([c for c in self.summary_channels if c not in self.channels]
                   + [s for s in self.summary_schemas if s not in self.schemas])
        if not missing:
            return
        if r.summary_crc == "mismatch":
            r.problems.append(f"{len(missing)} channels or schemas are defined only in the damaged summary; their "
                              "messages cannot be named")
            return
        for key, schema in self.summary_schemas.items():
            self.schemas.setdefault(key, schema)
        for key, channel in self.summary_channels.items():
            self.channels.setdefault(key, channel)

    def _message(self, body: Body, offset: int) -> Message:
        channel_id, sequence = body.u16(), body.u32()
        log_time, publish_time = body.u64(), body.u64()
        return Message(channel_id, sequence, log_time, publish_time, body.rest(), offset)

    def _accept(self, message: Message) -> None:
        r = self.report
        self.messages.append(message)
        r.messages += 1
        channel = self.channels.get(message.channel_id)
        r.messages_by_topic[channel.topic if channel else f"<channel {message.channel_id}>"] += 1
        r.message_start_ns = (message.log_time if r.message_start_ns is None
                              else min(r.message_start_ns, message.log_time))
        r.message_end_ns = message.log_time if r.message_end_ns is None else max(r.message_end_ns, message.log_time)

    def _chunk_records(self, records: bytes, offset: int, salvage: bool = False) -> int:
        """Parse the records inside a chunk; returns how many messages were taken."""
        inner = memoryview(records)
        taken = 0
        for _, opcode, start, end in iter_records(inner, 0, len(inner)):
            if opcode is None:
                if not salvage:
                    raise Truncated
                break
            body = Body(inner, start, end)
            if opcode == 0x03:
                self._schema(body)
            elif opcode == 0x04:
                self._channel(body)
            elif opcode == 0x05:
                self._accept(self._message(body, offset))
                taken += 1
        return taken

    def _decompress(self, compression: str, data: bytes, size: int) -> bytes:
        if compression == "":
            return data
        if compression == "zstd":
            return zstandard.ZstdDecompressor().decompress(data, max_output_size=max(size, 1))
        if compression == "lz4":
            import lz4.frame  # optional: only if some other writer used it

            return lz4.frame.decompress(data)
        raise ValueError(f"unsupported chunk compression {compression!r}")

    def _chunk(self, body: Body, offset: int) -> bool:
        """A whole chunk record; False when it is damaged (its messages are dropped)."""
        r = self.report
        start_ns, end_ns = body.u64(), body.u64()
        size, crc = body.u64(), body.u32()
        compression = body.string()
        length = body.u64()
        payload = bytes(body.take(length))
        r.chunks += 1
        self.chunk_offsets.append(offset)
        where = f"chunk at byte {offset} (log time {_when(start_ns)} to {_when(end_ns)})"
        try:
            records = self._decompress(compression, payload, size)
        except Exception as error:  # zstd raises ZstdError, lz4 RuntimeError
            self._damaged(offset, f"{where} does not decompress ({error}); its messages are lost")
            return False
        if len(records) != size:
            self._damaged(offset, f"{where} holds {len(records)} bytes, its header says {size}; its messages are lost")
            return False
        if crc:
            r.chunks_crc_checked += 1
            actual = zlib.crc32(records)
            if actual != crc:
                self._damaged(offset,
                              f"{where} fails its CRC (stored {crc:#010x}, computed {actual:#010x}); its messages are "
                              "lost")
                return False
        try:
            self._chunk_records(records, offset)
        except (Truncated, struct.error, UnicodeDecodeError) as error:
            self._damaged(offset,
                          f"{where} has malformed records inside ({type(error).__name__}); the rest of it is lost")
            return False
        return True

    def _damaged(self, offset: int, text: str) -> None:
        self.report.damaged_chunks.append({"offset": offset, "problem": text})
        self.report.problems.append(text)

    def _salvage_truncated_chunk(self, offset: int) -> None:
        """A chunk cut short: decompress what is there and keep its whole records."""
        buf, r = self.buf, self.report
        try:
            body = Body(buf, offset + 9, len(buf))
            body.u64(), body.u64(), body.u64(), body.u32()
            compression = body.string()
            length = body.u64()
            payload = bytes(buf[body.pos : min(body.pos + length, len(buf))])
            if compression == "zstd":
                records = zstandard.ZstdDecompressor().decompressobj().decompress(payload)
            elif compression == "":
                records = payload
            else:
                return
        except (Truncated, zstandard.ZstdError, struct.error):
            return
        r.salvaged_messages = self._chunk_records(records, offset, salvage=True)

    def _whole_chunk_at(self, pos: int) -> bool:
        """Whether a chunk whose CRC checks starts at ``pos`` (read by its own fields)."""
        buf, end = self.buf, len(self.buf)
        if pos + 9 > end or buf[pos] != 0x06:
            return False
        length = chunk_length(buf, pos + 9, end)
        if length is None or length < 40:
            return False
        try:
            body = Body(buf, pos + 9, pos + 9 + length)
            body.u64(), body.u64()
            size, crc = body.u64(), body.u32()
            compression = body.string()
            payload = bytes(body.take(body.u64()))
            return (compression in ("", "zstd", "lz4") and bool(crc)
                    and zlib.crc32(self._decompress(compression, payload, size)) == crc)
        except Exception:  # noqa: BLE001 - a false candidate
            return False

    def _resync(self, start: int) -> int | None:
        """The offset of the next chunk at or after ``start`` whose CRC checks, if any
        (the summary's index is tried first, but trusted only where a chunk really is)."""
        end = len(self.buf)
        for indexed in sorted(c["offset"] for c in self.summary_chunks):
            if indexed >= start and self._whole_chunk_at(indexed):
                return indexed
        raw = self.buf.obj if isinstance(self.buf.obj, bytes) else bytes(self.buf)
        pos = start
        limit = min(end, start + RESYNC_WINDOW)
        while True:
            pos = raw.find(b"\x06", pos, limit)
            if pos < 0 or pos + 9 > end:
                return None
            if self._whole_chunk_at(pos):
                return pos
            pos += 1

    # -- the file ------------------------------------------------------------------------------
    def _read_footer(self) -> None:
        """Read the summary via the footer if the file ends like a finished MCAP."""
        buf, size, r = self.buf, len(self.buf), self.report
        if size < 8 + FOOTER_SIZE + 8 or bytes(buf[size - 8 :]) != MAGIC:
            return
        footer_at = size - 8 - FOOTER_SIZE
        if buf[footer_at] != 0x02 or struct.unpack_from("<Q", buf, footer_at + 1)[0] != 20:
            return
        summary_start, summary_offset_start, summary_crc = struct.unpack_from("<QQI", buf, footer_at + 9)
        r.footer = True
        if summary_start == 0:
            return
        if not 8 <= summary_start <= footer_at:
            r.problems.append(f"the footer points its summary at byte {summary_start}, outside the file")
            return
        if summary_crc:
            actual = zlib.crc32(buf[summary_start : footer_at + 1 + 8 + 16])
            r.summary_crc = "ok" if actual == summary_crc else "mismatch"
            if actual != summary_crc:
                r.problems.append(f"the summary fails its CRC (stored {summary_crc:#010x}, computed {actual:#010x})")
        r.summary = True
        for _, opcode, start, end in iter_records(buf, summary_start, footer_at):
            if opcode is None:
                r.problems.append("the summary section is malformed")
                return
            body = Body(buf, start, end)
            try:
                if opcode == 0x0B:
                    self.summary_stats = statistics(body)
                elif opcode == 0x08:
                    body.u64(), body.u64()
                    self.summary_chunks.append({"offset": body.u64(), "length": body.u64()})
                elif opcode == 0x03:
                    self._schema(body, into=self.summary_schemas)
                elif opcode == 0x04:
                    self._channel(body, into=self.summary_channels)
            except Truncated:
                r.problems.append(f"a {OPCODES.get(opcode, opcode)} record in the summary is malformed")

    def scan(self) -> None:
        buf = self.buf
        if len(buf) == 0:
            raise NotMcapError(f"{self.path} is empty, not an MCAP log")
        if len(buf) < 8 or bytes(buf[:8]) != MAGIC:
            head = bytes(buf[:8])
            raise NotMcapError(f"{self.path} is not an MCAP log (it starts with {head!r}, MCAP files start with "
                               f"{MAGIC!r})")
        self._read_footer()
        pos: int | None = 8
        while pos is not None and pos < len(buf):
            stop = self._walk(pos)
            pos = None if stop is None else self._past_broken_record(*stop)
        self._note_unclosed()
        self._use_summary_names()
        self._compare_summary()

    def _walk(self, pos: int) -> tuple[int, int, int] | None:
        """Read whole records from ``pos`` to the footer or the end of the file; the record
        that does not fit, if one does not: (offset, bytes it needs, opcode)."""
        r = self.report
        for offset, opcode, start, end in iter_records(self.buf, pos, len(self.buf)):
            if opcode is None:
                return offset, start, end
            r.records[OPCODES.get(opcode, f"unknown-{opcode:#04x}")] += 1
            if opcode == 0x02:  # the footer (also one without a DataEnd): the end
                return None
            if self.in_summary:
                continue
            self._data_record(opcode, offset, Body(self.buf, start, end))
            r.whole_bytes = end
        return None

    def _data_record(self, opcode: int, offset: int, body: Body) -> None:
        """One whole record of the data section."""
        r, buf = self.report, self.buf
        try:
            if opcode == 0x01:
                r.profile, r.library = body.string(), body.string()
            elif opcode == 0x03:
                self._schema(body)
            elif opcode == 0x04:
                self._channel(body)
            elif opcode == 0x05:
                self._accept(self._message(body, offset))
            elif opcode == 0x06:
                declared = struct.unpack_from("<Q", buf, offset + 1)[0]
                if declared != body.end - body.pos:
                    r.problems.append(
                        f"the chunk at byte {offset} has a damaged length field ({declared}; its contents are "
                        f"{body.end - body.pos} bytes); read by its contents"
                    )
                self._chunk(body, offset)
            elif opcode == 0x0F:
                r.data_end = True
                self.in_summary = True
                stored = body.u32()
                if stored:
                    actual = zlib.crc32(buf[:offset])
                    r.data_crc = "ok" if actual == stored else "mismatch"
                    if actual != stored:
                        r.problems.append(f"the data section fails its CRC (stored {stored:#010x}, computed "
                                          f"{actual:#010x})")
            elif opcode not in OPCODES:
                r.problems.append(f"unknown record opcode {opcode:#04x} at byte {offset} skipped")
        except (Truncated, struct.error):
            r.problems.append(f"a {OPCODES.get(opcode, opcode)} record at byte {offset} is malformed; skipped")

    def _past_broken_record(self, offset: int, needed: int, opcode: int) -> int | None:
        """A record that does not fit: the end of a truncated file (None), or broken framing,
        past which reading resumes at the next whole chunk (its offset; None if there is none)."""
        r, size = self.report, len(self.buf)
        plausible = opcode in OPCODES and not (r.footer and offset < size - 8 - FOOTER_SIZE)
        resume = self._resync(offset + 1)
        if resume is None and plausible:
            r.truncated_at = offset
            what = OPCODES.get(opcode, "record")
            text = (f"the file ends at byte {size} inside a {what} record starting at byte {offset} ({size - offset} "
                    f"of {needed} bytes)")
            if opcode == 0x06:
                self._salvage_truncated_chunk(offset)
                text += f"; {r.salvaged_messages} whole messages salvaged from it, the rest of it is lost"
            r.problems.append(text)
            return None
        if resume is None:
            r.problems.append(f"broken record framing at byte {offset}; nothing after it could be read "
                              f"({size - offset} bytes lost)")
            r.truncated_at = offset
            return None
        r.skipped_bytes += resume - offset
        r.problems.append(f"broken record framing at byte {offset}; skipped {resume - offset} bytes to the next whole "
                          f"chunk at byte {resume}")
        return resume

    def _note_unclosed(self) -> None:
        r = self.report
        if not r.data_end:
            last = r.message_end_ns
            when = f"; the last whole message is from {_when(last)}" if last else ""
            r.problems.append(
                "no data-end record, summary or footer: the log was never closed (a killed process or one still "
                f"writing){when}; "
                "`maple-agent audit --recover` rewrites it into an indexed file"
            )
        elif not r.footer:
            r.problems.append("the footer is missing or damaged: the summary cannot be trusted or found")

    def _compare_summary(self) -> None:
        r, stats = self.report, self.summary_stats
        if stats is None:
            return
        mismatches = []
        if stats["message_count"] != r.messages:
            mismatches.append(f"summary counts {stats['message_count']} messages, the data section holds {r.messages}")
        if stats["chunk_count"] != r.chunks:
            mismatches.append(f"summary counts {stats['chunk_count']} chunks, the data section holds {r.chunks}")
        counted = Counter(m.channel_id for m in self.messages)
        for channel, count in sorted(stats["channel_message_counts"].items()):
            if counted.get(channel, 0) != count:
                topic = self.channels[channel].topic if channel in self.channels else f"channel {channel}"
                mismatches.append(f"summary counts {count} messages on {topic}, the data section holds "
                                  f"{counted.get(channel, 0)}")
        if stats["channel_count"] != len(self.channels):
            mismatches.append(f"summary counts {stats['channel_count']} channels, found {len(self.channels)}")
        indexed = {c["offset"] for c in self.summary_chunks}
        if self.summary_chunks and indexed != set(self.chunk_offsets):
            missing = sorted(indexed - set(self.chunk_offsets))
            mismatches.append(f"{len(missing)} indexed chunks were not found where the index says (bytes "
                              f"{missing[:5]})")
        r.summary_mismatches = mismatches
        r.problems += mismatches


def scan(path: str | Path) -> ScanReport:
    """``mcap doctor``: walk the file and report (``NotMcapError`` if it is not MCAP)."""
    return read(path).report


def read(path: str | Path) -> McapContents:
    """Everything whole in the file, in file order, and the scan report."""
    path = Path(path)
    if not path.is_file():
        raise NotMcapError(f"no file at {path}", hint="Pass the path of an episode log (.mcap) or a folder of them.")
    scanner = _Scanner(path)
    scanner.scan()
    return McapContents(scanner.report, scanner.schemas, scanner.channels, scanner.messages)
