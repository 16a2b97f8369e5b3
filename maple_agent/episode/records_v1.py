"""Logs of format 1 (and of writers that never said their format) read into today's records.

Format 1 had schemas but no records: its reader tolerated a missing field, guessed the
grasps' key among the spellings writers used, judged success by one of several result
keys and named a tool's category by its name. That guessing lives here and only here,
so that logs written before format 2 keep reading as they did.
"""

from __future__ import annotations

import base64
from typing import Any

from maple_agent.episode.records import (
    Grasp2DRow,
    Grasps,
    ObservationRecord,
    PerceptionRecord,
    Record,
    RecordError,
    SimStateRecord,
    ToolCall,
    ToolError,
    ToolResult,
    ToolSchema,
)

SUCCESS_KEYS = ("success", "holding", "held", "grasped", "lifted", "verified")
GRASP_2D_KEYS = ("grasps_2d", "2d", "grasps2d", "ranked_2d", "rectangles", "grasps")
PERCEPTION_TOOLS = ("observe", "segment_target", "detect_grasp", "grasp_6dof", "ensemble_masks", "zero_shot_grasp")
MOTION_TOOLS = ("execute_grasp", "lift", "place", "move_home", "open_gripper", "verify_grasp")
_NUMBER = (int, float)
_OPTIONAL_INT = (int, type(None))
_OPTIONAL_STR = (str, type(None))


def category(tool: str) -> str:
    return "perception" if tool in PERCEPTION_TOOLS else "motion" if tool in MOTION_TOOLS else "other"


def success(result: dict | None) -> bool:
    """A passed ``verify_grasp``'s verdict: the first boolean among the keys writers used."""
    for key in SUCCESS_KEYS:
        if isinstance((result or {}).get(key), bool):
            return result[key]
    return True


def _need(body: Any, key: str, kind: type | tuple[type, ...], default: Any = ...) -> Any:
    """``body[key]`` if it is a ``kind`` (``default`` when absent, if given), else ``RecordError``."""
    if not isinstance(body, dict):
        raise RecordError(f"the record is a JSON {type(body).__name__}, not an object")
    if key not in body:
        if default is not ...:
            return default
        raise RecordError(f"it has no {key!r}")
    value = body[key]
    kinds = kind if isinstance(kind, tuple) else (kind,)
    if not isinstance(value, kinds) or (isinstance(value, bool) and bool not in kinds):
        raise RecordError(f"its {key!r} is {type(value).__name__}, not {' or '.join(k.__name__ for k in kinds)}")
    return value


def _call(body: Any) -> ToolCall:
    return ToolCall.model_construct(
        step=_need(body, "step", int),
        tool=_need(body, "tool", str),
        attempt=_need(body, "attempt", int, 1),
        parent=_need(body, "parent", _OPTIONAL_INT, None),
        args=_need(body, "args", dict, {}),
    )


def _error(error: dict | None) -> ToolError | None:
    if error is None:
        return None
    text = {k: str(error[k]) for k in ("kind", "message", "hint") if k in error}
    return ToolError.model_construct(
        kind=text.get("kind", "?"),
        message=text.get("message", ""),
        hint=text.get("hint"),
        details=error.get("details") if isinstance(error.get("details"), dict) else None,
    )


def _result(body: Any) -> ToolResult:
    return ToolResult.model_construct(
        step=_need(body, "step", int),
        tool=body.get("tool") if isinstance(body.get("tool"), str) else "",
        ok=_need(body, "ok", bool),
        result=_need(body, "result", (dict, type(None)), None),
        error=_error(_need(body, "error", (dict, type(None)), None)),
        duration_s=_need(body, "duration_s", (*_NUMBER, type(None)), None),
    )


def _observation(body: Any) -> ObservationRecord:
    cameras = list(_need(body, "cameras", list))
    if not all(isinstance(c, str) for c in cameras):
        raise RecordError("its 'cameras' are not all strings")
    return ObservationRecord.model_construct(
        observation_id=_need(body, "observation_id", str),
        index=_need(body, "index", int),
        step=_need(body, "step", _OPTIONAL_INT, None),
        time=float(_need(body, "time", _NUMBER)),
        cameras=cameras,
        poses=_need(body, "poses", dict),
        intrinsics=_need(body, "intrinsics", dict),
        joint_positions=[float(v) for v in _need(body, "joint_positions", list)],
        jaw_width=float(_need(body, "jaw_width", _NUMBER)),
    )


def _rows(items: Any) -> list[Grasp2DRow] | None:
    """Ranked 2D grasps: ``[u, v, theta, width, height, quality]`` rows or objects with those keys."""
    if not isinstance(items, list) or not items:
        return None
    out = []
    for item in items:
        if isinstance(item, dict) and {"u", "v", "theta", "width", "height"} <= set(item):
            values = {k: float(item[k]) for k in ("u", "v", "theta", "width", "height")}
            out.append(Grasp2DRow.model_construct(rank=None, **values, quality=float(item.get("quality", 1.0))))
        elif isinstance(item, (list, tuple)) and len(item) >= 5 and all(isinstance(x, (int, float)) for x in item[:6]):
            row = [float(x) for x in item[:6]] + [1.0] * (6 - len(item[:6]))
            out.append(
                Grasp2DRow.model_construct(
                    rank=None, **dict(zip(("u", "v", "theta", "width", "height", "quality"), row))
                )
            )
        else:
            return None
    return out


def _ranked_2d(grasps: Any) -> list[Grasp2DRow]:
    """The rows under the first key of ``GRASP_2D_KEYS`` that holds some, else under any key, nested or not."""
    if not isinstance(grasps, dict):
        return _rows(grasps) or []
    for key in GRASP_2D_KEYS:
        found = _rows(grasps.get(key))
        if found:
            return found
    for value in grasps.values():
        found = _rows(value) if isinstance(value, list) else _ranked_2d(value) if isinstance(value, dict) else None
        if found:
            return found
    return []


def _grasps(grasps: Any) -> Grasps:
    fields = grasps if isinstance(grasps, dict) else {}
    six = fields.get("grasps_6d")
    return Grasps.model_construct(
        query=fields.get("query") if isinstance(fields.get("query"), str) else None,
        confidence=float(fields["confidence"]) if isinstance(fields.get("confidence"), _NUMBER) else None,
        source=fields.get("source") if isinstance(fields.get("source"), str) else None,
        ranked_2d=_ranked_2d(grasps),
        grasps_6d=[g for g in six if isinstance(g, dict)] if isinstance(six, list) else [],
    )


def _perception(body: Any) -> PerceptionRecord:
    return PerceptionRecord.model_construct(
        mask_id=_need(body, "mask_id", str),
        index=_need(body, "index", int),
        camera=_need(body, "camera", str),
        step=_need(body, "step", _OPTIONAL_INT, None),
        observation_id=_need(body, "observation_id", _OPTIONAL_STR, None),
        query=_need(body, "query", _OPTIONAL_STR, None),
        has_quality=_need(body, "has_quality", bool),
        grasps=_grasps(_need(body, "grasps", (dict, list))),
    )


def _sim_state(body: Any) -> SimStateRecord:
    data = _need(body, "data", str)
    base64.b64decode(data, validate=True)  # binascii.Error (a ValueError) when it is not base64
    return SimStateRecord.model_construct(
        sim_time=float(_need(body, "sim_time", _NUMBER)),
        step=_need(body, "step", _OPTIONAL_INT, None),
        spec=_need(body, "spec", str),
        size=0,
        dtype=_need(body, "dtype", str, "<f8"),
        data=data,
    )


def _schema(body: Any) -> ToolSchema:
    return ToolSchema.model_construct(
        tool=_need(body, "tool", str),
        direction=_need(body, "direction", str),
        schema_=_need(body, "schema", dict),
        annotations=None,
    )


PARSERS = {
    "/tool/schema": _schema,
    "/tool/call": _call,
    "/tool/result": _result,
    "/episode/observation": _observation,
    "/perception/grasps": _perception,
    "/sim/state": _sim_state,
}


def parse(topic: str, body: Any) -> Record | dict | None:
    """Today's record of a format-1 message (its JSON ``body``); the meta and joint states stay
    the dicts they were (None: not one); None for a topic the reader does not know.
    ``RecordError`` for a record that lacks a field the reader needs."""
    if topic in ("/episode/meta", "/robot/joints"):
        return body if isinstance(body, dict) else None
    parser = PARSERS.get(topic)
    return None if parser is None else parser(body)
