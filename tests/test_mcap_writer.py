"""The lean MCAP writer against the official reader, the mcap library's writer and our scanner."""

import io
import json

from mcap.reader import make_reader
from mcap.writer import CompressionType, Writer

from maple_agent.episode import mcap_scan
from maple_agent.episode.mcap_writer import McapWriter


def write(writer, flush_every: int = 7) -> None:
    """The same episode-like stream through either writer: schemas, channels (one with
    metadata), metadata, messages on three channels, flushed every few messages."""
    writer.start(profile="", library="test")
    writer.add_metadata("episode", {"seed": "3", "id": "ep"})
    schema = writer.register_schema("Call", "jsonschema", b'{"type": "object"}')
    channels = [writer.register_channel("/tool/call", "json", schema),
                writer.register_channel("/robot/joints", "json", schema, {"rate": "10 Hz"}),
                writer.register_channel("/raw", "application/octet-stream", 0)]
    for k in range(40):
        data = json.dumps({"k": k}).encode() if k % 3 != 2 else bytes(range(256)) * (k + 1)
        writer.add_message(channels[k % 3], log_time=1_000 + 10 * k, data=data, publish_time=1_000 + 10 * k + 1, sequence=k)
        if k % flush_every == flush_every - 1:
            writer.flush()
    writer.finish()


def official(data: bytes):
    reader = make_reader(io.BytesIO(data))
    messages = [(c.topic, c.message_encoding, dict(c.metadata), s.name if s else None, m.log_time, m.publish_time, m.sequence, m.data)
                for s, c, m in reader.iter_messages()]
    return reader.get_summary(), messages, [(m.name, dict(m.metadata)) for m in reader.iter_metadata()]


def test_the_lean_writer_writes_what_the_mcap_library_writes(tmp_path):
    ours, theirs = io.BytesIO(), io.BytesIO()
    write(McapWriter(ours, chunk_size=2048))
    write(Writer(theirs, chunk_size=2048, compression=CompressionType.ZSTD, enable_data_crcs=True))
    summary, messages, metadata = official(ours.getvalue())
    their_summary, their_messages, their_metadata = official(theirs.getvalue())
    assert messages == their_messages and len(messages) == 40
    assert metadata == their_metadata == [("episode", {"seed": "3", "id": "ep"})]
    stats, theirs_stats = summary.statistics, their_summary.statistics
    for name in ("message_count", "schema_count", "channel_count", "metadata_count", "message_start_time", "message_end_time"):
        assert getattr(stats, name) == getattr(theirs_stats, name), name
    assert dict(stats.channel_message_counts) == dict(theirs_stats.channel_message_counts)
    assert stats.chunk_count == len(summary.chunk_indexes) > 5  # flushes and the small chunk size both cut chunks

    path = tmp_path / "ours.mcap"
    path.write_bytes(ours.getvalue())
    report = mcap_scan.scan(path)
    assert report.ok and report.data_crc == "ok" and report.summary_crc == "ok" and report.chunks_crc_checked == report.chunks
    assert report.messages == 40 and not report.summary_mismatches


def test_chunk_and_message_indexes_point_at_their_records():
    stream = io.BytesIO()
    write(McapWriter(stream, chunk_size=1 << 20), flush_every=10)
    data = stream.getvalue()
    summary = make_reader(io.BytesIO(data)).get_summary()
    for index in summary.chunk_indexes:
        assert data[index.chunk_start_offset] == 0x06  # a Chunk record starts there
        for channel_id, offset in index.message_index_offsets.items():
            assert data[offset] == 0x07 and int.from_bytes(data[offset + 9 : offset + 11], "little") == channel_id
        first = min(index.message_index_offsets.values())
        assert first == index.chunk_start_offset + index.chunk_length
        assert sum(1 for _ in index.message_index_offsets) <= 3
