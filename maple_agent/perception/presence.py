"""Is the query's referent on the table at all? A calibrated probability, and the gate.

A mask source always has a best candidate, so "the best" says nothing about whether the
thing asked for is here. The grounding's absolute misfits (``grounding.MISFITS``: how much
worse the named colours fit than the regions' own colour names, how unlikely the named
types and sizes are, how false the relation is) are what does; a logistic model fitted on
val scenes with present and absent referents (``maple-agent eval presence-sweep``) turns
them into a probability, and its threshold, chosen on the same scenes, into a "not here".
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from maple_agent.errors import TargetNotFound, ToolInputError
from maple_agent.perception.grounding import MISFITS

SHIPPED = Path(__file__).resolve().parents[1] / "checkpoints" / "presence.json"
L2 = 1e-2  # ridge on the weights: a few thousand val queries, three features


@dataclass(frozen=True)
class PresenceModel:
    """P(present | misfits) = sigmoid(bias - weights · misfits); below ``threshold``: not here."""

    weights: tuple[float, ...]
    bias: float
    threshold: float

    def __post_init__(self) -> None:
        if len(self.weights) != len(MISFITS):
            raise ToolInputError(f"a presence model needs {len(MISFITS)} weights ({', '.join(MISFITS)}), got "
                                 f"{len(self.weights)}")
        if not 0.0 <= self.threshold <= 1.0:
            raise ToolInputError(f"presence threshold must lie in [0, 1], got {self.threshold}")

    def probability(self, misfit: np.ndarray) -> np.ndarray:
        logit = self.bias - np.atleast_2d(misfit) @ np.asarray(self.weights)
        return 1.0 / (1.0 + np.exp(-np.clip(logit, -50, 50)))

    @classmethod
    def load(cls, path: str | Path = SHIPPED) -> PresenceModel:
        path = Path(path)
        if not path.is_file():
            raise ToolInputError(f"no presence model at {path}",
                                 hint="run `maple-agent eval presence-sweep` to fit one")
        data = json.loads(path.read_text(encoding="utf-8"))
        return cls(tuple(float(w) for w in data["weights"]), float(data["bias"]), float(data["threshold"]))

    @classmethod
    def fit(cls, misfits: np.ndarray, present: np.ndarray, threshold: float = 0.5) -> PresenceModel:
        """Logistic regression whose weights are kept non-negative (a worse fit never makes
        the referent likelier): features whose weight would go negative are left out and the
        rest refitted, until none does."""
        misfits = np.asarray(misfits, float)
        active = np.ones(misfits.shape[1], bool)
        while True:
            theta = _logistic(misfits[:, active], np.asarray(present, float))
            if (theta[1:] >= 0).all():
                break
            active[np.flatnonzero(active)[np.argmin(theta[1:])]] = False
        weights = np.zeros(misfits.shape[1])
        weights[active] = theta[1:]
        return cls(tuple(float(w) for w in weights), float(theta[0]), threshold)


def _logistic(misfits: np.ndarray, y: np.ndarray, steps: int = 50) -> np.ndarray:
    """(bias, weights) of P = sigmoid(bias - weights · misfits) by Newton's method with a small ridge."""
    x = np.column_stack([np.ones(len(misfits)), -misfits])
    theta = np.zeros(x.shape[1])
    ridge = L2 * np.eye(x.shape[1])
    ridge[0, 0] = 0.0
    for _ in range(steps):
        p = 1.0 / (1.0 + np.exp(-np.clip(x @ theta, -50, 50)))
        step = np.linalg.solve(x.T @ (x * (p * (1 - p))[:, None]) + ridge, x.T @ (p - y) + ridge @ theta)
        theta -= step
        if np.abs(step).max() < 1e-8:
            break
    return theta


def require_present(query: str, probability: float, threshold: float, seen: list[str]) -> None:
    """Raise ``not_found`` with what was seen when the referent's presence is below threshold."""
    if probability >= threshold:
        return
    listed = ", ".join(seen[:8]) or "nothing on the table"
    raise TargetNotFound(
        f"nothing here matches {query!r} (presence {probability:.2f} < {threshold:.2f}); I see: {listed}",
        hint="ask for one of the objects seen, or observe again if the scene changed",
        details={"presence": round(probability, 4), "threshold": threshold, "seen": seen},
    )
