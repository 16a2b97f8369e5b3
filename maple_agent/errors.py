"""Typed errors: every failure a user can meet has a kind, a message and a hint.

A tool result carries ``kind`` so a planner (rules or an LLM) can decide what to do
next without parsing prose; ``hint`` says what to try instead.
"""

from __future__ import annotations


class MapleAgentError(Exception):
    """Base of every error maple-agent raises on purpose."""

    kind = "error"
    default_hint = ""

    def __init__(self, message: str, hint: str | None = None, details: dict | None = None) -> None:
        super().__init__(message)
        self.message = message
        self.hint = hint if hint is not None else self.default_hint
        self.details = details or {}  # small JSON a planner can act on (what was seen instead, say)

    def to_dict(self) -> dict:
        found = {"kind": self.kind, "message": self.message, "hint": self.hint}
        return {**found, "details": self.details} if self.details else found


class ToolInputError(MapleAgentError, ValueError):
    """The caller's input is malformed: a NaN pose, an unknown split, a bad width."""

    kind = "invalid_input"
    default_hint = "Fix the arguments; the message names the offending field."


class RobotModelError(MapleAgentError):
    """A robot model could not be loaded or lacks a part we need."""

    kind = "robot_model"
    default_hint = "Point --robot at a folder holding a Menagerie franka_emika_panda (panda.xml)."


class Unreachable(MapleAgentError):
    """No joint configuration within limits puts the TCP at the requested pose."""

    kind = "unreachable"
    default_hint = "Choose a pose closer to the robot's base or a less tilted grasp."


class Collision(MapleAgentError):
    """The arm touched something it should not have on the way."""

    kind = "collision"
    default_hint = "Approach from higher up or pick a grasp further from neighbours."


class Timeout(MapleAgentError):
    """A motion did not converge within its time budget."""

    kind = "timeout"
    default_hint = "Retry, or give the motion a longer timeout."


class GraspFailed(MapleAgentError):
    """The hand closed but does not hold the object."""

    kind = "grasp_failed"
    default_hint = "Try the next-ranked grasp or observe again."


class WrongObject(GraspFailed):
    """The hand holds something, but not what the query named (its colour or shape says so).

    A kind of ``GraspFailed``, so the retry policies that retry a failed grasp retry this
    too; the hand must put the object back before the next attempt.
    """

    kind = "wrong_object"
    default_hint = "Put it back where it was (put_back), then detect again or try the next candidate."


class RenderError(MapleAgentError):
    """Offscreen rendering is unavailable (no OpenGL context)."""

    kind = "render"
    default_hint = "Set MUJOCO_GL=egl (Mesa) or MUJOCO_GL=osmesa; a display is not needed."


# -- tools, handles and plans (the typed-tools issue) ---------------------------------------
class UnknownTool(MapleAgentError):
    """A call names a tool the registry does not have."""

    kind = "unknown_tool"
    default_hint = "List the tools with `maple-agent tools export` or Toolbox.tools() and use one of their names."


class HandleError(MapleAgentError):
    """A handle (observation_id, mask_id, grasp_id) is unknown, of the wrong kind or from another episode."""

    kind = "unknown_handle"
    default_hint = "Use a handle returned earlier in this episode; observe again to get a fresh one."


class NotAvailable(MapleAgentError):
    """The tool exists (its schema is stable) but its implementation has not landed yet."""

    kind = "not_available"
    default_hint = "Use another tool for now; retry policies skip this step while it is not available."


class TargetNotFound(MapleAgentError):
    """Perception found nothing the query could refer to."""

    kind = "not_found"
    default_hint = "Rephrase the query (colour, shape, position) or observe again."


class NoGraspFound(MapleAgentError):
    """The target was found but no grasp candidate on it could be lifted to a collision-free 6-DoF grasp."""

    kind = "no_grasp"
    default_hint = "Observe again after the scene changed, ask for more candidates (k), or try mask ensembling."


class StateError(MapleAgentError):
    """The robot is not in a state where this tool makes sense (e.g. placing with an empty hand)."""

    kind = "invalid_state"
    default_hint = ("Bring the robot into the needed state first "
                    "(execute_grasp before place, open_gripper before a new grasp).")


class PlanError(MapleAgentError):
    """A plan file is malformed or inconsistent; found before anything moves."""

    kind = "invalid_plan"
    default_hint = "Fix the plan file; the message names the step and field."


class PlanReferenceError(MapleAgentError):
    """A ``${name.field}`` reference could not be resolved while the plan ran."""

    kind = "bad_reference"
    default_hint = "Check that the step saving that name succeeded and returned the field referred to."


# -- planners and safety gates (the planners issue) ----------------------------------------------
class InstructionError(MapleAgentError):
    """The rule-based planner could not read an instruction; the message says what it understood."""

    kind = "unparsed_instruction"
    default_hint = (
        "Say it as: 'pick up the red can', 'put the red can on the blue plate', "
        "'pick up the ball, then the mug' or 'clear all the green blocks'."
    )


class NotAllowed(MapleAgentError):
    """The tool exists but is not on this caller's allowlist."""

    kind = "not_allowed"
    default_hint = "Use one of the allowed tools; the allowlist is set by whoever started the planner."


class PlanNotAllowed(NotAllowed, PlanError):
    """A plan needs tools that are not on the allowlist; refused whole, before anything moves.

    A kind of ``PlanError`` (the plan cannot run as given) with the gate's kind, so callers
    report it as a refusal rather than a broken plan.
    """

    kind = "not_allowed"


class OutsideWorkspace(Unreachable):
    """A target pose lies outside the workspace box or the hand's limits; nothing moved.

    A kind of ``Unreachable`` (the arm may not go there), with its own kind for gates and logs.
    """

    kind = "outside_workspace"
    default_hint = "Choose a target on the table inside the workspace box, approached from above."


class StepBudgetExceeded(MapleAgentError):
    """An LLM planner used its whole step budget without finishing."""

    kind = "step_budget"
    default_hint = "Give the planner a larger --max-steps, or a simpler instruction."


class PlannerError(MapleAgentError):
    """The LLM planner could not be reached or configured, or answered with something unusable."""

    kind = "planner"
    default_hint = "Check MAPLE_LLM_BASE_URL, MAPLE_LLM_MODEL and the API key in the environment."


class Cancelled(MapleAgentError):
    """A long motion was cancelled by its caller; the arm stopped where it was."""

    kind = "cancelled"
    default_hint = "Observe again before the next motion; the hand may hold the object."
