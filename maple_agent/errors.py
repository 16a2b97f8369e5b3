"""Typed errors: every failure a user can meet has a kind, a message and a hint.

A tool result carries ``kind`` so a planner (rules or an LLM) can decide what to do
next without parsing prose; ``hint`` says what to try instead.
"""

from __future__ import annotations


class MapleAgentError(Exception):
    """Base of every error maple-agent raises on purpose."""

    kind = "error"
    default_hint = ""

    def __init__(self, message: str, hint: str | None = None) -> None:
        super().__init__(message)
        self.message = message
        self.hint = hint if hint is not None else self.default_hint

    def to_dict(self) -> dict[str, str]:
        return {"kind": self.kind, "message": self.message, "hint": self.hint}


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


class RenderError(MapleAgentError):
    """Offscreen rendering is unavailable (no OpenGL context)."""

    kind = "render"
    default_hint = "Set MUJOCO_GL=egl (Mesa) or MUJOCO_GL=osmesa; a display is not needed."
