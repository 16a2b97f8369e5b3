"""Plan files: a pick (or a whole tidy-up) as data, checked whole before the robot moves.

A plan lists steps. A step is one of

- ``tool``: call a tool with ``args``; ``save_as`` names its result for later steps; an
  optional ``retry`` policy makes it a retried block of one step, and ``fallback`` lists
  other tools tried in order when it fails with a kind in ``fallback_on`` (a detection
  that finds no grasp → mask ensembling → the zero-shot grasp).
- ``do``: a block of steps run as one unit, with a ``retry`` policy (the closed loop:
  execute → lift → verify, retried with the next-ranked grasp, then a fresh observation,
  then mask ensembling, up to ``max_attempts``).
- ``repeat: N`` / ``for_each: [items] | "${ref}"``: run ``steps`` N times or once per item
  (``${loop.index}``, ``${loop.item}``), ending early at a ``stop_if`` step or when a step
  fails with a kind in ``stop_on`` ("nothing red is left").
- ``stop_if: {value: "${target.confidence}", lt: 0.5}``: end the innermost loop.

Arguments may refer to earlier results: ``"${detect.grasps[0].grasp_id}"`` (a whole string
that is one reference takes the referred value with its type; references inside a longer
string are interpolated; ``$${`` writes a literal ``${``). ``vars`` are the plan's own
values (``${vars.query}``), overridable from the command line.

Plans are data: YAML is read safely, references are paths (names, fields,
integer indices), never expressions; nothing is evaluated or executed. A plan is also
bounded (bytes, nesting, aliases, values once aliases are expanded, a key given twice,
and the most tool calls its loops and retries can make), so a hostile file is refused
with a ``PlanError`` before a world is built, never a hang or a traceback.
"""

from __future__ import annotations

import copy
import math
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Annotated, Any, Literal, Union

import jsonschema
import pydantic
import yaml
from pydantic import BaseModel, ConfigDict, Discriminator, Field, Tag, model_validator

from maple_agent.errors import MapleAgentError, PlanError, PlanReferenceError, ToolInputError
from maple_agent.skills.registry import JSON_SCHEMA_DIALECT, REGISTRY, Bounds, Registry, clip

NAME_PATTERN = r"^[A-Za-z_][A-Za-z0-9_]{0,63}$"
RESERVED_NAMES = frozenset({"vars", "loop"})
REFERENCE = re.compile(r"(?<!\$)\$\{([^{}]*)\}")
PATH = re.compile(r"^([A-Za-z_][A-Za-z0-9_]*)((?:\.[A-Za-z_][A-Za-z0-9_]*|\[-?[0-9]{1,9}\])*)$")
PART = re.compile(r"\.([A-Za-z_][A-Za-z0-9_]*)|\[(-?[0-9]{1,9})\]")
RUNGS = ("next_grasp", "reobserve", "ensemble")
# Failures worth another attempt: the world or the grasp was the problem, not the call.
DEFAULT_RETRY_ON = ("grasp_failed", "collision", "timeout", "unreachable", "outside_workspace", "no_grasp", "not_found")
# Failures another tool may get past at the same step: the detection found nothing usable.
DEFAULT_FALLBACK_ON = ("no_grasp", "not_found")
STEP_KINDS = ("tool", "do", "repeat", "for_each", "stop_if")

# Bounds of a plan, checked before any model or world is built: a plan is a page of steps, not a program.
MAX_PLAN_BYTES = 256 * 1024
MAX_YAML_ALIASES = 100
PLAN_BOUNDS = Bounds(depth=64, nodes=100_000, chars=1_000_000)  # after aliases are expanded
MAX_PLAN_CALLS = 2000  # tool calls a plan may make at most: steps × loop iterations × retry attempts
MAX_LOOP_ITEMS = 100  # items of a for_each (as many as repeat's most); one over a reference is counted so

Name = Annotated[str, Field(pattern=NAME_PATTERN, description="a name for later references")]
ErrorKind = Annotated[str, Field(pattern=r"^[a-z][a-z_]{0,40}$")]


class _Closed(BaseModel):
    model_config = ConfigDict(extra="forbid", allow_inf_nan=False, populate_by_name=True)


class SceneDefaults(_Closed):
    """The scene a plan is meant for; ``maple-agent run --seed`` overrides the seed."""

    split: Literal["seen", "val-unseen", "unseen", "novel", "all"] = "seen"
    seed: int = Field(default=0, ge=0, le=2**31 - 1)
    n_objects: int = Field(default=1, ge=1, le=12)


class RetryPolicy(_Closed):
    """How a failed attempt is retried: which failures, how often, and what changes each time.

    After a failure the runner recovers (``recover`` tools, e.g. open the hand and go home),
    then takes the next rung of the ``ladder`` (wrapping around): ``next_grasp`` tries the
    next-ranked candidate of ``grasps_from``, ``reobserve`` takes a fresh observation and
    detects again, ``ensemble`` pools mask ensembling's mask. A rung that cannot apply now
    is skipped with a log line (``ensemble`` when the toolbox lacks it or the detection has no query).
    """

    max_attempts: int = Field(default=3, ge=1, le=20)
    ladder: list[Literal["next_grasp", "reobserve", "ensemble"]] = Field(default=list(RUNGS), max_length=10)
    on: list[ErrorKind] = Field(default=list(DEFAULT_RETRY_ON), description="error kinds that trigger a retry")
    recover: list[Literal["open_gripper", "move_home"]] = Field(default=["open_gripper", "move_home"])
    grasps_from: Name | None = Field(default=None,
                                     description="saved detect_grasp result whose candidates the ladder walks; "
                                                              "omitted: the one the block's references use")


class Condition(_Closed):
    """``value`` compared with exactly one of lt, le, gt, ge, eq, ne."""

    value: Any
    lt: Any = None
    le: Any = None
    gt: Any = None
    ge: Any = None
    eq: Any = None
    ne: Any = None

    @model_validator(mode="after")
    def _one_comparison(self) -> Condition:
        given = [op for op in ("lt", "le", "gt", "ge", "eq", "ne") if op in self.model_fields_set]
        if len(given) != 1:
            raise ValueError(f"a condition needs exactly one of lt, le, gt, ge, eq, ne (got {given or 'none'})")
        return self

    @property
    def op(self) -> str:
        return next(op for op in ("lt", "le", "gt", "ge", "eq", "ne") if op in self.model_fields_set)


class Fallback(_Closed):
    """Another tool for the same step, tried when the step's own tool fails."""

    tool: str = Field(description="a tool name (see tools/)")
    args: dict[str, Any] = Field(default_factory=dict)


class ToolStep(_Closed):
    tool: str = Field(description="a tool name (see tools/)")
    args: dict[str, Any] = Field(default_factory=dict)
    save_as: Name | None = None
    retry: RetryPolicy | None = None
    fallback: list[Fallback] = Field(default_factory=list, max_length=5,
                                     description="tools tried in order when this one fails "
                                     "with a kind in fallback_on; the first that succeeds is saved as save_as")
    fallback_on: list[ErrorKind] = Field(default=list(DEFAULT_FALLBACK_ON),
                                         description="error kinds that start the fallbacks")
    note: str | None = None


class DoStep(_Closed):
    do: list[Step] = Field(min_length=1)
    retry: RetryPolicy | None = None
    note: str | None = None


class RepeatStep(_Closed):
    repeat: int = Field(ge=1, le=100, description="most iterations")
    steps: list[Step] = Field(min_length=1)
    stop_on: list[ErrorKind] = Field(default_factory=list, description="error kinds that end the loop cleanly")
    note: str | None = None


class ForEachStep(_Closed):
    for_each: list[Any] | str = Field(description=f"a list of at most {MAX_LOOP_ITEMS} items, or a reference to one")
    steps: list[Step] = Field(min_length=1)
    stop_on: list[ErrorKind] = Field(default_factory=list, description="error kinds that end the loop cleanly")
    note: str | None = None


class StopIfStep(_Closed):
    stop_if: Condition
    note: str | None = None


def _step_kind(value: Any) -> str | None:
    keys = value.keys() if isinstance(value, dict) else {k for k in STEP_KINDS if hasattr(value, k)}
    found = [k for k in STEP_KINDS if k in keys]
    return found[0] if len(found) == 1 else None


Step = Annotated[
    Union[
        Annotated[ToolStep, Tag("tool")],
        Annotated[DoStep, Tag("do")],
        Annotated[RepeatStep, Tag("repeat")],
        Annotated[ForEachStep, Tag("for_each")],
        Annotated[StopIfStep, Tag("stop_if")],
    ],
    Discriminator(
        _step_kind,
        custom_error_type="step_kind",
        custom_error_message="a step needs exactly one of the keys: tool, do, repeat, for_each, stop_if",
    ),
]


class Plan(_Closed):
    """A plan file: a scene to run in, values, and steps."""

    model_config = _Closed.model_config | {"title": "maple-agent plan"}
    name: str = Field(min_length=1, max_length=100)
    description: str = ""
    scene: SceneDefaults = Field(default_factory=SceneDefaults)
    vars: dict[str, Any] = Field(default_factory=dict, description="values the steps refer to as ${vars.name}")
    steps: list[Step] = Field(min_length=1)

    @model_validator(mode="after")
    def _var_names(self) -> Plan:
        for name in self.vars:
            if not re.match(NAME_PATTERN, name):
                raise ValueError(f"var name {name!r} must match {NAME_PATTERN}")
        return self


for _model in (DoStep, RepeatStep, ForEachStep, Plan):
    _model.model_rebuild()


def plan_json_schema() -> dict:
    """The plan file's JSON Schema (recursive, so it keeps its ``$defs``)."""
    return {"$schema": JSON_SCHEMA_DIALECT, **Plan.model_json_schema()}


# -- loading ---------------------------------------------------------------------------------
def _loc(parts) -> str:
    text = ""
    for part in parts:
        if isinstance(part, int):
            text += f"[{part}]"
        elif part in ("tool", "do", "repeat", "for_each", "stop_if") and text.endswith("]"):
            continue  # the union's tag, not a field the user wrote
        else:
            text += f".{part}" if text else str(part)
    return text


def read_yaml(data: bytes | str, origin: str = "plan") -> Any:
    """A YAML document read within the plan's bounds; anything past them is a ``PlanError``.

    The text is scanned as events first (PyYAML's parser keeps no recursion, its composer
    does), so size, depth, aliases and repeated keys are refused before a node is built.
    """
    try:
        return _load_bounded(data, origin)
    except yaml.YAMLError as error:
        raise PlanError(f"{origin} is not valid YAML: {clip(str(error))}") from None


def read_var(text: str, origin: str = "--var") -> Any:
    """A plan var given on the command line, read as YAML within the plan's bounds; text that is
    not YAML stays text (``[oops``), anything past the bounds is a ``PlanError``."""
    try:
        return _load_bounded(text, origin)
    except yaml.YAMLError as error:
        if "nesting depth" in str(getattr(error, "problem", "")):  # libyaml's own limit, met before the scan's
            raise PlanError(f"{origin}: nested deeper than {PLAN_BOUNDS.depth} levels") from None
        return text


def _load_bounded(data: bytes | str, origin: str) -> Any:
    if len(data) > MAX_PLAN_BYTES:
        raise PlanError(f"{origin} is {len(data)} bytes; a plan may have at most {MAX_PLAN_BYTES}")
    text = _decode(data, origin) if isinstance(data, bytes) else data
    loader = getattr(yaml, "CSafeLoader", yaml.SafeLoader)
    try:
        _scan(yaml.parse(text, Loader=loader), origin)
        document = yaml.load(text, Loader=loader)
    except ValueError as error:  # an integer past Python's 4300 digits, in a spot the scan did not judge
        raise PlanError(f"{origin}: {clip(str(error))}") from None
    bounded(document, origin)
    return document


def _decode(data: bytes, origin: str) -> str:
    if data.startswith((b"\xff\xfe", b"\xfe\xff")) or (len(data) > 1 and b"\x00" in data[:2]):
        raise PlanError(f"{origin} is UTF-16 (or UTF-32) text", hint="Save the plan file as UTF-8 and run it again.")
    try:
        return data.decode("utf-8-sig")
    except UnicodeDecodeError as error:
        raise PlanError(f"{origin} is not UTF-8: byte {data[error.start]:#04x} at offset {error.start}",
                        hint="Save the plan file as UTF-8 and run it again.") from None


@dataclass
class _OpenMapping:
    keys: set[str] = field(default_factory=set)
    expects_key: bool = True


def _scan(events: Any, origin: str) -> None:
    """Refuse deep nesting, many aliases, a key given twice in one mapping and over-long integers."""
    open_nodes: list[_OpenMapping | None] = []  # one per open collection; None for a list
    aliases = 0
    for event in events:
        line = f"{origin}, line {event.start_mark.line + 1}" if event.start_mark else origin
        if isinstance(event, yaml.AliasEvent):
            aliases += 1
            if aliases > MAX_YAML_ALIASES:
                raise PlanError(f"{line}: more than {MAX_YAML_ALIASES} YAML aliases (*name)",
                                hint="Write the values out.")
        if (isinstance(event, yaml.ScalarEvent) and not event.style and len(event.value) > 100
                and event.value.lstrip("+-").isdigit()):
            raise PlanError(f"{line}: a number of {len(event.value)} digits; no field of a plan takes more than 10")
        mapping = open_nodes[-1] if open_nodes else None
        if mapping is not None and isinstance(event, (yaml.ScalarEvent, yaml.AliasEvent, yaml.CollectionStartEvent)):
            if mapping.expects_key and isinstance(event, yaml.ScalarEvent):
                if event.value in mapping.keys:
                    raise PlanError(f"{line}: the key {clip(event.value, 40)!r} is given twice in one mapping",
                                    hint="A step takes one tool (or do, repeat, for_each, stop_if); split it into two "
                                         "steps.")
                mapping.keys.add(event.value)
            mapping.expects_key = not mapping.expects_key
        if isinstance(event, yaml.CollectionStartEvent):
            open_nodes.append(_OpenMapping() if isinstance(event, yaml.MappingStartEvent) else None)
            if len(open_nodes) > PLAN_BOUNDS.depth:
                raise PlanError(f"{line}: nested deeper than {PLAN_BOUNDS.depth} levels")
        elif isinstance(event, yaml.CollectionEndEvent):
            open_nodes.pop()


def bounded(document: Any, origin: str = "plan") -> Any:
    """``document`` if it is within ``PLAN_BOUNDS`` (aliases counted as copies), else a ``PlanError``."""
    try:
        PLAN_BOUNDS.check(document, "the plan's values")
    except ToolInputError as error:
        raise PlanError(f"{origin}: {error.message}") from None
    return document


def load_plan(source: str | Path | dict | Plan) -> Plan:
    """A plan from a YAML/JSON file, a dict, or a Plan; a malformed one is a ``PlanError``."""
    if isinstance(source, Plan):
        return source
    origin = "plan"
    if isinstance(source, (str, Path)):
        path = Path(source)
        if not path.is_file():
            raise PlanError(f"no plan file at {path}",
                            hint="give the path of a .yaml plan, e.g. plans/pick_and_lift.yaml")
        origin = str(path)
        if path.stat().st_size > MAX_PLAN_BYTES:
            raise PlanError(f"{origin} is {path.stat().st_size} bytes; a plan may have at most {MAX_PLAN_BYTES}")
        source = read_yaml(path.read_bytes(), origin)
    else:
        bounded(source, origin)  # a dict from Python or JSON: the same bounds as a file
    if not isinstance(source, dict):
        raise PlanError(f"{origin}: a plan must be a mapping with name and steps, got {type(source).__name__}")
    try:
        return Plan.model_validate(source)
    except pydantic.ValidationError as error:
        problems = [f"{_loc(e['loc']) or 'plan'}: {e['msg']}" for e in error.errors()[:5]]
        raise PlanError(clip(f"{origin}: " + "; ".join(problems), 2000)) from None


def with_vars(plan: Plan, overrides: dict[str, Any] | None) -> Plan:
    """The plan with some of its ``vars`` replaced; an unknown name is a ``PlanError``."""
    if not overrides:
        return plan
    unknown = sorted(set(overrides) - set(plan.vars))
    if unknown:
        raise PlanError(f"plan {plan.name!r} has no var {', '.join(unknown)}; it has {', '.join(plan.vars) or 'none'}")
    bounded({**plan.vars, **overrides}, "vars")
    return plan.model_copy(update={"vars": {**plan.vars, **overrides}})


def with_scene(plan: Plan, **changes: Any) -> Plan:
    changes = {k: v for k, v in changes.items() if v is not None}
    if not changes:
        return plan
    return plan.model_copy(update={"scene": SceneDefaults.model_validate({**plan.scene.model_dump(), **changes})})


# -- references ------------------------------------------------------------------------------
def parse_path(text: str) -> tuple[str, list[str | int]]:
    """``detect.grasps[0].grasp_id`` → ("detect", ["grasps", 0, "grasp_id"]); anything else is refused."""
    match = PATH.match(text.strip())
    if not match:
        raise PlanReferenceError(
            f"${{{clip(text, 80)}}} is not a reference; write ${{name.field[0].sub}} "
            "(names, fields and integer indices of at most 9 digits only)"
        )
    parts: list[str | int] = [g1 if g1 else int(g2) for g1, g2 in PART.findall(match.group(2))]
    return match.group(1), parts


def references(value: Any) -> list[str]:
    """Every reference path inside ``value`` (strings, lists and dicts, recursively)."""
    if isinstance(value, str):
        return REFERENCE.findall(value)
    if isinstance(value, dict):
        return [r for v in value.values() for r in references(v)]
    if isinstance(value, list):
        return [r for v in value for r in references(v)]
    return []


def lookup(scope: dict[str, Any], text: str) -> Any:
    name, parts = parse_path(text)
    if name not in scope:
        raise PlanReferenceError(f"${{{text}}}: nothing was saved as {name!r} (saved: "
                                 f"{', '.join(sorted(scope)) or 'none'})")
    node, where = scope[name], name
    for part in parts:
        if isinstance(part, int):
            if not isinstance(node, list):
                raise PlanReferenceError(f"${{{text}}}: {where} is not a list")
            if not -len(node) <= part < len(node):
                raise PlanReferenceError(f"${{{text}}}: {where} has {len(node)} items, no [{part}]")
            node = node[part]
            where += f"[{part}]"
        else:
            if not isinstance(node, dict) or part not in node:
                keys = ", ".join(node) if isinstance(node, dict) else type(node).__name__
                raise PlanReferenceError(f"${{{text}}}: {where} has no field {part!r} ({keys})")
            node = node[part]
            where += f".{part}"
    return copy.deepcopy(node)


def resolve(value: Any, scope: dict[str, Any]) -> Any:
    """``value`` with its references replaced from ``scope`` (saved results, vars, loop)."""
    if isinstance(value, dict):
        return {k: resolve(v, scope) for k, v in value.items()}
    if isinstance(value, list):
        return [resolve(v, scope) for v in value]
    if not isinstance(value, str):
        return value
    whole = REFERENCE.fullmatch(value)
    if whole:
        return lookup(scope, whole.group(1))

    def substitute(match: re.Match) -> str:
        found = lookup(scope, match.group(1))
        if isinstance(found, (dict, list)):
            raise PlanReferenceError(f"${{{match.group(1)}}} is a {type(found).__name__} and cannot be part of a "
                                     "string")
        return str(found)

    return REFERENCE.sub(substitute, value).replace("$${", "${")


def resolve_vars(value: Any, plan_vars: dict[str, Any]) -> Any:
    """``value`` with only its ``${vars...}`` references filled in (known before the plan runs)."""
    if isinstance(value, dict):
        return {k: resolve_vars(v, plan_vars) for k, v in value.items()}
    if isinstance(value, list):
        return [resolve_vars(v, plan_vars) for v in value]
    if not isinstance(value, str) or not REFERENCE.search(value):
        return value
    texts = REFERENCE.findall(value)
    if not all(t.strip().startswith("vars.") or t.strip() == "vars" for t in texts):
        return value
    try:
        return resolve(value, {"vars": plan_vars})
    except MapleAgentError:
        return value  # reported by the reference check


def evaluate(condition: Condition, scope: dict[str, Any]) -> bool:
    left = resolve(condition.value, scope)
    right = resolve(getattr(condition, condition.op), scope)
    op = condition.op
    if op in ("eq", "ne"):
        return (left == right) if op == "eq" else (left != right)
    numbers = all(isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x) for x in (left, right))
    if not numbers:
        raise PlanReferenceError(f"stop_if: cannot compare {left!r} {op} {right!r}; lt/le/gt/ge need numbers")
    return {"lt": left < right, "le": left <= right, "gt": left > right, "ge": left >= right}[op]


# -- the whole-plan check ------------------------------------------------------------------------
def _walk_schema(schema: dict, parts: list[str | int]) -> str | None:
    """Why ``parts`` cannot exist in a value of ``schema`` (None: it can)."""
    node = schema
    for part in parts:
        options = [node, *node.get("anyOf", []), *node.get("oneOf", [])]
        nxt = None
        for option in options:
            if isinstance(part, int) and (option.get("type") == "array" or "items" in option):
                nxt = option.get("items", {})
                break
            if isinstance(part, str) and part in option.get("properties", {}):
                nxt = option["properties"][part]
                break
        if nxt is None:
            return f"no {'item' if isinstance(part, int) else 'field ' + repr(part)} there"
        node = nxt
    return None


class _Checker:
    def __init__(self, plan: Plan, registry: Registry, given: set[str]) -> None:
        self.plan, self.registry = plan, registry
        self.problems: list[str] = []
        self.known: dict[str, str | None] = {name: None for name in given}  # name → tool that saved it

    def ref(self, where: str, text: str, loops: int) -> None:
        try:
            name, parts = parse_path(text)
        except MapleAgentError as error:
            self.problems.append(f"{where}: {error.message}")
            return
        if name == "vars":
            try:
                lookup({"vars": self.plan.vars}, text)
            except MapleAgentError as error:
                self.problems.append(f"{where}: {error.message}")
        elif name == "loop":
            if not loops:
                self.problems.append(f"{where}: ${{{text}}} outside a repeat/for_each loop")
            elif parts[:1] not in (["index"], ["item"]):
                self.problems.append(f"{where}: ${{{text}}}: loop has only index and item")
        elif name not in self.known:
            saved = ", ".join(sorted(self.known)) or "nothing yet"
            self.problems.append(f"{where}: ${{{text}}} refers to {name!r}, which no earlier step saves (saved so far: "
                                 f"{saved})")
        elif self.known[name] is not None:
            schema = self.registry.get(self.known[name]).result_schema["anyOf"][0]
            why = _walk_schema(schema, parts)
            if why:
                self.problems.append(f"{where}: ${{{text}}}: the result of {self.known[name]} has {why}")

    def refs(self, where: str, value: Any, loops: int) -> None:
        for text in references(value):
            self.ref(where, text, loops)

    def steps(self, steps: list, where: str, loops: int) -> None:
        for index, step in enumerate(steps):
            self.step(step, f"{where}[{index}]", loops)

    def step(self, step: Any, where: str, loops: int) -> None:
        if isinstance(step, ToolStep):
            self.tool_step(step, where, loops)
            if step.retry is not None:
                self.policy(step.retry, [step], where)
        elif isinstance(step, DoStep):
            self.steps(step.do, f"{where}.do", loops)
            if step.retry is not None:
                self.policy(step.retry, step.do, where)
        elif isinstance(step, (RepeatStep, ForEachStep)):
            if isinstance(step, ForEachStep):
                if isinstance(step.for_each, str) and not REFERENCE.fullmatch(step.for_each):
                    self.problems.append(f"{where}.for_each: give a list or one reference to a list, got "
                                         f"{step.for_each!r}")
                items = resolve_vars(step.for_each, self.plan.vars)
                if isinstance(items, list) and len(items) > MAX_LOOP_ITEMS:
                    self.problems.append(f"{where}.for_each: {len(items)} items; a loop runs at most {MAX_LOOP_ITEMS}")
                self.refs(f"{where}.for_each", step.for_each, loops)
            self.steps(step.steps, f"{where}.steps", loops + 1)
        elif isinstance(step, StopIfStep):
            if not loops:
                self.problems.append(f"{where}: stop_if outside a repeat/for_each loop")
            self.refs(f"{where}.stop_if", step.stop_if.model_dump(exclude_unset=True), loops)

    def tool_step(self, step: ToolStep, where: str, loops: int) -> None:
        for index, alternative in enumerate(step.fallback):
            self.tool_step(ToolStep(tool=alternative.tool, args=alternative.args), f"{where}.fallback[{index}]", loops)
        if step.tool not in self.registry:
            self.problems.append(f"{where}: unknown tool {step.tool!r}; tools: {', '.join(self.registry.names())}")
        else:
            self.refs(f"{where}.args", step.args, loops)
            skill = self.registry.get(step.tool)
            args = resolve_vars(step.args, self.plan.vars)
            for error in skill.validator.iter_errors(args):
                if isinstance(error.instance, str) and REFERENCE.search(error.instance):
                    continue  # filled in when the step runs; checked then
                field = "".join(f"[{p}]" if isinstance(p, int) else f".{p}" for p in error.absolute_path)
                self.problems.append(f"{where}.args{field}: {error.message}")
            if not references(args):
                try:
                    skill.parse(args)
                except MapleAgentError as error:
                    problem = f"{where}.args: {error.message}"
                    if not any(p.startswith(f"{where}.args") for p in self.problems):
                        self.problems.append(problem)
        if step.save_as is not None:
            if step.save_as in RESERVED_NAMES:
                self.problems.append(f"{where}.save_as: {step.save_as!r} is reserved")
            self.known[step.save_as] = step.tool if step.tool in self.registry else None

    def policy(self, policy: RetryPolicy, block: list, where: str) -> None:
        if policy.grasps_from is not None:
            if policy.grasps_from not in self.known:
                self.problems.append(f"{where}.retry.grasps_from: {policy.grasps_from!r} is not saved before this "
                                     "block")


def check_plan(plan: Plan, registry: Registry = REGISTRY, given: set[str] | frozenset[str] = frozenset()) -> Plan:
    """Refuse the plan (``PlanError``, every problem listed) unless all of it can run.

    Checked before anything moves: every tool exists, literal arguments validate against
    the tool's schema, every reference names a value saved earlier (or a var, or the loop)
    and a field its tool's result has, and loop-only steps sit in loops. ``given`` are
    names the caller provides before the plan starts.
    """
    checker = _Checker(plan, registry, set(given))
    checker.steps(plan.steps, "steps", 0)
    calls = most_calls(plan.steps, plan.vars)
    if calls > MAX_PLAN_CALLS:
        checker.problems.insert(0, f"it may make up to {calls} tool calls (steps × loop iterations × retry attempts); "
                                f"at most {MAX_PLAN_CALLS} are allowed")
    if checker.problems:
        count = len(checker.problems)
        shown = "; ".join(checker.problems[:8]) + (f"; and {count - 8} more" if count > 8 else "")
        raise PlanError(f"plan {plan.name!r} refused before anything moved ({count} problem{'s' * (count > 1)}): "
                        f"{shown}")
    return plan


def loop_items(step: ForEachStep, plan_vars: dict[str, Any]) -> int:
    """How many times a for_each may run: its list's length, or the most a referred list may have."""
    items = resolve_vars(step.for_each, plan_vars)
    return len(items) if isinstance(items, list) else MAX_LOOP_ITEMS


def most_calls(steps: list, plan_vars: dict[str, Any]) -> int:
    """The most tool calls ``steps`` can make: every loop run to its end, every retry used (recoveries included)."""
    total = 0
    for step in steps:
        if isinstance(step, ToolStep):
            inner = 1 + len(step.fallback)
        elif isinstance(step, DoStep):
            inner = most_calls(step.do, plan_vars)
        elif isinstance(step, RepeatStep):
            inner = step.repeat * most_calls(step.steps, plan_vars)
        elif isinstance(step, ForEachStep):
            inner = loop_items(step, plan_vars) * most_calls(step.steps, plan_vars)
        else:
            inner = 0
        retry = getattr(step, "retry", None)
        if retry is not None:  # each further attempt recovers and may observe and detect again first
            inner = retry.max_attempts * inner + (retry.max_attempts - 1) * (len(retry.recover) + 2)
        total += inner
    return total


def validate_plan_document(document: Any) -> None:
    """Validate a raw plan document against the plan's JSON Schema (what editors use)."""
    try:
        jsonschema.validate(document, plan_json_schema())
    except jsonschema.ValidationError as error:
        raise PlanError(f"plan: {'.'.join(map(str, error.absolute_path)) or 'document'}: {error.message}") from None


def tools_of(plan: Plan) -> set[str]:
    """Every tool running ``plan`` may call: its steps' tools, retry recoveries and re-observations."""
    found: set[str] = set()

    def walk(steps: list) -> None:
        for step in steps:
            retry = getattr(step, "retry", None)
            if retry is not None:
                found.update(retry.recover)
                if "reobserve" in retry.ladder:
                    found.add("observe")
            if isinstance(step, ToolStep):
                found.add(step.tool)
                found.update(alternative.tool for alternative in step.fallback)
            elif isinstance(step, DoStep):
                walk(step.do)
            elif isinstance(step, (RepeatStep, ForEachStep)):
                walk(step.steps)

    walk(plan.steps)
    return found


def grasps_source(steps: list, known: set[str] | None = None) -> str | None:
    """The saved result whose ``grasps`` a block's references use (``${detect.grasps[0]...}``)."""
    def walk(items: list) -> list[str]:
        found = []
        for step in items:
            if isinstance(step, ToolStep):
                found += references(step.args)
            elif isinstance(step, DoStep):
                found += walk(step.do)
        return found

    for text in walk(steps):
        try:
            name, parts = parse_path(text)
        except MapleAgentError:
            continue
        if parts[:1] == ["grasps"] and name not in RESERVED_NAMES and (known is None or name in known):
            return name
    return None
