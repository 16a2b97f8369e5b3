"""Run a plan on a Toolbox: steps in order, closed-loop retries, loops, and a summary.

Each attempt of a retried block is its own set of logged steps: the calls carry the
attempt number and, from the second attempt on, the step that failed as their parent;
before each retry the episode log says why the last attempt failed and what changes now
(the next-ranked grasp, a fresh observation, ensembling, or a rung skipped and why). A
failed attempt that left something in the hand (a wrong object, a hold that failed its
check) has it put back where it was (``put_back``) before the recovery tools run.

The summary's ``outcome`` is the instruction's, not the last call's: ``success`` only
when the plan ran through and every goal it checked was verified (each pick held and
matching its query, each place let go where asked), ``refused`` when perception found
nothing to act on or a gate did not allow it, ``failed`` otherwise.
"""

from __future__ import annotations

import time
from collections.abc import Iterable
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path
from typing import Any, Literal

import numpy as np
from pydantic import BaseModel, Field

from maple_agent.agent.plan import (
    MAX_LOOP_ITEMS,
    RESERVED_NAMES,
    DoStep,
    ForEachStep,
    Plan,
    RepeatStep,
    RetryPolicy,
    StopIfStep,
    ToolStep,
    check_plan,
    evaluate,
    grasps_source,
    load_plan,
    resolve,
    tools_of,
    with_scene,
    with_vars,
)
from maple_agent.errors import MapleAgentError, PlanError, PlanNotAllowed, PlanReferenceError, WrongObject
from maple_agent.skills.toolbox import Toolbox

ENSEMBLE_TOOL = "ensemble_masks"
PUT_BACK_TOOL = "put_back"
HAND_CLOSES = "execute_grasp"
HAND_OPENS = ("place", "put_back", "open_gripper")
REFUSALS = {"not_found": "not found", "not_allowed": "not allowed", "needs_approval": "needs approval"}
# error kinds that are a refusal to act (nothing there to act on; a gate said no), not a failure


@lru_cache(maxsize=None)
def kind_lineage(kind: str) -> frozenset[str]:
    """A kind and every kind it is a case of, from ``errors.py``'s classes: ``wrong_object``
    is a ``grasp_failed``, ``outside_workspace`` an ``unreachable``. Policies name kinds; a
    policy that retries ``grasp_failed`` retries its special cases too."""
    lineages: list[set[str]] = []

    def walk(cls: type) -> None:
        for sub in cls.__subclasses__():
            if sub.kind == kind:
                lineages.append({b.kind for b in sub.__mro__
                                 if issubclass(b, MapleAgentError) and b is not MapleAgentError})
            walk(sub)

    walk(MapleAgentError)
    return frozenset(set.intersection(*lineages)) if lineages else frozenset({kind})


def kind_in(kind: str, kinds: Iterable[str]) -> bool:
    """Whether ``kind`` or a kind it is a case of is among ``kinds``."""
    return not kind_lineage(kind).isdisjoint(kinds)


class StepSummary(BaseModel):
    step: int
    tool: str
    attempt: int
    parent: int | None
    ok: bool
    duration_s: float
    error_kind: str | None = None


class BlockSummary(BaseModel):
    where: str = Field(description="the block's place in the plan, e.g. steps[2]")
    attempts: int
    success: bool
    rungs: list[str] = Field(description="the ladder rung used before each retry")


class Retry(BaseModel):
    attempt: int = Field(description="the attempt that failed")
    step: int | None
    tool: str
    kind: str
    message: str
    rung: str | None = Field(description="what the next attempt changed")


class GoalCheck(BaseModel):
    step: int
    tool: str = Field(description="verify_grasp (a pick) or place (a place)")
    verified: bool
    what: str = Field(description="what was verified, or why not")


Outcome = Literal["success", "failed", "refused"]


class RunSummary(BaseModel):
    """What happened when a plan ran: outcome, attempts, steps and time."""

    plan: str
    episode_id: str
    seed: int | None
    success: bool = Field(description="outcome == 'success': the plan ran through and its goal was verified")
    outcome: Outcome = Field(description="success, failed, or refused (not found; not allowed)")
    goal_verified: bool | None = Field(description="every goal check held (null: the plan checked no goal)")
    reason: str = Field(description="why the outcome is what it is, in words")
    goal_checks: list[GoalCheck] = Field(description="each pick's last verify_grasp and each place, as judged")
    error: dict | None = Field(description="the failure that stopped the plan: kind, message, hint, step, tool")
    attempts: int = Field(description="attempts of retried blocks, summed (0 when the plan has none)")
    first_attempt_success: bool
    blocks: list[BlockSummary]
    retries: list[Retry]
    steps: list[StepSummary]
    duration_s: float
    log_path: str | None
    saved: dict[str, Any] = Field(description="results saved by save_as, as they ended up")
    dry_run: dict | None = Field(default=None,
                                 description="for a dry run (in a copy of the world): the objects it moved")
    logging: dict | None = Field(default=None,
                                 description="whether the episode log holds every step: ok, steps, steps_logged, "
                                 "error, path (null: no log). The episode runs on when its log fails; see "
                                 "Toolbox._record")

    def to_dict(self) -> dict:
        return self.model_dump(mode="json")


def goal_checks(records: Iterable) -> list[GoalCheck]:
    """The goal checks among an episode's calls (``Toolbox.history`` records): each grasp's
    last successful ``verify_grasp`` (held, and what was taken matching its query) and every
    successful ``place`` (let go where asked)."""
    picks: dict[str, GoalCheck] = {}
    places: list[GoalCheck] = []
    for record in records:
        if not record.ok:
            continue
        result = record.result
        if record.name == "verify_grasp":
            referent = result.get("referent") or {}
            query = referent.get("query")
            if not result.get("held"):
                check = GoalCheck(step=record.step, tool=record.name, verified=False,
                                  what="not held: " + "; ".join(result.get("reasons", [])))
            elif referent.get("matches") is True:
                check = GoalCheck(step=record.step, tool=record.name, verified=True,
                                  what=f"holds {referent.get('saw')} for {query!r}")
            elif referent.get("matches") is None and query is None:
                check = GoalCheck(step=record.step, tool=record.name, verified=True,
                                  what="holds what the grasp took (no query to check it against)")
            else:
                check = GoalCheck(step=record.step, tool=record.name, verified=False,
                                  what=f"holds something, but what could not be checked against {query!r}: "
                                       f"{referent.get('skipped')}")
            picks[str(result.get("grasp_id"))] = check
        elif record.name == "place" and isinstance(result.get("placed"), dict):
            placed = result["placed"]
            point = [round(v, 3) for v in result.get("surface_point", [])]
            places.append(GoalCheck(step=record.step, tool=record.name, verified=bool(placed.get("verified")),
                                    what=f"put down at {point}" if placed.get("verified")
                                    else "not placed as asked: " + "; ".join(placed.get("reasons", []))))
    return sorted([*picks.values(), *places], key=lambda c: c.step)


def judge(error: dict | None, checks: list[GoalCheck], require_goal: bool = False) -> tuple[Outcome, bool | None, str]:
    """(outcome, goal_verified, reason) of a run from the error that stopped it and its goal
    checks. ``require_goal``: a run without any goal check failed (a pick must verify)."""
    verified = all(c.verified for c in checks) if checks else None
    if error is not None:
        kind = error.get("kind", "error")
        if kind in REFUSALS:
            return "refused", False, f"{REFUSALS[kind]} — {error.get('message', '')}"
        return "failed", False, f"{kind} — {error.get('message', '')}"
    if verified is False:
        return "failed", False, "goal not verified — " + next(c.what for c in checks if not c.verified)
    if verified is None:
        if require_goal:
            return "failed", False, "goal not verified — nothing checked what the hand holds (no verify_grasp)"
        return "success", None, "ran through; the plan checks no goal (no verify_grasp or place ran)"
    return "success", True, "; ".join(c.what for c in checks)


class _StepFailed(Exception):
    def __init__(self, error: dict, step: int | None, tool: str) -> None:
        super().__init__(error.get("message", ""))
        self.error, self.step, self.tool = error, step, tool

    @property
    def kind(self) -> str:
        return self.error.get("kind", "error")


class _StopLoop(Exception):
    pass


@dataclass
class _Attempt:
    number: int = 1
    parent: int | None = None


class Runner:
    """Runs checked plans on one Toolbox (one episode)."""

    def __init__(self, toolbox: Toolbox) -> None:
        self.toolbox = toolbox

    def run(self, plan: Plan | dict | str | Path, given: dict[str, dict] | None = None) -> RunSummary:
        """Check ``plan`` whole (``PlanError`` before anything moves), then run it.

        ``given`` pre-sets saved results (name → result dict), e.g. grasp candidates from a
        grasp source outside the tools.
        """
        plan = load_plan(plan)
        given = dict(given or {})
        reserved = sorted(set(given) & RESERVED_NAMES)
        if reserved:
            raise PlanError(f"given results may not be named {', '.join(reserved)} (reserved)")
        check_plan(plan, self.toolbox.registry, set(given))
        refused = sorted(t for t in tools_of(plan) if not self.toolbox.allows(t))
        if refused:
            self.toolbox.log("error",
                             f"plan {plan.name!r} refused: it needs {', '.join(refused)}, not on the allowlist")
            raise PlanNotAllowed(f"plan {plan.name!r} needs tools that are not on the allowlist: {', '.join(refused)}",
                                 hint="allow them, or give a plan that uses only the allowed tools")
        self.scope: dict[str, Any] = {"vars": plan.vars, **given}
        self.producers: dict[str, ToolStep] = {}
        self.blocks: list[BlockSummary] = []
        self.retries: list[Retry] = []
        first_step = self.toolbox.last_step
        start = time.perf_counter()
        self.toolbox.log("info", f"plan {plan.name!r} starts ({len(plan.steps)} steps)")
        error = None
        try:
            self._steps(plan.steps, "steps", _Attempt())
        except _StepFailed as failure:
            error = {**failure.error, "step": failure.step, "tool": failure.tool}
            self.toolbox.log("error",
                             f"plan {plan.name!r} failed at step {failure.step} ({failure.tool}): {failure.kind}: "
                             f"{failure.error.get('message')}")
        except _StopLoop:  # check_plan keeps stop_if inside loops; be safe anyway
            pass
        duration = time.perf_counter() - start
        records = [r for r in self.toolbox.history if r.step > first_step]
        checks = goal_checks(records)
        outcome, goal_verified, reason = judge(error, checks)
        success = outcome == "success"
        if success:
            self.toolbox.log("info", f"plan {plan.name!r} succeeded in {duration:.1f} s: {reason}")
        elif outcome == "refused":
            self.toolbox.log("error", f"plan {plan.name!r} refused: {reason}")
        elif error is None:
            self.toolbox.log("error", f"plan {plan.name!r} failed: {reason}")
        steps = [
            StepSummary(step=r.step, tool=r.name, attempt=r.attempt, parent=r.parent, ok=r.ok, duration_s=r.duration_s,
                        error_kind=r.error_kind)
            for r in self.toolbox.history
            if r.step > first_step
        ]
        return RunSummary(
            plan=plan.name,
            episode_id=self.toolbox.episode_id,
            seed=self.toolbox.world.scene.seed if self.toolbox.world.scene is not None else None,
            success=success,
            outcome=outcome,
            goal_verified=goal_verified,
            reason=reason,
            goal_checks=checks,
            error=error,
            attempts=sum(b.attempts for b in self.blocks),
            first_attempt_success=success and all(b.attempts == 1 for b in self.blocks),
            blocks=self.blocks,
            retries=self.retries,
            steps=steps,
            duration_s=duration,
            log_path=str(self.toolbox.log_path) if self.toolbox.log_path else None,
            saved={k: v for k, v in self.scope.items() if k not in ("vars", "loop")},
        )

    # -- steps -----------------------------------------------------------------------------
    def _steps(self, steps: list, where: str, attempt: _Attempt) -> None:
        for index, step in enumerate(steps):
            here = f"{where}[{index}]"
            if isinstance(step, ToolStep):
                if step.retry is not None:
                    self._block([step.model_copy(update={"retry": None})], step.retry, here)
                else:
                    self._tool(step, attempt)
            elif isinstance(step, DoStep):
                if step.retry is not None:
                    self._block(step.do, step.retry, here)
                else:
                    self._steps(step.do, f"{here}.do", attempt)
            elif isinstance(step, (RepeatStep, ForEachStep)):
                self._loop(step, here, attempt)
            elif isinstance(step, StopIfStep):
                try:
                    stop = evaluate(step.stop_if, self.scope)
                except MapleAgentError as error:
                    self.toolbox.log("error", f"{here}: {error.message}")
                    raise _StepFailed({**error.to_dict()}, None, "stop_if") from None
                if stop:
                    self.toolbox.log("info",
                                     f"{here}: stop_if holds "
                                     f"({step.note or step.stop_if.model_dump(exclude_unset=True)}); loop ends")
                    raise _StopLoop()

    def _resolve(self, args: Any, tool: str) -> Any:
        try:
            return resolve(args, self.scope)
        except PlanReferenceError as error:
            self.toolbox.log("error", f"{tool}: {error.message}")
            raise _StepFailed(error.to_dict(), None, tool) from None

    def _call(self, tool: str, args: dict, attempt: _Attempt) -> dict:
        result = self.toolbox.call(tool, args, attempt=attempt.number, parent=attempt.parent)
        if not result["ok"]:
            raise _StepFailed(result["error"], self.toolbox.last_step, tool)
        return result

    def _tool(self, step: ToolStep, attempt: _Attempt) -> dict:
        try:
            result = self._call(step.tool, self._resolve(step.args, step.tool), attempt)
        except _StepFailed as failure:
            step, result = self._fallback(step, failure, attempt)
        if step.save_as is not None:
            self.scope[step.save_as] = result
            self.producers[step.save_as] = step  # a fresh observation re-runs what worked
        return result

    def _fallback(self, step: ToolStep, failure: _StepFailed, attempt: _Attempt) -> tuple[ToolStep, dict]:
        """The step's fallbacks in order, each its own logged call (parent: the failed one);
        the step as it succeeded and its result, or the last failure."""
        for alternative in step.fallback:
            if not kind_in(failure.kind, step.fallback_on):
                break
            self.toolbox.log("warning", f"{failure.tool} failed ({failure.kind}: {failure.error.get('message')}); "
                                        f"falling back to {alternative.tool}")
            try:
                args = self._resolve(alternative.args, alternative.tool)
                result = self._call(alternative.tool, args, _Attempt(attempt.number, failure.step))
            except _StepFailed as next_failure:
                failure = next_failure
                continue
            return step.model_copy(update={"tool": alternative.tool, "args": alternative.args, "fallback": []}), result
        try:
            raise failure
        finally:
            # The raised failure's traceback holds this frame, and the frame held the failure:
            # a cycle that only a full GC collection frees, rare in a long-lived process, which
            # through the callers' frames kept a failed episode's whole Toolbox (its views and
            # masks) for episodes after it (bench soak: 17-35 MiB after each failed pick).
            del failure

    # -- loops -------------------------------------------------------------------------------
    def _loop(self, step: RepeatStep | ForEachStep, where: str, attempt: _Attempt) -> None:
        if isinstance(step, RepeatStep):
            items: list = [None] * step.repeat
        else:
            items = self._resolve(step.for_each, "for_each")
            if not isinstance(items, list):
                raise _StepFailed(
                    PlanReferenceError(f"{where}.for_each: {step.for_each!r} is a {type(items).__name__}, not a "
                                       "list").to_dict(), None, "for_each"
                )
            if len(items) > MAX_LOOP_ITEMS:  # check_plan counted a referred list as at most this long
                raise _StepFailed(PlanReferenceError(f"{where}.for_each: {step.for_each!r} has {len(items)} items; "
                                                     f"a loop runs at most {MAX_LOOP_ITEMS}").to_dict(), None,
                                  "for_each")
        outer = self.scope.get("loop")
        try:
            for index, item in enumerate(items):
                self.scope["loop"] = {"index": index, "item": item}
                try:
                    self._steps(step.steps, f"{where}.steps", attempt)
                except _StopLoop:
                    return
                except _StepFailed as failure:
                    if kind_in(failure.kind, step.stop_on):
                        self.toolbox.log("info",
                                         f"{where}: loop ends after {index} iterations: step {failure.step} "
                                         f"{failure.tool}: {failure.kind}")
                        return
                    raise
            self.toolbox.log("info", f"{where}: loop ran all {len(items)} iterations")
        finally:
            if outer is None:
                self.scope.pop("loop", None)
            else:
                self.scope["loop"] = outer

    # -- closed-loop retries ---------------------------------------------------------------------------
    def _block(self, steps: list, policy: RetryPolicy, where: str) -> None:
        source = policy.grasps_from or grasps_source(steps, set(self.scope))
        attempt = _Attempt()
        rungs: list[str] = []
        ladder_position = [0]  # the next rung to try, per block (blocks nest)
        while True:
            started = len(self.toolbox.history)
            try:
                if attempt.number > 1:
                    rungs.append(self._apply_rung(policy, source, attempt, ladder_position))
                self._steps(steps, where, attempt)
                self.blocks.append(BlockSummary(where=where, attempts=attempt.number, success=True, rungs=rungs))
                return
            except _StepFailed as failure:
                retried = kind_in(failure.kind, policy.on)
                last = not retried or attempt.number >= policy.max_attempts
                self.retries.append(
                    Retry(attempt=attempt.number, step=failure.step, tool=failure.tool, kind=failure.kind,
                          message=failure.error.get("message", ""), rung=None if last else "pending")
                )
                if last:
                    why = "not a retried kind" if not retried else f"{policy.max_attempts} attempts used"
                    self.toolbox.log("error",
                                     f"{where}: attempt {attempt.number} failed ({failure.kind}); giving up: {why}")
                    # not what was asked for: it goes back, not away with the hand
                    if kind_in(failure.kind, (WrongObject.kind,)):
                        self._put_back(failure, started, _Attempt(attempt.number + 1, attempt.parent), where)
                    self.blocks.append(BlockSummary(where=where, attempts=attempt.number, success=False, rungs=rungs))
                    raise
                self.toolbox.log(
                    "warning",
                    f"{where}: attempt {attempt.number}/{policy.max_attempts} failed at step {failure.step} "
                    f"({failure.tool}): "
                    f"{failure.kind}: {failure.error.get('message')}; recovering and retrying",
                )
                attempt = _Attempt(attempt.number + 1, failure.step if failure.step is not None else attempt.parent)
                self._put_back(failure, started, attempt, where)
                for tool in policy.recover:
                    result = self.toolbox.call(tool, {}, attempt=attempt.number, parent=attempt.parent)
                    if not result["ok"]:
                        self.toolbox.log("warning",
                                         f"{where}: recovery {tool} failed: {result['error']['kind']}: "
                                         f"{result['error']['message']}")

    def _put_back(self, failure: _StepFailed, started: int, attempt: _Attempt, where: str) -> None:
        """Put back what the failed attempt left in the hand (the hand closed in it and has not
        opened since), so a wrong object is not dropped from where it was lifted to, nor
        carried into the next attempt."""
        hand = [r for r in self.toolbox.history[started:] if r.ok and r.name in (HAND_CLOSES, *HAND_OPENS)]
        if not hand or hand[-1].name != HAND_CLOSES:
            return
        if not self.toolbox.available(PUT_BACK_TOOL):
            self.toolbox.log("warning",
                             f"{where}: {PUT_BACK_TOOL} is not available here; the recovery tools release what the "
                             "hand holds")
            return
        self.toolbox.log("info", f"{where}: attempt {attempt.number - 1} left the hand closed ({failure.kind}); "
                                 "putting what it holds back where it was")
        result = self.toolbox.call(PUT_BACK_TOOL, {}, attempt=attempt.number, parent=attempt.parent)
        if not result["ok"]:
            self.toolbox.log("warning",
                             f"{where}: {PUT_BACK_TOOL} failed: {result['error']['kind']}: "
                             f"{result['error']['message']}")

    def _rung_blocker(self, rung: str, source: str | None) -> str | None:
        """Why ``rung`` cannot apply now (None: it can)."""
        if source is None or source not in self.scope:
            return "this block's steps take no grasp candidates from a detection"
        if rung == "next_grasp":
            grasps = self.scope[source].get("grasps", [])
            return None if len(grasps) > 1 else f"no more ranked grasps in {source!r}"
        if rung == "reobserve":
            return None if source in self.producers else f"{source!r} was not detected by a step of this plan"
        if rung == "ensemble":
            if not self.toolbox.available(ENSEMBLE_TOOL):
                return f"{ENSEMBLE_TOOL} is not available in this toolbox"
            return None if "query" in self.scope[source] else f"{source!r} has no query to ensemble"
        return f"unknown rung {rung!r}"

    def _apply_rung(self, policy: RetryPolicy, source: str | None, attempt: _Attempt, position: list[int]) -> str:
        ladder = policy.ladder
        for offset in range(len(ladder)):
            rung = ladder[(position[0] + offset) % len(ladder)]
            blocker = self._rung_blocker(rung, source)
            if blocker:
                self.toolbox.log("info", f"attempt {attempt.number}: skipping rung {rung}: {blocker}")
                continue
            position[0] = (position[0] + offset + 1) % len(ladder)
            self._mark_rung(rung)
            getattr(self, f"_rung_{rung}")(source, attempt)
            return rung
        self._mark_rung("repeat")
        self.toolbox.log("warning",
                         f"attempt {attempt.number}: no rung of the ladder applies; repeating the attempt as it was")
        return "repeat"

    def _mark_rung(self, rung: str) -> None:
        if self.retries and self.retries[-1].rung == "pending":
            self.retries[-1].rung = rung

    def _rung_next_grasp(self, source: str, attempt: _Attempt) -> None:
        result = self.scope[source]
        tried, rest = result["grasps"][0], result["grasps"][1:]
        self.scope[source] = {**result, "grasps": rest}
        self.toolbox.log("info",
                         f"attempt {attempt.number}: next-ranked grasp {rest[0]['grasp_id']} (after "
                         f"{tried['grasp_id']})")

    def _redetect(self, source: str, tool: str, args: dict, attempt: _Attempt) -> None:
        camera = args.get("camera", "overhead")
        observed = self._call("observe", {"cameras": [camera]}, attempt)
        if "observation_id" in self.toolbox.skill(tool).input_schema.get("properties", {}):
            args = {**args, "observation_id": observed["observation_id"]}
        if tool == ENSEMBLE_TOOL:
            args.pop("mask_id", None)
        self.scope[source] = self._call(tool, args, attempt)
        grasps = self.scope[source].get("grasps", [])
        self.toolbox.log("info",
                         f"attempt {attempt.number}: {tool} on {observed['observation_id']} gave {len(grasps)} grasps")

    def _rung_reobserve(self, source: str, attempt: _Attempt) -> None:
        producer = self.producers[source]
        self.toolbox.log("info", f"attempt {attempt.number}: fresh observation, then {producer.tool} again")
        self._redetect(source, producer.tool, self._resolve(producer.args, producer.tool), attempt)

    def _rung_ensemble(self, source: str, attempt: _Attempt) -> None:
        previous = self.scope[source]
        args = {"query": previous["query"], "force": True}  # the network's own mask has already failed
        self.toolbox.log("info",
                         f"attempt {attempt.number}: mask ensembling for {previous['query']!r} (the second source's "
                         "mask)")
        self._redetect(source, ENSEMBLE_TOOL, args, attempt)


def run_plan(
    path_or_plan: Plan | dict | str | Path,
    seed: int | None = None,
    world=None,
    log_dir: str | Path | None = "logs",
    checkpoint: str | Path | None = None,
    vars: dict[str, Any] | None = None,
    recorder: Any = None,
    episode_id: str | None = None,
    robot: str | None = None,
    allow: Iterable[str] | None = None,
    dry_run: bool = False,
) -> RunSummary:
    """Load, check, and run a plan in its scene; the convenience behind ``maple-agent run``.

    The plan is checked before the world is touched. Without ``world`` a new one is built
    (``robot``) and reset to the plan's scene (``seed`` overrides the plan's); a given
    world is reset only when ``seed`` is given or it has no scene yet. ``allow``: the
    tools the plan may use. ``dry_run``: run it in a copy of the world (``World.fork``)
    and report what it would do; the world itself does not move.
    """
    from maple_agent.world.world import World

    plan = with_vars(load_plan(path_or_plan), vars)
    check_plan(plan)
    own_world = world is None
    if own_world:
        world = World(robot)
    try:
        if own_world or seed is not None or world.model is None:
            scene = with_scene(plan, seed=seed).scene
            world.reset(seed=scene.seed, split=scene.split, n_objects=scene.n_objects)
        target = world.fork() if dry_run else world
        toolbox = Toolbox(target, log_dir=log_dir, checkpoint=checkpoint, recorder=recorder, episode_id=episode_id,
                          allow=allow, plan=plan.model_dump(mode="json"))
        try:
            summary = Runner(toolbox).run(plan)
            if dry_run:
                summary.dry_run = {"moved": moved_objects(world, target)}
        finally:
            toolbox.close()
            if dry_run:
                target.close()
        status = toolbox.log_status()  # after close: a log that failed at its very end counts too
        summary.logging = status.to_dict() if status is not None else None
        return summary
    finally:
        if own_world:
            world.close()


def moved_objects(before, after, tolerance: float = 0.01) -> list[dict]:
    """Objects whose position differs by more than ``tolerance`` m between two worlds of one scene."""
    moved = []
    for a, b in zip(before.ground_truth(), after.ground_truth()):
        shift = float(np.linalg.norm(b.pose.position - a.pose.position))
        if shift > tolerance:
            moved.append({"object": a.label, "from": np.round(a.pose.position, 3).tolist(),
                          "to": np.round(b.pose.position, 3).tolist(), "shift_m": round(shift, 3)})
    return moved
