"""The log's channels: the JSON Schemas of the agent's own (JSON) channels and the foxglove
message type of each image, transform and log channel.

This is the log format: readers of today's logs depend on it; a change here is a new
``RECORDER_VERSION``.
"""

from __future__ import annotations

import warnings

with warnings.catch_warnings():
    warnings.simplefilter("ignore", DeprecationWarning)
    import foxglove.messages as fox

_NULLABLE_INT = {"type": ["integer", "null"]}
_ERROR = {
    "type": "object",
    "properties": {"kind": {"type": "string"}, "message": {"type": "string"}, "hint": {"type": "string"}},
    "required": ["kind", "message"],
}
_POSE = {
    "type": "object",
    "properties": {
        "position": {"type": "array", "items": {"type": "number"}, "minItems": 3, "maxItems": 3},
        "quat_wxyz": {"type": "array", "items": {"type": "number"}, "minItems": 4, "maxItems": 4},
    },
    "required": ["position", "quat_wxyz"],
}
JSON_SCHEMAS: dict[str, tuple[str, dict]] = {
    "/episode/meta": (
        "maple_agent.EpisodeMeta",
        {
            "title": "maple_agent.EpisodeMeta",
            "description": "What is needed to rebuild and judge the episode: seed, scene, plan, model hash, versions.",
            "type": "object",
            "properties": {
                "episode_id": {"type": "string"},
                "seed": _NULLABLE_INT,
                "scene": {"type": ["object", "null"]},
                "plan": {"type": ["object", "null"]},
                "checkpoint_sha256": {"type": ["string", "null"]},
                "versions": {"type": "object"},
                "started_at": {"type": "string"},
                "recorder": {"type": "object"},
            },
            "required": ["episode_id", "started_at", "recorder"],
        },
    ),
    "/tool/schema": (
        "maple_agent.ToolSchema",
        {
            "title": "maple_agent.ToolSchema",
            "description": "A tool's input (call) or output (result) JSON Schema, $ref-free, as first used.",
            "type": "object",
            "properties": {
                "tool": {"type": "string"},
                "direction": {"enum": ["call", "result"]},
                "schema": {"type": "object"},
            },
            "required": ["tool", "direction", "schema"],
        },
    ),
    "/tool/call": (
        "maple_agent.ToolCall",
        {
            "title": "maple_agent.ToolCall",
            "description": "One tool call: its step, attempt, the step it derives from and its arguments.",
            "type": "object",
            "properties": {
                "step": {"type": "integer", "minimum": 0},
                "tool": {"type": "string"},
                "attempt": {"type": "integer", "minimum": 1},
                "parent": _NULLABLE_INT,
                "args": {"type": "object"},
            },
            "required": ["step", "tool", "attempt", "parent", "args"],
        },
    ),
    "/tool/result": (
        "maple_agent.ToolResult",
        {
            "title": "maple_agent.ToolResult",
            "description": "One tool result: ok, the result or the typed error, and the call's duration.",
            "type": "object",
            "properties": {
                "step": {"type": "integer", "minimum": 0},
                "tool": {"type": "string"},
                "ok": {"type": "boolean"},
                "result": {"type": "object"},
                "error": {"anyOf": [_ERROR, {"type": "null"}]},
                "duration_s": {"type": "number", "minimum": 0},
            },
            "required": ["step", "tool", "ok", "result", "error", "duration_s"],
        },
    ),
    "/episode/observation": (
        "maple_agent.Observation",
        {
            "title": "maple_agent.Observation",
            "description": "An observation's handle and what is needed to rebuild its camera views.",
            "type": "object",
            "properties": {
                "observation_id": {"type": "string"},
                "index": {"type": "integer", "minimum": 0},
                "step": _NULLABLE_INT,
                "time": {"type": "number"},
                "cameras": {"type": "array", "items": {"type": "string"}},
                "poses": {"type": "object", "additionalProperties": _POSE},
                "intrinsics": {
                    "type": "object",
                    "additionalProperties": {
                        "type": "object",
                        "properties": {k: {"type": "number"} for k in ("width", "height", "fx", "fy", "cx", "cy")},
                        "required": ["width", "height", "fx", "fy", "cx", "cy"],
                    },
                },
                "joint_positions": {"type": "array", "items": {"type": "number"}},
                "jaw_width": {"type": "number"},
            },
            "required": ["observation_id", "index", "step", "time", "cameras", "poses", "intrinsics", "joint_positions", "jaw_width"],
        },
    ),
    "/perception/grasps": (
        "maple_agent.Grasps",
        {
            "title": "maple_agent.Grasps",
            "description": "A predicted mask's handle and its ranked grasps (2D [u, v, theta, width, height, quality] and 6D).",
            "type": "object",
            "properties": {
                "mask_id": {"type": "string"},
                "index": {"type": "integer", "minimum": 0},
                "camera": {"type": "string"},
                "step": _NULLABLE_INT,
                "observation_id": {"type": ["string", "null"]},
                "query": {"type": ["string", "null"]},
                "has_quality": {"type": "boolean"},
                "grasps": {"type": "object"},
            },
            "required": ["mask_id", "index", "camera", "step", "has_quality", "grasps"],
        },
    ),
    "/robot/joints": (
        "maple_agent.JointState",
        {
            "title": "maple_agent.JointState",
            "description": "Joint positions at a sim time (rad for hinges, m for slides).",
            "type": "object",
            "properties": {
                "sim_time": {"type": "number"},
                "step": _NULLABLE_INT,
                "joints": {"type": "object", "additionalProperties": {"type": "number"}},
            },
            "required": ["sim_time", "step", "joints"],
        },
    ),
    "/sim/state": (
        "maple_agent.SimState",
        {
            "title": "maple_agent.SimState",
            "description": "The full MuJoCo state (mj_getState, mjSTATE_INTEGRATION) as little-endian float64, base64.",
            "type": "object",
            "properties": {
                "sim_time": {"type": "number"},
                "step": _NULLABLE_INT,
                "spec": {"type": "string"},
                "size": {"type": "integer", "minimum": 0},
                "dtype": {"const": "<f8"},
                "data": {"type": "string", "contentEncoding": "base64"},
            },
            "required": ["sim_time", "step", "spec", "size", "dtype", "data"],
        },
    ),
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
