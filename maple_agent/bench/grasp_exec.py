"""Benchmark: how well and how fast the executor picks objects given ground-truth grasps.

Each trial builds a seeded scene, takes the oracle's best grasp that IK can reach (as a
planner would), perturbs it by the requested pose noise, runs pre-grasp → approach → close → lift,
and holds for a second. The judge reads the simulator: the object at least 15 cm above where it
started, touching both fingers.
"""

from __future__ import annotations

import json
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
from tqdm import tqdm

from maple_agent.control.ik import DifferentialIK
from maple_agent.control.motions import Motions
from maple_agent.errors import MapleAgentError
from maple_agent.types import Grasp6D, Pose
from maple_agent.world.oracle import oracle_grasps
from maple_agent.world.world import CONTROL_DT, World

HOLD_SECONDS = 1.0
LIFT_SUCCESS = 0.15


class TimedIK(DifferentialIK):
    """DifferentialIK that records the wall time of every control-tick solve."""

    def __init__(self, *args, **kwargs) -> None:
        super().__init__(*args, **kwargs)
        self.step_seconds: list[float] = []

    def step(self, target: Pose) -> np.ndarray:
        start = time.perf_counter()
        q = super().step(target)
        self.step_seconds.append(time.perf_counter() - start)
        return q


@dataclass
class Trial:
    seed: int
    target: str
    success: bool
    error_kind: str | None
    wall_seconds: float
    sim_seconds: float
    lift: float


def perturb(grasp: Grasp6D, rng: np.random.Generator, position_noise: float, angle_noise: float) -> Grasp6D:
    """Shift the grasp up to ``position_noise`` m sideways and turn it up to ``angle_noise`` rad about its approach."""
    if position_noise == 0 and angle_noise == 0:
        return grasp
    direction = rng.normal(size=3)
    direction -= direction @ grasp.approach * grasp.approach
    direction /= np.linalg.norm(direction)
    shift = direction * rng.uniform(0, position_noise)
    angle = rng.uniform(-angle_noise, angle_noise)
    c, s = np.cos(angle), np.sin(angle)
    spin = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]])
    pose = Pose.from_matrix(grasp.pose.position + shift, grasp.pose.rotation @ spin)
    return Grasp6D(pose, grasp.width, grasp.score)


def run_trial(world: World, motions: Motions, seed: int, split: str, n_objects: int, noise: tuple[float, float],
              tilt: float) -> Trial:
    rng = np.random.default_rng(seed + 7919)
    world.reset(seed=seed, split=split, n_objects=n_objects)
    objects = world.ground_truth()
    target = objects[rng.integers(len(objects))]
    start_z = target.pose.position[2]
    candidates = oracle_grasps(target, tilt=tilt, n_round=8, neighbours=objects)
    best = next((g for g in candidates if motions.reachable(g)), candidates[0])
    grasp = perturb(best, rng, *noise)
    body = world.model.body(target.body).id
    wall0, sim0 = time.perf_counter(), world.time
    error_kind = None
    try:
        motions.grasp(grasp)
        motions.lift()
        motions.hold(HOLD_SECONDS)
    except MapleAgentError as error:
        error_kind = error.kind
    wall, sim = time.perf_counter() - wall0, world.time - sim0
    lift = float(world.data.xpos[body][2] - start_z)
    left, right = world.finger_contacts()
    success = error_kind is None and lift >= LIFT_SUCCESS and body in left and body in right
    return Trial(seed, target.label, bool(success), error_kind, wall, sim, lift)


def _count(kinds) -> dict[str, int]:
    counts: dict[str, int] = {}
    for kind in kinds:
        counts[kind] = counts.get(kind, 0) + 1
    return counts


def render_ms(world: World, repeats: int = 20) -> float:
    world.observe(("overhead",))  # first frame builds the GL context
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        world.observe(("overhead",))
        times.append(time.perf_counter() - start)
    return float(np.median(times) * 1000)


def run(
    trials: int = 20,
    split: str = "seen",
    clutter: str = "single",
    pose_noise: tuple[float, float] = (0.0, 0.0),
    tilt_deg: float = 0.0,
    seed: int = 0,
    robot: str | None = None,
    out_dir: Path | None = None,
) -> dict:
    """Run the benchmark; returns the figures (and writes a table and plot to ``out_dir``)."""
    world = World(robot)
    motions = Motions(world)
    motions.ik = TimedIK(world.robot, dt=CONTROL_DT)
    rng = np.random.default_rng(seed)
    results = []
    noise = (pose_noise[0] / 100.0, np.deg2rad(pose_noise[1]))
    for k in tqdm(range(trials), desc=f"grasp-exec {split}/{clutter}", unit="trial"):
        n_objects = 1 if clutter == "single" else int(rng.integers(5, 11))
        results.append(run_trial(world, motions, seed * 100_000 + k, split, n_objects, noise, np.deg2rad(tilt_deg)))
    world.reset(seed=seed, split=split, n_objects=10 if clutter == "cluttered" else 1)
    figures = {
        "benchmark": "grasp-exec",
        "split": split,
        "clutter": clutter,
        "pose_noise_cm_deg": list(pose_noise),
        "tilt_deg": tilt_deg,
        "trials": trials,
        "success_rate": float(np.mean([t.success for t in results])),
        "sec_per_attempt_median": float(np.median([t.wall_seconds for t in results])),
        "realtime_factor": float(sum(t.sim_seconds for t in results) / sum(t.wall_seconds for t in results)),
        "ik_ms_median": float(np.median(motions.ik.step_seconds) * 1000),
        "render_ms_median": render_ms(world),
        "render_size": list(world.image_size),
        "failures": _count(t.error_kind or "not_held" for t in results if not t.success),
    }
    world.close()
    if out_dir is not None:
        write_report(Path(out_dir), figures, results)
    return figures


def write_report(out_dir: Path, figures: dict, results: list[Trial]) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out_dir.mkdir(parents=True, exist_ok=True)
    noise_cm, noise_deg = figures["pose_noise_cm_deg"]
    stem = f"grasp-exec-{figures['split']}-{figures['clutter']}"
    stem += f"-noise{noise_cm:g}cm{noise_deg:g}deg" if noise_cm or noise_deg else ""
    stem += f"-tilt{figures['tilt_deg']:g}" if figures["tilt_deg"] else ""
    (out_dir / f"{stem}.json").write_text(json.dumps({"figures": figures, "trials": [asdict(t) for t in results]},
                                                     indent=2))
    lines = ["| seed | target | success | error | wall s | sim s | lift m |", "|---|---|---|---|---|---|---|"]
    lines += [
        f"| {t.seed} | {t.target} | {'yes' if t.success else 'no'} | {t.error_kind or ''} | {t.wall_seconds:.3f} | "
        f"{t.sim_seconds:.2f} | {t.lift:.3f} |"
        for t in results
    ]
    (out_dir / f"{stem}.md").write_text("\n".join(lines) + "\n")
    fig, ax = plt.subplots(figsize=(7, 3.5))
    colours = ["tab:green" if t.success else "tab:red" for t in results]
    ax.bar(range(len(results)), [t.wall_seconds for t in results], color=colours)
    ax.axhline(figures["sec_per_attempt_median"], color="k", linestyle="--", label="median")
    ax.set_xlabel("trial")
    ax.set_ylabel("wall seconds per attempt")
    ax.set_title(f"grasp-exec {figures['split']}/{figures['clutter']}: success {figures['success_rate']:.2f}")
    ax.legend()
    fig.tight_layout()
    fig.savefig(out_dir / f"{stem}.png", dpi=110)
    plt.close(fig)
