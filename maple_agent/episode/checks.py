"""The audit's checks of an episode log: whole file, every call answered, every message
valid against the schema it was logged with, time never going back, the model's hash.

Each check is ``{"name", "ok", "detail"}``, ``ok`` None when it could not run: a skipped
check is never a pass.
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path
from typing import Any

from maple_agent.episode import mcap_format
from maple_agent.episode.logged import Episode
from maple_agent.episode.protobuf import decode_protobuf, unknown_fields


def _check(name: str, ok: bool | None, detail: str) -> dict:
    return {"name": name, "ok": ok, "detail": detail}


def _validation_failures(episode: Episode) -> tuple[int, list[str]]:
    contents = episode.contents
    validators: dict[int, Any] = {}
    failures: list[str] = []
    checked = 0
    for message in contents.messages:
        channel = contents.channels.get(message.channel_id)
        if channel is None:
            failures.append(f"message on unknown channel {message.channel_id}")
            continue
        checked += 1
        failure = _message_failure(channel, contents.schemas.get(channel.schema_id), message, validators)
        if failure:
            failures.append(failure)
    tool_checked, tool_failures = _tool_payload_failures(episode)
    return checked + tool_checked, failures + tool_failures + episode.malformed


def _message_failure(channel: mcap_format.Channel, schema: mcap_format.Schema | None, message: mcap_format.Message,
                     validators: dict) -> str | None:
    """Why ``message`` does not validate against its channel's schema (None when it does)."""
    if channel.message_encoding == "json":
        return _json_failure(channel, schema, message, validators)
    if channel.message_encoding != "protobuf":
        return f"{channel.topic}: unexpected message encoding {channel.message_encoding!r}"
    if schema is None or schema.encoding != "protobuf":
        return f"{channel.topic}: no protobuf descriptor registered"
    try:
        decoded = decode_protobuf(schema, message.data)
    except Exception as error:  # noqa: BLE001
        return f"{channel.topic} #{message.sequence}: does not decode as {schema.name} ({error})"
    if unknown_fields(decoded):
        return f"{channel.topic} #{message.sequence}: fields unknown to {schema.name}"
    return None


def _json_failure(channel: mcap_format.Channel, schema: mcap_format.Schema | None, message: mcap_format.Message,
                  validators: dict) -> str | None:
    import jsonschema

    try:
        body = json.loads(message.data)
    except (ValueError, RecursionError) as error:
        return f"{channel.topic}: not JSON ({error})"
    if schema is None or schema.encoding != "jsonschema":
        return f"{channel.topic}: no JSON Schema registered"
    if channel.id not in validators:
        try:
            validators[channel.id] = _validator(json.loads(schema.data))
        except (ValueError, TypeError, LookupError, RecursionError, jsonschema.exceptions.SchemaError) as bad:
            validators[channel.id] = None  # said once for the channel
            return (f"{channel.topic}: its registered schema {schema.name!r} is not a usable JSON Schema "
                    f"({type(bad).__name__})")
    if validators[channel.id] is None:
        return None
    error = jsonschema.exceptions.best_match(validators[channel.id].iter_errors(body))
    return None if error is None else f"{channel.topic} #{message.sequence}: {error.message}"


def _tool_payload_failures(episode: Episode) -> tuple[int, list[str]]:
    """Each tool's own arguments and results against the schemas the tool declared."""
    import jsonschema

    checked, failures = 0, []
    for step in episode.steps:
        for direction, payload in (("call", step.args), ("result", step.result if step.ok else None)):
            schema = episode.tool_schemas.get((step.tool, direction))
            if payload is None or not schema:
                continue
            checked += 1
            properties = schema.get("properties") if isinstance(schema.get("properties"), dict) else {"ok": 1}
            if direction == "result" and "ok" in payload and "ok" not in properties:
                payload = {k: v for k, v in payload.items() if k != "ok"}
            try:
                error = jsonschema.exceptions.best_match(_validator(schema).iter_errors(payload))
            except (ValueError, TypeError, LookupError, RecursionError, jsonschema.exceptions.SchemaError) as bad:
                failures.append(f"step {step.step} {step.tool}: its {direction} schema is not a usable JSON Schema "
                                f"({type(bad).__name__})")
                continue
            if error is not None:
                failures.append(f"step {step.step} {step.tool} {direction}: {error.message}")
    return checked, failures


def _validator(schema: Any):
    """A validator of ``schema``, checked first (``SchemaError`` for one that is not a schema)."""
    import jsonschema

    cls = jsonschema.validators.validator_for(schema)
    cls.check_schema(schema)
    return cls(schema)


def _monotonic_failures(episode: Episode) -> list[str]:
    contents = episode.contents
    failures = []
    last_global = 0
    last_by_channel: dict[int, int] = {}
    for message in contents.messages:
        if message.log_time < last_global:
            failures.append(f"{contents.topic(message)}: log time {message.log_time} after {last_global}")
        if message.log_time < last_by_channel.get(message.channel_id, 0):
            failures.append(f"{contents.topic(message)}: log time goes backwards")
        last_global = max(last_global, message.log_time)
        last_by_channel[message.channel_id] = message.log_time
    for a, b in zip(episode.steps, episode.steps[1:]):
        if b.called_at < a.called_at:
            failures.append(f"step {b.step} was called before step {a.step}")
    for s in episode.steps:
        if s.finished_at is not None and s.finished_at < s.called_at:
            failures.append(f"step {s.step}'s result is logged before its call")
    for a, b in zip(episode.sim_states, episode.sim_states[1:]):
        if b.sim_time < a.sim_time - 1e-12:
            failures.append(f"sim time goes back from {a.sim_time:.3f} to {b.sim_time:.3f} s")
            break
    return failures


def installed_checkpoint() -> Path | None:
    from maple_agent.perception.maplegrasp.checkpoint import shipped_checkpoint

    path = shipped_checkpoint()
    return path if path.is_file() else None


def run_checks(episode: Episode, checkpoint: str | Path | None = None) -> list[dict]:
    """The audit's checks, each ``{"name", "ok" (True, False or None when skipped), "detail"}``."""
    checks = []
    scan = episode.scan
    checks.append(_check("log file is whole", scan.ok,
                         "; ".join(scan.problems) or f"{scan.chunks} chunks, CRCs and summary check"))
    unfinished = [s.step for s in episode.steps if not s.finished]
    detail = "all {} calls have results".format(len(episode.steps))
    if unfinished or episode.orphan_results or episode.duplicate_steps:
        parts = []
        if unfinished:
            parts.append(f"steps without a result: {unfinished}")
        if episode.orphan_results:
            parts.append(f"results without a call: {episode.orphan_results}")
        if episode.duplicate_steps:
            parts.append(f"step numbers used twice: {episode.duplicate_steps}")
        detail = "; ".join(parts)
    checks.append(_check("every call has a result",
                         not (unfinished or episode.orphan_results or episode.duplicate_steps), detail))
    checked, failures = _validation_failures(episode)
    checks.append(
        _check(
            "messages validate against their recorded schemas",
            not failures,
            f"{checked} messages and tool payloads validated" if not failures
            else f"{len(failures)} failures: " + "; ".join(failures[:5]),
        )
    )
    failures = _monotonic_failures(episode)
    checks.append(_check("timestamps are monotonic", not failures,
                         "log times, step order and sim time never go back" if not failures
                         else "; ".join(failures[:5])))
    logged = episode.meta.get("checkpoint_sha256")
    path = Path(checkpoint) if checkpoint else installed_checkpoint()
    if not logged:
        checks.append(_check("checkpoint hash matches the installed model", None,
                             "the episode logged no checkpoint hash"))
    elif path is None or not path.is_file():
        checks.append(_check("checkpoint hash matches the installed model", None,
                             "no installed checkpoint to compare with"))
    else:
        actual = hashlib.sha256(path.read_bytes()).hexdigest()
        checks.append(
            _check(
                "checkpoint hash matches the installed model",
                actual == logged,
                f"{path.name} sha256 {actual[:12]}… {'matches' if actual == logged else 'differs from'} the logged "
                f"{logged[:12]}…",
            )
        )
    return checks
