"""The rule-based planner: one English instruction to a checked plan.

It reads four kinds of instruction; their object phrases (noun, colour, size, shape, one
spatial relation) are read by the language layer's one parser (``language.reference``):

- pick:  "pick up the red can", "Can you grab the mug behind the box?"
- place: "put the red can on the blue plate" (also onto, on top of, in, into)
- a sequence: "pick up the ball, then the mug" (then, and then, after that, and);
  "it" is the object of the step before: "pick up the ball, then put it on the plate"
- clear: "clear all the green blocks", "remove every red object"

The plans are the shipped plans' shapes (``plans/*.yaml``), so a planned pick runs and
retries exactly like a hand-written one. A hand holds one thing: a picked object that a
later step does not use is set down in a drop zone outside the camera's view first.

What it does not understand it refuses with an ``InstructionError`` that says what it
did understand (the verb, the words of the phrase it read) and which word stopped it,
instead of guessing.
"""

from __future__ import annotations

import difflib
import re
from dataclasses import dataclass, replace
from typing import Literal

import maple_agent.skills.toolbox  # noqa: F401  (registers the tools the plans name)
from maple_agent.agent.plan import Plan, check_plan, load_plan
from maple_agent.errors import InstructionError, ToolInputError
from maple_agent.language.catalog import COLOURS
from maple_agent.language.phrasing import GRAMMAR
from maple_agent.language.reference import NounPhrase, parse
from maple_agent.language.vocabulary import EVERY, SIZE_ALIASES, plural

TaskKind = Literal["pick", "place", "clear"]

# Surface points outside the overhead camera's view, left and right of the workspace.
DROP_ZONES = ((0.36, 0.43, 0.0), (0.48, 0.43, 0.0), (0.60, 0.43, 0.0), (0.36, -0.43, 0.0), (0.48, -0.43, 0.0),
              (0.60, -0.43, 0.0))
MIN_CONFIDENCE = 0.5  # a clear loop ends when the mask confidence drops below this
PICK_RETRY = {"max_attempts": 4, "ladder": ["next_grasp", "reobserve", "ensemble"]}
CLEAR_RETRY = {"max_attempts": 3, "ladder": ["next_grasp", "reobserve"]}

PRONOUNS = (("it",), ("them",), ("that", "one"), ("this", "one"), ("that",), ("this",))
POLITE = (("can", "you"), ("could", "you"), ("would", "you"), ("will", "you"), ("now",), ("then",))
# Verb phrases, longest first when matched; the kind they start.
VERBS: dict[tuple[str, ...], TaskKind] = {
    **{tuple(v.split()): "pick" for v in (
        "pick up", "pick", "grasp", "grab", "get", "take", "lift", "fetch", "hand me", "give me", "bring me",
        "i need", "i want", "raise")},
    **{tuple(v.split()): "place" for v in ("put", "place", "set", "move", "stack", "drop", "lay")},
    **{tuple(v.split()): "clear" for v in (
        "clear away", "clear up", "clear", "remove", "tidy up", "tidy away", "put away", "get rid of", "clean up",
        "take away")},
}
PREPOSITIONS = (("on", "top", "of"), ("onto",), ("on",), ("into",), ("in",), ("inside",), ("atop",))
QUANTIFIERS = (("all", "of", "the"), ("all", "the"), ("all",), ("every",), ("each",), ("any",), ("the",))
SEQUENCE = ((",", "and", "then"), (",", "then"), ("and", "then"), ("then",), (",", "after", "that"), ("after", "that"),
            (";",))
# Words a misread phrase's word may have been meant as ("blok": block).
KNOWN_WORDS = (*(c.name for c in COLOURS), *SIZE_ALIASES, *EVERY.shapes, *EVERY.spoken)


@dataclass(frozen=True)
class ObjectPhrase:
    """What an object phrase says: the grammar's attributes (``Description`` without instance ids).

    ``noun`` is the category noun said (singular), None for "object"/"thing"; ``anchors``
    are the phrases a relation refers to.
    """

    noun: str | None = None
    colour: str | None = None
    size: str | None = None
    shape: str | None = None
    relation: str | None = None
    anchors: tuple[ObjectPhrase, ...] = ()

    @property
    def text(self) -> str:
        """The phrase said back in the grammar's words, without its article."""
        head = " ".join(w for w in (self.size, self.colour, self.shape, self.noun or "object") if w)
        if self.relation is None:
            return head
        anchors = {key: f"the {a.text}" for key, a in zip("ab", self.anchors)}
        return GRAMMAR.relations[self.relation][0].format(np=head, **anchors)

    @property
    def query(self) -> str:
        """The detector's query: the phrase in the instruction template it was trained on."""
        return f"Pick up the {self.text}."


IT = ObjectPhrase(noun="it")  # "it": the object of the step before, resolved by parse_instruction


@dataclass(frozen=True)
class Task:
    """One thing the robot is asked to do."""

    kind: TaskKind
    target: ObjectPhrase
    destination: ObjectPhrase | None = None


class _Unread(Exception):
    """A phrase or clause that did not parse: what was understood, and why it stopped."""

    def __init__(self, understood: list[str], problem: str) -> None:
        super().__init__(problem)
        self.understood, self.problem = understood, problem


# -- words -------------------------------------------------------------------------------------
def words_of(text: str) -> list[str]:
    """Lower-case words, with commas and semicolons kept as words (they separate steps)."""
    return [w for w in re.findall(r"[a-z]+|[,;]", text.lower()) if w != "please"]


def _starts(words: list[str], prefix: tuple[str, ...]) -> bool:
    return tuple(words[: len(prefix)]) == prefix


def _strip(words: list[str], prefixes) -> list[str]:
    changed = True
    while changed:
        changed = False
        for prefix in prefixes:
            if prefix and _starts(words, prefix):
                words, changed = words[len(prefix):], True
    return words


# -- object phrases ---------------------------------------------------------------------------
def parse_phrase(words: list[str], plural: bool = False) -> ObjectPhrase:
    """An object phrase ("the small red can left of the blue box") to its attributes; every
    word of it must be read (the parser ignores what it does not know; a planner may not)."""
    words = [w for w in words if w not in (",", ";")]
    if tuple(words) in PRONOUNS:
        return IT
    if not words:
        raise _Unread([], "no object named")
    try:
        reference = parse(" ".join(words), EVERY)
    except ToolInputError as error:
        raise _Unread([], error.message) from None
    head = _checked(reference.target, plural, [])
    said = [f"relation {reference.relation!r}"] if reference.relation else []
    anchors = tuple(_checked(a, False, said) for a in reference.anchors)
    return replace(head, relation=reference.relation, anchors=anchors)


def _checked(phrase: NounPhrase, many: bool, before: list[str]) -> ObjectPhrase:
    """The planner's phrase, or ``_Unread`` naming the first word it does not know."""
    found = {"colour": phrase.colour.name if phrase.colour else None, "size": phrase.size, "shape": phrase.shape}
    understood = [*before, *(f"{key} {value!r}" for key, value in found.items() if value)]
    unknown = (*phrase.unread, *filter(None, [phrase.unknown_noun]))
    if unknown:
        close = difflib.get_close_matches(unknown[0], KNOWN_WORDS, n=2, cutoff=0.75)
        guess = f" (did you mean {' or '.join(map(repr, close))}?)" if close else ""
        raise _Unread(understood, f"{unknown[0]!r} is not a colour, size, shape or object noun I know{guess}")
    if phrase.noun is None and not phrase.generic:
        raise _Unread(understood, "no object noun (e.g. can, block, mug, object)")
    if phrase.plural and not many:
        raise _Unread(understood,
                      f"{plural(phrase.noun or 'object')!r} is plural; name one object, or say 'clear all the ...'")
    if phrase.noun is None and phrase.colour is None and phrase.shape is None:
        raise _Unread(understood,
                      f"{'objects' if phrase.plural else 'object'!r} alone names nothing; add a colour or a shape")
    return ObjectPhrase(noun=phrase.noun, **found)


# -- clauses and instructions ------------------------------------------------------------------
def _verb(words: list[str]) -> tuple[tuple[str, ...], TaskKind] | None:
    matches = [v for v in VERBS if _starts(words, v)]
    if not matches:
        return None
    verb = max(matches, key=len)
    return verb, VERBS[verb]


def _clause(words: list[str], previous_verb: tuple[str, ...] | None) -> tuple[Task, tuple[str, ...]]:
    """One clause ("put the can on the plate") to a task; a clause without a verb takes the one before."""
    words = _strip(words, POLITE)
    found = _verb(words)
    if found is None:
        if previous_verb is None:
            raise _Unread([], f"it does not start with a verb I know ({_verb_list()})")
        words, found = [*previous_verb, *words], (previous_verb, VERBS[previous_verb])
    verb, kind = found
    rest = words[len(verb):]
    understood = [f"verb {' '.join(verb)!r} ({kind})"]
    try:
        if kind == "pick":
            if rest[-1:] == ["up"] and verb == ("pick",):
                rest = rest[:-1]
            return Task("pick", parse_phrase(rest)), verb
        if kind == "clear":
            rest = _strip(rest, [("the", "table", "of"), ("the", "workspace", "of")])
            rest = _strip(rest, QUANTIFIERS)
            target = parse_phrase(rest, plural=True)
            if target is IT:
                raise _Unread([], "clear needs the kind of object to clear, not 'it'")
            return Task("clear", target), verb
        return _place(rest, understood), verb
    except _Unread as error:
        raise _Unread(understood + error.understood, error.problem) from None


def _place(words: list[str], understood: list[str]) -> Task:
    first_error = None
    for i in range(1, len(words)):
        for prep in PREPOSITIONS:
            if tuple(words[i:i + len(prep)]) != prep:
                continue
            try:
                target = parse_phrase(words[:i])
                destination = parse_phrase(words[i + len(prep):])
            except _Unread as error:
                first_error = first_error or error
                continue
            if destination is IT:
                continue
            return Task("place", target, destination)
    if first_error is not None:
        raise first_error
    target = parse_phrase(words)  # a bad phrase says why; a good one lacks only the destination
    raise _Unread([f"object {target.text!r}"], "it does not say where to put it ('on the blue plate')")


def _verb_list() -> str:
    return "pick up, grasp, put, place, clear, remove, ..."


def _split_sequence(words: list[str]) -> list[list[str]]:
    clauses, current, i = [], [], 0
    while i < len(words):
        marker = next((m for m in SEQUENCE if tuple(words[i:i + len(m)]) == m), None)
        if marker is not None:
            clauses.append(current)
            current, i = [], i + len(marker)
        else:
            current.append(words[i])
            i += 1
    clauses.append(current)
    return [c for c in clauses if any(w != "," for w in c)]


def _clauses(words: list[str], previous_verb: tuple[str, ...] | None) -> list[tuple[Task, tuple[str, ...]]]:
    """A clause, or failing that, a clause split at "and" or "," into clauses that each parse."""
    try:
        return [_clause(words, previous_verb)]
    except _Unread as whole:
        for i, word in enumerate(words):
            if word in ("and", ",") and 0 < i < len(words) - 1:
                try:
                    first = _clause(words[:i], previous_verb)
                    return [first, *_clauses(words[i + 1:], first[1])]
                except _Unread:
                    continue
        raise whole from None


def parse_instruction(text: str) -> list[Task]:
    """The tasks an instruction asks for, in order; ``InstructionError`` when it cannot be read."""
    if not isinstance(text, str) or not text.strip():
        raise InstructionError("the instruction is empty")
    words = words_of(text)
    while words[-2:] == ["for", "me"]:
        words = words[:-2]
    tasks: list[Task] = []
    verb = None
    for number, clause in enumerate(_split_sequence(words), start=1):
        try:
            parsed = _clauses(clause, verb)
        except _Unread as error:
            said = " ".join(clause)
            where = f" (step {number}: {said!r})" if number > 1 or said != " ".join(words) else ""
            seen = ", ".join(error.understood) if error.understood else "nothing"
            raise InstructionError(f"cannot read {text.strip()!r}{where}: understood {seen}; then "
                                   f"{error.problem}") from None
        for task, verb in parsed:
            tasks.append(_resolve_it(task, tasks, text))
    return _merge_it(tasks)


def _resolve_it(task: Task, before: list[Task], text: str) -> Task:
    if task.target is not IT:
        return task
    if not before:
        raise InstructionError(f"cannot read {text.strip()!r}: 'it' refers to nothing named before")
    return replace(task, target=before[-1].target)


def _merge_it(tasks: list[Task]) -> list[Task]:
    """A pick followed by a place of the same object is one place ("pick up X, then put it on Y")."""
    merged: list[Task] = []
    for task in tasks:
        if merged and merged[-1].kind == "pick" and task.kind == "place" and task.target == merged[-1].target:
            merged[-1] = task
        else:
            merged.append(task)
    return merged


# -- plans ----------------------------------------------------------------------------------------
def _pick_steps(n: int, target: ObjectPhrase) -> list[dict]:
    """Detect ``target`` in observation ``obs{n}`` and grasp, lift and verify it (pick_and_lift.yaml)."""
    grasp = f"${{target{n}.grasps[0].grasp_id}}"
    seen = {"query": target.query, "observation_id": f"${{obs{n}.observation_id}}"}
    return [
        {"tool": "ensemble_masks", "args": {**seen, "k": 8}, "save_as": f"target{n}",
         "fallback": [{"tool": "zero_shot_grasp", "args": seen}]},
        {"note": f"grasp, lift and check the {target.text}", "retry": PICK_RETRY, "do": [
            {"tool": "execute_grasp", "args": {"grasp_id": grasp}},
            {"tool": "lift", "args": {"height_m": 0.2}},
            {"tool": "verify_grasp", "args": {"grasp_id": grasp}},
        ]},
    ]


def _steps_for(n: int, task: Task, zones: list[list[float]], set_aside: bool) -> list[dict]:
    observe = {"tool": "observe", "save_as": f"obs{n}"}
    if task.kind == "pick":
        steps = [observe, *_pick_steps(n, task.target)]
        if set_aside:
            if not zones:
                raise InstructionError("too many objects to set aside: every drop zone is taken")
            steps += [{"tool": "place", "args": {"position": zones.pop(0)},
                       "note": "set aside: the hand is needed next"},
                      {"tool": "move_home"}]
        return steps
    if task.kind == "place":
        steps = [observe,
                 {"tool": "segment_target",
                  "args": {"query": task.destination.query, "observation_id": f"${{obs{n}.observation_id}}"},
                  "save_as": f"destination{n}"}]
        steps += _pick_steps(n, task.target)
        return steps + [{"tool": "place", "args": {"mask_id": f"${{destination{n}.mask_id}}", "clearance_m": 0.015}},
                        {"tool": "move_home"}]
    if not zones:
        raise InstructionError("nothing left to clear into: every drop zone is taken")
    loop = {"for_each": [zones.pop(0) for _ in range(len(zones))], "stop_on": ["not_found", "no_grasp"], "steps": [
        observe,
        {"tool": "detect_grasp", "args": {"query": task.target.query, "observation_id": f"${{obs{n}.observation_id}}"},
         "save_as": f"target{n}"},
        {"stop_if": {"value": f"${{target{n}.confidence}}", "lt": MIN_CONFIDENCE},
         "note": f"no {task.target.text} is left"},
        {"retry": CLEAR_RETRY, "do": [
            {"tool": "execute_grasp", "args": {"grasp_id": f"${{target{n}.grasps[0].grasp_id}}"}},
            {"tool": "lift", "args": {"height_m": 0.15}},
            {"tool": "verify_grasp", "args": {"grasp_id": f"${{target{n}.grasps[0].grasp_id}}"}},
        ]},
        {"tool": "place", "args": {"position": "${loop.item}"}},
        {"tool": "move_home"},
    ]}
    return [loop]


def plan_tasks(tasks: list[Task], instruction: str, split: str = "seen", seed: int = 0, n_objects: int = 4,
               command: str = "do") -> Plan:
    """The checked plan for ``tasks``: the shipped plans' steps, one group per task."""
    if not tasks:
        raise InstructionError(f"{instruction!r} asks for nothing")
    zones = [list(z) for z in DROP_ZONES]
    steps: list[dict] = []
    for n, task in enumerate(tasks, start=1):
        steps += _steps_for(n, task, zones, set_aside=task.kind == "pick" and n < len(tasks))
    plan = load_plan({
        "name": (f"{command}: " + " ".join(instruction.split()))[:100],
        "description": f"planned by rules from {instruction!r}",
        "scene": {"split": split, "seed": seed, "n_objects": n_objects},
        "steps": steps,
    })
    return check_plan(plan)


def plan_instruction(instruction: str, split: str = "seen", seed: int = 0, n_objects: int = 4) -> Plan:
    """``maple-agent do``: an instruction to a checked plan (``InstructionError`` if unreadable)."""
    return plan_tasks(parse_instruction(instruction), instruction, split, seed, n_objects)


def plan_pick(instruction: str, split: str = "seen", seed: int = 0, n_objects: int = 4) -> Plan:
    """``maple-agent pick``: one object, named by a phrase or a pick instruction, picked and lifted."""
    try:
        tasks = parse_instruction(instruction)
    except InstructionError as first:
        try:
            tasks = [Task("pick", parse_phrase(words_of(instruction)))]
        except _Unread:
            raise first from None
    if len(tasks) != 1 or tasks[0].kind != "pick":
        said = ", ".join(f"{t.kind} {t.target.text}" for t in tasks)
        raise InstructionError(f"pick takes one object to pick up; {instruction!r} asks for: {said}",
                               hint=f'use maple-agent do "{instruction}" for places, sequences and clearing')
    return plan_tasks(tasks, instruction, split, seed, n_objects, command="pick")
