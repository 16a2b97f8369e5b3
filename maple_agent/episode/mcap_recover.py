"""Our own ``mcap recover``: every whole message of a log, as ``mcap_scan.read`` finds them,
rewritten into a finished, indexed file, written aside and linked into place, never over
an existing file.
"""

from __future__ import annotations

import os
import tempfile
from dataclasses import dataclass
from pathlib import Path

from mcap.writer import CompressionType, Writer

from maple_agent.episode.mcap_scan import McapContents, read
from maple_agent.errors import ToolInputError


@dataclass(frozen=True)
class RecoverReport:
    source: str
    output: str
    messages: int
    channels: int
    problems: list[str]


def recover(path: str | Path, out: str | Path) -> RecoverReport:
    """``mcap recover``: rewrite every whole message of ``path`` into a finished, indexed
    ``out``, which must not exist (it is written aside and linked into place, never over
    a file that appeared meanwhile)."""
    contents = read(path)
    out = Path(out)
    if out.resolve() == Path(path).resolve():
        raise ToolInputError(f"recover writes a new file; {out} is the input", hint="Pass another output path.")
    if out.exists() or out.is_symlink():
        raise ToolInputError(f"{out} already exists; recover never overwrites a file",
                             hint="Pass a path that does not exist yet.")
    handle, name = tempfile.mkstemp(prefix=f".{out.name}.", suffix=".partial", dir=out.parent)
    tmp = Path(name)
    try:
        with os.fdopen(handle, "wb") as stream:
            messages, channels = _rewrite(contents, stream)
        os.link(tmp, out)  # fails, rather than overwrites, if ``out`` appeared meanwhile
    except FileExistsError:
        raise ToolInputError(f"{out} appeared while recovering; recover never overwrites a file",
                             hint="Pass a path that does not exist yet.") from None
    finally:
        tmp.unlink(missing_ok=True)
    return RecoverReport(str(path), str(out), messages, channels, list(contents.report.problems))


def _rewrite(contents: McapContents, stream) -> tuple[int, int]:
    """Every message whose channel is known, with its schema and channel, as a finished MCAP;
    returns (messages, channels) written."""
    written = 0
    writer = Writer(stream, compression=CompressionType.ZSTD, enable_data_crcs=True)
    library = contents.report.library or "unknown writer"
    writer.start(profile=contents.report.profile, library=f"{library}; recovered by maple-agent")
    schema_ids: dict[int, int] = {}
    channel_ids: dict[int, int] = {}
    for message in contents.messages:
        channel = contents.channels.get(message.channel_id)
        if channel is None:
            continue
        if channel.id not in channel_ids:
            schema = contents.schemas.get(channel.schema_id)
            if schema is not None and schema.id not in schema_ids:
                schema_ids[schema.id] = writer.register_schema(schema.name, schema.encoding, schema.data)
            channel_ids[channel.id] = writer.register_channel(
                channel.topic, channel.message_encoding, schema_ids.get(channel.schema_id, 0), channel.metadata
            )
        writer.add_message(
            channel_ids[channel.id], log_time=message.log_time, data=message.data, publish_time=message.publish_time,
            sequence=message.sequence
        )
        written += 1
    writer.finish()
    return written, len(channel_ids)
