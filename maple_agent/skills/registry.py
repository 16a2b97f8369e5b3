"""The one registry of typed tools: a skill is a function, a pydantic input and output model,
a one-line description and three annotations.

Everything that offers tools — the Python API, plan files, the LLM planner, MCP and the
``tools/`` manifests — reads this registry, so a tool's schema is written once (derived
from its input model) and every caller meets the same validation:

1. raw arguments (a dict, or a JSON string as some LLM APIs send) are parsed;
2. they are validated with jsonschema against the derived schema *before* pydantic sees
   them (an LLM's call is untrusted, and the schema is what it was shown);
3. pydantic parses them (no NaN, no extra fields);
4. the skill runs; whatever it raises becomes a typed error result
   ``{"ok": false, "error": {"kind", "message", "hint"}}``: never a crash, never a
   silently substituted default.

The derived schemas carry no ``$ref``: definitions are inlined, because Foxglove and
some LLM APIs do not follow references.
"""

from __future__ import annotations

import json
import math
import re
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import jsonschema
import pydantic
from pydantic import BaseModel, ConfigDict

from maple_agent.errors import MapleAgentError, ToolInputError, UnknownTool

if TYPE_CHECKING:
    from maple_agent.control.motions import Motions
    from maple_agent.perception.detector import MapleDetector
    from maple_agent.perception.ensemble import EnsembleConfig
    from maple_agent.perception.proposals import MaskSource
    from maple_agent.skills.store import HandleStore
    from maple_agent.world.world import World

JSON_SCHEMA_DIALECT = "https://json-schema.org/draft/2020-12/schema"
MAX_MESSAGE_CHARS = 600  # an error message or hint is cut here, so it never echoes a long input whole
TOOL_NAME = re.compile(r"^[a-z][a-z0-9_]{0,63}$")
# Names a tool may not take: they are the Toolbox's own methods.
RESERVED_NAMES = frozenset({"call", "tools", "close", "log", "skill", "available", "add_grasp", "add_mask", "history",
                            "allow", "allows", "skills"})


class ToolInput(BaseModel):
    """Base of every tool's input: closed (no extra fields) and finite (no NaN or infinity)."""

    model_config = ConfigDict(extra="forbid", allow_inf_nan=False)


class ToolOutput(BaseModel):
    """Base of every tool's output; a NaN in an output is a bug and becomes an ``internal`` error."""

    model_config = ConfigDict(extra="forbid", allow_inf_nan=False)


@dataclass(frozen=True)
class Annotations:
    """What a tool may do, for gates and allowlists (MCP: readOnlyHint, destructiveHint)."""

    reads_only: bool = False  # senses or computes; nothing moves
    moves_robot: bool = False  # the arm or the hand moves
    changes_world: bool = False  # objects other than the robot may move

    def to_dict(self) -> dict[str, bool]:
        return {"reads_only": self.reads_only, "moves_robot": self.moves_robot, "changes_world": self.changes_world}


@dataclass
class SkillContext:
    """What a skill function gets besides its arguments: the episode's world, motions and store.

    ``detector`` is created on first use (loading weights costs time), ``log`` writes a
    line to the episode log. ``mask_source`` is the second mask source of ensembling and
    the zero-shot baseline (default: ``ProposalSource``), ``ensemble`` the swept setting.
    """

    world: World
    motions: Motions
    store: HandleStore
    detector_factory: Callable[[], MapleDetector]
    log: Callable[[str, str], None] = lambda level, message: None
    _detector: MapleDetector | None = field(default=None, repr=False)
    mask_source: MaskSource | None = None
    ensemble: EnsembleConfig | None = None

    def __post_init__(self) -> None:
        from maple_agent.perception.ensemble import EnsembleConfig
        from maple_agent.perception.proposals import ProposalSource

        self.mask_source = self.mask_source or ProposalSource()
        self.ensemble = self.ensemble or EnsembleConfig.load()

    @property
    def detector(self) -> MapleDetector:
        if self._detector is None:
            self._detector = self.detector_factory()
        return self._detector


# -- JSON Schema without $ref ------------------------------------------------------------
_SUBSCHEMA_KEYS = ("items", "additionalProperties", "not", "contains", "propertyNames", "if", "then", "else")
_SUBSCHEMA_LISTS = ("anyOf", "oneOf", "allOf", "prefixItems")
_SUBSCHEMA_MAPS = ("properties", "patternProperties", "$defs", "definitions", "dependentSchemas")


def inline_refs(schema: dict, strip_titles: bool = True) -> dict:
    """``schema`` with every local ``$ref`` replaced by its definition and ``$defs`` dropped.

    Recursive models cannot be inlined; they raise ``ValueError`` at registration, which
    is where a developer can still fix them.
    """
    definitions = {**schema.get("definitions", {}), **schema.get("$defs", {})}

    def resolve(node: Any, trail: tuple[str, ...]) -> Any:
        if not isinstance(node, dict):
            return node
        out: dict[str, Any] = {}
        if "$ref" in node:
            ref = node["$ref"]
            match = re.fullmatch(r"#/(?:\$defs|definitions)/(.+)", ref)
            if not match or match.group(1) not in definitions:
                raise ValueError(f"cannot inline the reference {ref!r}")
            name = match.group(1)
            if name in trail:
                raise ValueError(f"recursive schema {name!r} cannot be inlined")
            out.update(resolve(definitions[name], (*trail, name)))
        for key, value in node.items():
            if key in ("$ref", "$defs", "definitions"):
                continue
            if key == "title" and strip_titles:
                continue
            if key in _SUBSCHEMA_KEYS and isinstance(value, dict):
                out[key] = resolve(value, trail)
            elif key in _SUBSCHEMA_LISTS and isinstance(value, list):
                out[key] = [resolve(v, trail) for v in value]
            elif key in _SUBSCHEMA_MAPS and isinstance(value, dict):
                out[key] = {name: resolve(v, trail) for name, v in value.items()}
            else:
                out[key] = value
        return out

    return resolve(schema, ())


def contains_ref(node: Any) -> bool:
    if isinstance(node, dict):
        return "$ref" in node or any(contains_ref(v) for v in node.values())
    if isinstance(node, list):
        return any(contains_ref(v) for v in node)
    return False


def model_schema(model: type[BaseModel], mode: str = "validation") -> dict:
    """The model's JSON Schema (2020-12), ``$ref``-free, with its docstring as description."""
    schema = inline_refs(model.model_json_schema(mode=mode))
    return {"$schema": JSON_SCHEMA_DIALECT, **schema}


ERROR_RESULT_SCHEMA: dict = {
    "type": "object",
    "properties": {
        "ok": {"const": False},
        "error": {
            "type": "object",
            "properties": {
                "kind": {"type": "string",
                         "description": "machine-readable error kind, e.g. invalid_input, grasp_failed"},
                "message": {"type": "string"},
                "hint": {"type": "string", "description": "what to try instead"},
                "details": {"type": "object",
                            "description": "what the failure found, e.g. the objects seen when not_found"},
            },
            "required": ["kind", "message", "hint"],
            "additionalProperties": False,
        },
    },
    "required": ["ok", "error"],
    "additionalProperties": False,
}


# -- errors to results ----------------------------------------------------------------------
def _path(parts: Iterable[Any]) -> str:
    text = ""
    for part in parts:
        text += f"[{part}]" if isinstance(part, int) else (f".{part}" if text else str(part))
    return text


def _at(trail: tuple[Any, ...]) -> str:
    return f" (at {clip(_path(trail), 120)!r})" if trail else ""


def jsonschema_error(error: jsonschema.ValidationError) -> ToolInputError:
    where = _path(error.absolute_path)
    field = f"field {where!r}: " if where else ""
    return ToolInputError(f"{field}{error.message}")


def pydantic_error(error: pydantic.ValidationError, what: str = "field") -> ToolInputError:
    problems = []
    for item in error.errors()[:3]:
        where = _path(item.get("loc", ()))
        message = str(item.get("msg", "")).removeprefix("Value error, ")
        problems.append(f"{what} {where!r}: {message}" if where else message)
    more = f" (and {error.error_count() - 3} more)" if error.error_count() > 3 else ""
    return ToolInputError("; ".join(problems) + more)


def clip(text: str, limit: int = MAX_MESSAGE_CHARS) -> str:
    """``text`` cut to ``limit`` characters, saying how long it was: errors never echo a huge input."""
    return text if len(text) <= limit else f"{text[:limit]}… ({len(text)} characters)"


def error_result(error: BaseException) -> dict:
    """The typed error result for anything a tool raised."""
    if isinstance(error, MapleAgentError):
        found = error.to_dict()
        return {"ok": False, "error": {**found, "message": clip(found["message"]), "hint": clip(found["hint"])}}
    return {
        "ok": False,
        "error": {
            "kind": "internal",
            "message": clip(f"{type(error).__name__}: {error}"),
            "hint": "This is a bug in maple-agent, not in your call; please report it with the episode log.",
        },
    }


# -- bounds on untrusted values --------------------------------------------------------------
MAX_INT_DIGITS = 100  # Python refuses to even print an int past 4300 digits; no field needs more than 20
JSON_SCALARS = (str, int, float, bool, type(None))


@dataclass(frozen=True)
class Bounds:
    """How big an untrusted JSON-like value may be: past these it is refused (``ToolInputError``)
    before anything that recurses (jsonschema, pydantic, ``repr``, the log) walks it."""

    depth: int
    nodes: int  # values counted as if every shared reference (a YAML alias) were a copy
    chars: int  # text in strings and keys, all together

    def check(self, value: Any, what: str = "arguments") -> None:
        """Refuse ``value`` when it is too deep, too big or not made of JSON types; no recursion."""
        stack: list[tuple[Any, tuple[Any, ...]]] = [(value, ())]
        nodes = chars = 0
        while stack:
            node, trail = stack.pop()
            if len(trail) > self.depth:
                raise ToolInputError(f"{what} nest deeper than {self.depth} levels{_at(trail)}")
            if isinstance(node, (dict, list, tuple)):
                nodes += len(node)
                if nodes > self.nodes:
                    raise ToolInputError(f"{what} hold more than {self.nodes} values (an alias counts once per use)")
                if isinstance(node, dict):
                    bad_key = next((k for k in node if not isinstance(k, str)), None)
                    if bad_key is not None:
                        raise ToolInputError(f"{what} hold a {type(bad_key).__name__} key{_at(trail)}; keys must be "
                                             "strings")
                    chars += sum(map(len, node))
                    stack.extend((item, (*trail, key)) for key, item in node.items())
                else:
                    stack.extend((item, (*trail, i)) for i, item in enumerate(node))
            elif isinstance(node, str):
                chars += len(node)
            elif isinstance(node, int) and not isinstance(node, bool) and node.bit_length() > MAX_INT_DIGITS * 3.33:
                raise ToolInputError(f"{what} hold an integer of more than {MAX_INT_DIGITS} digits{_at(trail)}")
            elif not isinstance(node, JSON_SCALARS):
                raise ToolInputError(f"{what} hold a {type(node).__name__}{_at(trail)}, which is not a JSON value")
            if chars > self.chars:
                raise ToolInputError(f"{what} hold more than {self.chars} characters of text")


# A real call is well under a kilobyte and the deepest tool schema nests two levels.
ARGUMENT_BOUNDS = Bounds(depth=16, nodes=10_000, chars=100_000)


def _json_int(text: str) -> int:
    digits = len(text.lstrip("-"))
    if digits > MAX_INT_DIGITS:
        raise ToolInputError(f"arguments hold an integer of {digits} digits; at most {MAX_INT_DIGITS} are accepted")
    return int(text)


def loads_bounded(text: str | bytes | bytearray) -> Any:
    """``json.loads`` that refuses, as ``ToolInputError``, text too long, nested too deep or
    holding an integer too long to convert (where ``json.loads`` raises RecursionError or ValueError)."""
    if len(text) > ARGUMENT_BOUNDS.chars:
        raise ToolInputError(f"arguments are {len(text)} characters of JSON; at most {ARGUMENT_BOUNDS.chars} are "
                             "accepted")
    try:
        return json.loads(text, parse_int=_json_int)
    except RecursionError:
        raise ToolInputError(f"arguments nest deeper than {ARGUMENT_BOUNDS.depth} levels") from None
    except (json.JSONDecodeError, UnicodeDecodeError) as error:
        raise ToolInputError(f"arguments are not valid JSON: {error}") from None


def parse_raw_args(raw: Any) -> dict:
    """Arguments as a dict: ``None`` is ``{}``, a JSON string is parsed (twice when it was
    encoded twice, as some LLMs send it), anything else must be an object within the bounds."""
    if raw is None:
        return {}
    for _ in range(2):
        if not isinstance(raw, (str, bytes, bytearray)):
            break
        raw = loads_bounded(raw)
    ARGUMENT_BOUNDS.check(raw)
    if not isinstance(raw, dict):
        raise ToolInputError(f"arguments must be a JSON object, got {type(raw).__name__}")
    return raw


def _accepts_string(schema: dict) -> bool:
    """Whether a value of ``schema`` may be a string (an untyped schema accepts anything)."""
    kinds = schema.get("type")
    if kinds is None and not any(k in schema for k in ("enum", "const", "anyOf", "oneOf")):
        return True
    if kinds == "string" or (isinstance(kinds, list) and "string" in kinds):
        return True
    if any(isinstance(v, str) for v in [*schema.get("enum", []), schema.get("const")]):
        return True
    return any(_accepts_string(s) for s in [*schema.get("anyOf", []), *schema.get("oneOf", [])])


def decode_json_fields(args: dict, schema: dict) -> dict:
    """``args`` with fields an LLM sent as JSON text (``"position": "[0.4, 0.2, 0]"``) decoded,
    where the field's schema takes no string; any other value is left for validation to judge."""
    properties = schema.get("properties", {})
    decoded = dict(args)
    for key, value in args.items():
        if isinstance(value, str) and key in properties and not _accepts_string(properties[key]):
            try:
                decoded[key] = loads_bounded(value)
            except ToolInputError:
                pass
    return decoded


def _non_finite(node: Any, trail: tuple[Any, ...] = ()) -> tuple[Any, ...] | None:
    if isinstance(node, float) and not math.isfinite(node):
        return trail
    if isinstance(node, dict):
        for key, value in node.items():
            found = _non_finite(value, (*trail, key))
            if found is not None:
                return found
    if isinstance(node, list):
        for index, value in enumerate(node):
            found = _non_finite(value, (*trail, index))
            if found is not None:
                return found
    return None


# -- skills -------------------------------------------------------------------------------
@dataclass
class Skill:
    """One tool: its function, models, description and annotations, and its derived schemas."""

    name: str
    description: str
    func: Callable[[SkillContext, Any], BaseModel]
    input_model: type[ToolInput]
    output_model: type[ToolOutput]
    annotations: Annotations
    available: bool = True

    def __post_init__(self) -> None:
        self.input_schema = model_schema(self.input_model, "validation")
        self.input_schema["description"] = self.description
        self.output_schema = model_schema(self.output_model, "serialization")
        if "ok" in self.output_schema.get("properties", {}) or "error" in self.output_schema.get("properties", {}):
            raise ValueError(f"{self.name}: output fields 'ok' and 'error' are reserved for the result envelope")
        self.result_schema = {
            "$schema": JSON_SCHEMA_DIALECT,
            "description": f"result of {self.name}: its output with ok=true, or a typed error",
            "anyOf": [self._ok_schema(), ERROR_RESULT_SCHEMA],
        }
        self.validator = jsonschema.Draft202012Validator(self.input_schema)

    def _ok_schema(self) -> dict:
        out = {k: v for k, v in self.output_schema.items() if k != "$schema"}
        out["properties"] = {"ok": {"const": True}, **out.get("properties", {})}
        out["required"] = ["ok", *out.get("required", [])]
        return out

    @property
    def examples(self) -> list[dict]:
        return list(self.input_schema.get("examples", []))

    def parse(self, raw: Any) -> ToolInput:
        """Raw arguments to the input model, or ``ToolInputError`` naming the offending field."""
        args = decode_json_fields(parse_raw_args(raw), self.input_schema)
        ARGUMENT_BOUNDS.check(args)  # a field decoded from JSON text is bounded like the rest
        error = jsonschema.exceptions.best_match(self.validator.iter_errors(args))
        if error is not None:
            raise jsonschema_error(error)
        bad = _non_finite(args)  # JSON Schema counts NaN as a number and lets it through
        if bad is not None:
            raise ToolInputError(f"field {_path(bad)!r}: must be a finite number, got {_lookup(args, bad)!r}")
        try:
            return self.input_model.model_validate(args)
        except pydantic.ValidationError as error:
            raise pydantic_error(error) from None

    def run(self, context: SkillContext, raw: Any) -> dict:
        """Validate, call, and wrap: always a JSON-able result dict, never an exception."""
        try:
            args = self.parse(raw)
        except MapleAgentError as error:
            return error_result(error)
        except Exception as error:  # a validator bug must not crash the caller
            return error_result(error)
        try:
            output = self.func(context, args)
            if not isinstance(output, self.output_model):
                raise TypeError(f"{self.name} returned {type(output).__name__}, not {self.output_model.__name__}")
            payload = output.model_dump(mode="json")
            json.dumps(payload, allow_nan=False)  # what leaves here is strict JSON
        except MapleAgentError as error:
            return error_result(error)
        except Exception as error:
            return error_result(error)
        return {"ok": True, **payload}

    def to_manifest(self) -> dict:
        """The tool as one JSON document (the files in ``tools/``)."""
        return {
            "name": self.name,
            "description": self.description,
            "available": self.available,
            "annotations": self.annotations.to_dict(),
            "input_schema": self.input_schema,
            "output_schema": self.output_schema,
        }


def _lookup(node: Any, trail: tuple[Any, ...]) -> Any:
    for part in trail:
        node = node[part]
    return node


class Registry:
    """Skills by name, in registration order."""

    def __init__(self) -> None:
        self._skills: dict[str, Skill] = {}

    def add(self, skill: Skill) -> Skill:
        if not TOOL_NAME.match(skill.name) or skill.name in RESERVED_NAMES:
            raise ValueError(f"invalid tool name {skill.name!r}")
        if skill.name in self._skills and self._skills[skill.name].func is not skill.func:
            raise ValueError(f"tool {skill.name!r} is registered twice")
        if contains_ref(skill.input_schema) or contains_ref(skill.output_schema):
            raise ValueError(f"tool {skill.name!r}: schema still holds a $ref")
        if not skill.description or "\n" in skill.description:
            raise ValueError(f"tool {skill.name!r} needs a one-line description")
        self._skills[skill.name] = skill
        return skill

    def get(self, name: str) -> Skill:
        if not isinstance(name, str):
            raise UnknownTool(f"a tool name is a string, got {type(name).__name__}; tools: {', '.join(self._skills)}")
        if name not in self._skills:
            raise UnknownTool(f"no tool named {clip(repr(name), 80)}; tools: {', '.join(self._skills)}")
        return self._skills[name]

    def __contains__(self, name: object) -> bool:
        return name in self._skills

    def __iter__(self):
        return iter(self._skills.values())

    def __len__(self) -> int:
        return len(self._skills)

    def names(self) -> list[str]:
        return list(self._skills)


REGISTRY = Registry()


def skill(
    input_model: type[ToolInput],
    output_model: type[ToolOutput],
    description: str,
    *,
    name: str | None = None,
    reads_only: bool = False,
    moves_robot: bool = False,
    changes_world: bool = False,
    available: bool = True,
    registry: Registry = REGISTRY,
) -> Callable[[Callable], Callable]:
    """Register ``func(context, args) -> output`` as a tool.

    >>> @skill(LiftInput, LiftOutput, "Raise the hand straight up.", moves_robot=True, changes_world=True)
    ... def lift(ctx, args): ...
    """
    if reads_only and (moves_robot or changes_world):
        raise ValueError("a tool that reads only cannot move the robot or change the world")

    def register(func: Callable) -> Callable:
        registry.add(
            Skill(
                name=name or func.__name__,
                description=description,
                func=func,
                input_model=input_model,
                output_model=output_model,
                annotations=Annotations(reads_only, moves_robot, changes_world),
                available=available,
            )
        )
        return func

    return register
