"""How the recorder's values become message bytes: JSON that never fails on an odd value
or a NaN, ``$ref``-free JSON Schemas (Foxglove follows no ``$ref``), and the foxglove
messages' parts (stamps, raw images, frame transforms, masks as mono8).
"""

from __future__ import annotations

import dataclasses
import json
import math
import warnings
from pathlib import Path
from typing import Any

import numpy as np

from maple_agent.errors import ToolInputError
from maple_agent.types import Pose

with warnings.catch_warnings():
    warnings.simplefilter("ignore", DeprecationWarning)
    import foxglove.messages as fox


def _json_default(value: Any) -> Any:
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, Path):
        return str(value)
    if isinstance(value, Pose):
        return {"position": value.position.tolist(), "quat_wxyz": value.quat.tolist()}
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        return dataclasses.asdict(value)
    if isinstance(value, (set, frozenset, tuple)):
        return list(value)
    if hasattr(value, "model_dump"):  # a pydantic model
        return value.model_dump(mode="json")
    return repr(value)  # never let an odd value in a result crash the episode; the log shows what it was


def _finite(value: Any) -> Any:
    """Non-finite floats as strings ("NaN", "Infinity"): JSON has no NaN."""
    if isinstance(value, float) and not math.isfinite(value):
        return "NaN" if math.isnan(value) else ("Infinity" if value > 0 else "-Infinity")
    if isinstance(value, dict):
        return {k: _finite(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_finite(v) for v in value]
    return value


def to_json(value: Any) -> bytes:
    try:
        return json.dumps(value, separators=(",", ":"), allow_nan=False, default=_json_default).encode()
    except ValueError:
        plain = json.loads(json.dumps(value, default=_json_default))
        return json.dumps(_finite(plain), separators=(",", ":"), allow_nan=False).encode()


def inline_refs(schema: Any, _root: Any = None, _depth: int = 0) -> Any:
    """The JSON Schema with every local ``$ref`` replaced by what it points to.

    Foxglove does not follow ``$ref``; pydantic writes nested models as ``$defs`` +
    ``$ref``. A recursive model is cut at depth 16 (an empty schema accepts anything).
    """
    root = schema if _root is None else _root
    if isinstance(schema, list):
        return [inline_refs(item, root, _depth) for item in schema]
    if not isinstance(schema, dict):
        return schema
    if "$ref" in schema and isinstance(schema["$ref"], str) and schema["$ref"].startswith("#/"):
        if _depth >= 16:
            return {}
        target: Any = root
        for part in schema["$ref"][2:].split("/"):
            target = target[part.replace("~1", "/").replace("~0", "~")]
        merged = {k: v for k, v in schema.items() if k != "$ref"}
        resolved = inline_refs(target, root, _depth + 1)
        return {**resolved, **inline_refs(merged, root, _depth)} if merged else resolved
    return {k: inline_refs(v, root, _depth) for k, v in schema.items() if k not in ("$defs", "definitions")}



def fox_stamp(log_time: int) -> fox.Timestamp:
    return fox.Timestamp(log_time // 1_000_000_000, log_time % 1_000_000_000)


def raw_image(log_time: int, frame: str, array: np.ndarray, encoding: str) -> bytes:
    array = np.ascontiguousarray(array)
    height, width = array.shape[:2]
    return fox.RawImage(
        timestamp=fox_stamp(log_time),
        frame_id=frame,
        width=width,
        height=height,
        encoding=encoding,
        step=width * array.dtype.itemsize * (array.shape[2] if array.ndim == 3 else 1),
        data=array.tobytes(),
    ).encode()


def pose_values(pose: Pose | tuple) -> list[float]:
    """[x, y, z, qw, qx, qy, qz] of a ``Pose`` or a ``(position, quat_wxyz)`` pair (a copy)."""
    position, quat = (pose.position, pose.quat) if isinstance(pose, Pose) else pose
    values = position.tolist() if isinstance(position, np.ndarray) else [float(p) for p in position]
    values += quat.tolist() if isinstance(quat, np.ndarray) else [float(q) for q in quat]
    if len(values) != 7:
        raise ToolInputError(f"a frame must be a Pose or (position[3], quat_wxyz[4]), got {len(values)} numbers")
    return values


def transform_values(stamp: fox.Timestamp, child: str, values: list[float],
                     parent: str = "world") -> fox.FrameTransform:
    px, py, pz, w, x, y, z = values
    return fox.FrameTransform(
        timestamp=stamp,
        parent_frame_id=parent,
        child_frame_id=child,
        translation=fox.Vector3(x=px, y=py, z=pz),
        rotation=fox.Quaternion(x=x, y=y, z=z, w=w),
    )


def transform(stamp: fox.Timestamp, child: str, pose: Pose | tuple, parent: str = "world") -> fox.FrameTransform:
    return transform_values(stamp, child, pose_values(pose), parent)


def mask_to_mono8(mask: np.ndarray) -> np.ndarray:
    """A mask (bool, probability in [0, 1] or uint8 0/1 or 0-255) as mono8, probability x 255."""
    mask = np.asarray(mask)
    if mask.ndim != 2:
        raise ToolInputError(f"a mask must be (H, W), got shape {mask.shape}")
    if mask.dtype == bool:
        return mask.astype(np.uint8) * 255
    if mask.dtype == np.uint8:
        return mask * 255 if mask.max(initial=0) <= 1 else mask
    return np.round(np.clip(np.nan_to_num(mask.astype(np.float32)), 0.0, 1.0) * 255).astype(np.uint8)


def view_dict(pose: Pose) -> dict:
    return {"position": pose.position.tolist(), "quat_wxyz": pose.quat.tolist()}
