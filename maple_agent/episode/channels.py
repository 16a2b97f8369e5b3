"""The log's channels: the JSON Schemas of the agent's own (JSON) channels, derived from
their records (``records``), and the foxglove message type of each image, transform and
log channel.

This is the log format: readers depend on it; a change here is a new ``FORMAT_VERSION``.
"""

from __future__ import annotations

import warnings

from maple_agent.episode.encoding import inline_refs
from maple_agent.episode.records import CHANNELS, Record

with warnings.catch_warnings():
    warnings.simplefilter("ignore", DeprecationWarning)
    import foxglove.messages as fox


def record_schema(name: str, model: type[Record]) -> dict:
    """The record's JSON Schema as the log registers it: $ref-free, its docstring the description."""
    schema = inline_refs(model.model_json_schema(mode="serialization", by_alias=True))
    rest = {k: v for k, v in schema.items() if k not in ("title", "description")}
    return {"title": name, "description": " ".join((model.__doc__ or "").split()), **rest}


JSON_SCHEMAS: dict[str, tuple[str, dict]] = {
    topic: (name, record_schema(name, model)) for topic, (name, model) in CHANNELS.items()
}
FOXGLOVE_TYPES = {
    "image": fox.CompressedImage,
    "depth": fox.RawImage,
    "instances": fox.RawImage,
    "calibration": fox.CameraCalibration,
    "mask": fox.RawImage,
    "quality": fox.RawImage,
    "tf": fox.FrameTransforms,
    "log": fox.Log,
}
