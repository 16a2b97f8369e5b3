"""Benchmark: what logging an episode costs, on realistic picks through a real Toolbox.

Each episode runs the tools a pick needs (observe, detect_grasp, grasp_6dof,
execute_grasp, lift, verify_grasp, place, move_home, observe) through ``Toolbox.call``,
so what is measured is the Toolbox's own logging: without a recorder, with the writer
process (the Toolbox's default) and with the in-process writer, in the same run.

``maple-agent bench logging --json``; table and plot under ``--out``.
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from contextlib import closing, contextmanager
from pathlib import Path
from unittest import mock

import numpy as np

from maple_agent.bench.logging_report import best_seconds, encoding_figures, write_report
from maple_agent.episode import mcap_scan
from maple_agent.episode.feeding import ROBOT_STATE_PERIOD, new_episode_id, package_versions
from maple_agent.episode.reader import read_episode
from maple_agent.episode.recorder import EpisodeRecorder, RecorderError
from maple_agent.episode.writer_process import open_recorder
from maple_agent.types import Grasp2D

WRITERS = ("process", "in-process")  # the Toolbox's default first
GOAL_FRACTION = 0.05


# -- one episode ------------------------------------------------------------------------------
class OracleDetector:
    """A stand-in for ``MapleDetector``: the target's ground-truth mask and the oracle's rectangles."""

    def __init__(self, target, candidates: list) -> None:
        self.target, self.candidates = target, candidates

    def detect(self, view, query: str, pooling_mask=None, k: int = 5, reuse=None, grasps: bool = True):
        from maple_agent.perception.detector import Detection

        mask = (view.instance_ids == self.target.instance_id).astype(np.float32)
        ranked = [_grasp_2d(view, g) for g in self.candidates[:k]] if grasps else []
        return Detection(query, mask, 1.0, (mask * 0.8).astype(np.float32) if grasps else None, ranked)


def _grasp_2d(view, grasp) -> Grasp2D:
    centre = grasp.pose.position
    closing = grasp.closing_axis * grasp.width / 2
    (u, v), (u1, v1) = view.project_world(np.stack([centre, centre + closing]))
    theta = float(np.arctan2(-(v1 - v), u1 - u))
    theta = theta - np.pi if theta > np.pi / 2 else theta + np.pi if theta <= -np.pi / 2 else theta
    return Grasp2D(float(u), float(v), theta, float(2 * np.hypot(u1 - u, v1 - v)), 12.0, float(grasp.score))


@contextmanager
def _timed_snapshots(world):
    """Time ``world.snapshot`` (the Toolbox gathering a robot state to log) while the block runs."""
    clock = {"seconds": 0.0}
    snapshot = world.snapshot

    def timed():
        start = time.perf_counter()
        try:
            return snapshot()
        finally:
            clock["seconds"] += time.perf_counter() - start

    world.snapshot = timed
    try:
        yield clock
    finally:
        del world.snapshot


def simulate_episode(
    world, motions, seed: int, n_objects: int, make_recorder=None, detector=None,
    state_period: float = ROBOT_STATE_PERIOD
) -> tuple[dict, object]:
    """One pick through a real Toolbox, closed at the end (its wall time included).

    ``detect_grasp`` runs ``detector`` (a ``MapleDetector``) when given, else an
    ``OracleDetector``. Either way the arm executes the oracle's best reachable grasp
    (stored with ``add_grasp``), so the pick does not depend on how well the model is
    trained. ``make_recorder(scene_spec)`` returns the recorder (None: run without one);
    ``state_period`` is the Toolbox's robot-state rate for this episode. Returns the
    figures and the recorder (closed by the Toolbox; closing it again is a no-op).
    """
    from maple_agent.skills import toolbox as toolbox_module
    from maple_agent.world.oracle import oracle_grasps

    wall0 = time.perf_counter()
    scene = world.reset(seed=seed, n_objects=n_objects)
    recorder = make_recorder(scene) if make_recorder is not None else None
    target = world.ground_truth()[int(np.random.default_rng(seed).integers(n_objects))]
    candidates = oracle_grasps(target, tilt=0.0)
    detector = detector if detector is not None else OracleDetector(target, candidates)
    # The Toolbox's rate is a module constant; the bench sweeps it (--state-period).
    with _timed_snapshots(world) as gathered, mock.patch.object(toolbox_module, "ROBOT_STATE_PERIOD", state_period):
        toolbox = toolbox_module.Toolbox(world, log_dir=None, recorder=recorder, motions=motions, detector=detector)
        try:
            _pick(toolbox, f"the {target.label}", candidates)
        finally:
            close = time.perf_counter()
            toolbox.close()
            close_s = time.perf_counter() - close
    if toolbox.recorder_error:
        raise RecorderError(f"the episode log failed: {toolbox.recorder_error}")
    figures = {
        "wall_s": time.perf_counter() - wall0,
        "close_s": close_s,
        "sim_s": world.time,
        "steps": toolbox.last_step,
        "observations": sum(1 for record in toolbox.history if record.name == "observe"),
        "gather_s": gathered["seconds"],
    }
    return figures, recorder


def _pick(toolbox, query: str, candidates: list) -> None:
    """observe, detect, lift a rectangle, grasp the oracle's best reachable grasp, lift, verify, place, home,
    observe."""
    cameras = {"cameras": ["overhead", "wrist"]}
    observation_id = toolbox.call("observe", cameras)["observation_id"]
    detected = toolbox.call("detect_grasp", {"observation_id": observation_id, "query": query})
    mask_id = detected.get("mask_id")
    grasp = next((g for g in candidates if toolbox.motions.reachable(g)), candidates[0])
    rectangle = _grasp_2d(toolbox.store.view(observation_id, "overhead"), grasp)
    toolbox.call("grasp_6dof",
                 {"observation_id": observation_id, "u": rectangle.u, "v": rectangle.v, "mask_id": mask_id,
                                "theta_deg": float(np.rad2deg(rectangle.theta)), "width_px": rectangle.width})
    grasp_id = toolbox.add_grasp(grasp, observation_id, mask_id, source="oracle")
    toolbox.call("execute_grasp", {"grasp_id": grasp_id})
    toolbox.call("lift", {"height_m": 0.2})
    verified = toolbox.call("verify_grasp", {"grasp_id": grasp_id, "query": query, "require_held": False})
    if verified.get("held"):
        side = -0.25 if grasp.pose.position[1] > 0 else 0.25
        toolbox.call("place", {"position": [0.45, side, 0.05]})
    toolbox.call("move_home", {})
    toolbox.call("observe", cameras)


# -- the benchmark --------------------------------------------------------------------------------
def _detector(checkpoint: str | Path | None, oracle_perception: bool):
    """(MapleDetector or None, what perception the figures ran)."""
    if not oracle_perception:
        from maple_agent.episode.checks import installed_checkpoint

        path = Path(checkpoint) if checkpoint else installed_checkpoint()
        if path is not None and path.is_file():
            import torch

            from maple_agent.perception.detector import MapleDetector

            torch.set_num_threads(1)
            detector = MapleDetector(path)
            return detector, f"MapleGrasp {path.name} ({detector.sha256[:12]})"
    return None, "oracle (ground-truth mask and grasps)"


def _run_arms(world, motions, folder: Path, detector, episodes: int, repeats: int, seed: int, n_objects: int,
              state_period: float) -> list[dict]:
    """Every seed ``repeats`` times in each arm, the arms back to back in rotating order."""
    versions = package_versions()
    arms = ("none", *WRITERS)
    rows = []
    for k in range(episodes):
        episode_seed = seed * 1000 + k
        for repeat in range(repeats):
            turn = (k + repeat) % len(arms)
            for writer in arms[turn:] + arms[:turn]:
                path = folder / f"{new_episode_id()}-{k}-{repeat}-{writer}.mcap"

                def make_recorder(scene, path=path, episode_seed=episode_seed, writer=writer):
                    sha = getattr(detector, "sha256", None)
                    meta = {"episode_id": path.stem, "seed": episode_seed, "scene": scene.to_dict(),
                            "plan": {"task": "pick and place"},
                            "checkpoint_sha256": sha, "versions": versions}
                    return open_recorder(path, meta, in_process=writer == "in-process")

                figures, recorder = simulate_episode(world, motions, episode_seed, n_objects,
                                                     make_recorder if writer != "none" else None,
                                                     detector, state_period)
                if recorder is not None:
                    figures["caller_s"] = recorder.caller_seconds + figures["gather_s"]
                    figures["background_cpu_s"] = recorder.encoder_cpu_seconds
                    figures["bytes"] = path.stat().st_size
                    figures["path"] = str(path)
                figures.update(writer=writer, seed=episode_seed, repeat=repeat)
                rows.append(figures)
    return rows


def _overhead(rows: list[dict], writer: str) -> dict:
    """One writer's A/B figures against the no-recorder runs of the same (seed, repeat)."""
    without = {(r["seed"], r["repeat"]): r["wall_s"] for r in rows if r["writer"] == "none"}
    mine = [r for r in rows if r["writer"] == writer]
    ratios = np.array([r["wall_s"] / without[(r["seed"], r["repeat"])] - 1 for r in mine])
    resampled = np.random.default_rng(0).choice(ratios, size=(2000, len(ratios)))
    interval = np.percentile(np.median(resampled, axis=1), [5, 95])
    best = {s: min(r["wall_s"] for r in mine if r["seed"] == s) for s in {r["seed"] for r in mine}}
    best_without = {s: min(w for (seed, _), w in without.items() if seed == s) for s in best}
    return {
        "overhead_fraction": round(float(np.median(ratios)), 4),
        "overhead_fraction_90ci": [round(float(v), 4) for v in interval],
        "overhead_fraction_mean": round(float(sum(r["wall_s"] for r in mine)
                                              / sum(without[(r["seed"], r["repeat"])] for r in mine) - 1), 4),
        "overhead_pairs": len(ratios),
        "overhead_fraction_fastest": round(sum(best.values()) / sum(best_without.values()) - 1, 4),
        "overhead_fraction_on_thread": round(float(np.mean([r["caller_s"] / r["wall_s"] for r in mine])), 4),
        "recorder_calls_fraction": round(float(np.mean([(r["caller_s"] - r["gather_s"]) / r["wall_s"]
                                                        for r in mine])), 4),
        "background_cpu_fraction": round(float(np.mean([r["background_cpu_s"] / r["wall_s"] for r in mine])), 4),
        "wall_s_median": round(float(np.median([r["wall_s"] for r in mine])), 3),
    }


def _observation_size(world, folder: Path, n_obs: int = 5) -> float:
    """MB per observation: a log of observations only, divided by their number."""
    path = folder / "observations-only.mcap"
    recorder = EpisodeRecorder(path, {"episode_id": "observations-only"})
    for i in range(n_obs):
        recorder.tool_call(i, "observe", {}, 1, None, {})
        recorder.observation(f"obs-{i}", world.observe())
        recorder.tool_result(i, "observe", {"ok": True}, 0.0, {})
    recorder.close()
    return path.stat().st_size / n_obs / 1e6


def _throughput(rows: list[dict]) -> dict:
    """Write throughput of the default writer's own work (caller side and writer), read and scan
    throughput on its largest episode (the best of a few reads: the first pays for lazy imports)."""
    default = [r for r in rows if r["writer"] == WRITERS[0]]
    counted = [mcap_scan.read(r["path"]) for r in default]
    messages = sum(len(c.messages) for c in counted)
    raw_bytes = sum(len(m.data) for c in counted for m in c.messages)
    written = sum(r["bytes"] for r in default)
    work_s = max(sum(r["caller_s"] - r["gather_s"] + r["background_cpu_s"] for r in default), 1e-9)
    largest = max(default, key=lambda r: r["bytes"])
    episode = read_episode(largest["path"])
    scan_s = best_seconds(lambda: mcap_scan.read(largest["path"]))
    read_s = best_seconds(lambda: read_episode(largest["path"]))
    return {
        "mb_per_episode": round(written / len(default) / 1e6, 3),
        "observations_per_episode": default[0]["observations"],
        "robot_states_per_episode": round(len(episode.sim_states), 1),
        "messages_per_episode": round(messages / len(default)),
        "write_mb_per_s": round(written / 1e6 / work_s, 1),
        "write_uncompressed_mb_per_s": round(raw_bytes / 1e6 / work_s, 1),
        "write_messages_per_s": round(messages / work_s),
        "read_mb_per_s": round(largest["bytes"] / 1e6 / read_s, 1),
        "read_messages_per_s": round(len(episode.contents.messages) / read_s),
        "scan_mb_per_s": round(largest["bytes"] / 1e6 / scan_s, 1),
        "uncompressed_to_file_ratio": round(raw_bytes / written, 2),
    }


@contextmanager
def _work_folder(work_dir: str | Path | None):
    """``work_dir`` (made if need be), or a temporary folder removed afterwards."""
    if work_dir is not None:
        Path(work_dir).mkdir(parents=True, exist_ok=True)
        yield Path(work_dir)
        return
    with tempfile.TemporaryDirectory() as folder:
        yield Path(folder)


def run_logging_bench(
    episodes: int = 10,
    repeats: int = 3,
    seed: int = 0,
    n_objects: int = 5,
    image_size: tuple[int, int] = (320, 240),
    robot: str | None = None,
    out_dir: str | Path | None = None,
    work_dir: str | Path | None = None,
    checkpoint: str | Path | None = None,
    oracle_perception: bool = False,
    state_period: float = ROBOT_STATE_PERIOD,
) -> dict:
    """Logging overhead on realistic episodes: without a recorder, with the writer process
    (the Toolbox's), and with the in-process writer, all in the same run.

    Perception runs MapleGrasp (``checkpoint``, else the installed model, one torch thread)
    unless ``oracle_perception`` or no checkpoint exists: then the ground truth stands in
    and episodes are shorter, so the overhead reads higher. A writer's overhead is the
    median over its runs of (wall with / wall of the same seed's run without − 1), with a
    bootstrap 90 % interval (single episodes vary run to run; ``overhead_fraction_fastest``
    compares the fastest runs). The on-thread figure adds up the time inside recorder calls
    and gathering their arguments; ``background_cpu`` is the writer's CPU off the thread.
    """
    from maple_agent.control.motions import Motions
    from maple_agent.world.world import World

    detector, perception = _detector(checkpoint, oracle_perception)
    with closing(World(robot, image_size=image_size)) as world, _work_folder(work_dir) as folder:
        motions = Motions(world)
        open_recorder(folder / "writer-warm-up.mcap", {}).close()  # the writer process starts once, before the clock
        rows = _run_arms(world, motions, folder, detector, episodes, repeats, seed, n_objects, state_period)
        writers = {writer: _overhead(rows, writer) for writer in WRITERS}
        observation_mb = round(_observation_size(world, folder), 4)  # before the reads, as it always ran
        throughput = _throughput(rows)
        without = [r["wall_s"] for r in rows if r["writer"] == "none"]
        process_ratio = writers["process"]["overhead_fraction"] / max(writers["in-process"]["overhead_fraction"], 1e-9)
        figures = {
            "benchmark": "logging", "episodes": episodes, "repeats": repeats,
            "image_size": list(image_size),
            "objects": n_objects,
            "perception": perception,
            "state_period_s": state_period,
            "writer": WRITERS[0],
            **writers[WRITERS[0]],
            "writers": writers,
            "process_vs_in_process_overhead": round(process_ratio, 3),
            "episode_wall_s_without_median": round(float(np.median(without)), 3),
            "episode_sim_s": round(float(np.mean([r["sim_s"] for r in rows if r["writer"] == WRITERS[0]])), 2),
            "goal_fraction": GOAL_FRACTION,
            "mb_per_episode": throughput.pop("mb_per_episode"),
            "mb_per_observation": observation_mb,
            **throughput,
            "encodings": encoding_figures(world),
        }
        figures["meets_goal"] = bool(figures["overhead_fraction"] <= GOAL_FRACTION
                                     and figures["overhead_fraction_on_thread"] <= GOAL_FRACTION)
    if out_dir is not None:
        write_report(Path(out_dir), figures, rows)
    return figures


# -- the command ----------------------------------------------------------------------------------
def cmd(args: argparse.Namespace) -> int:
    figures = run_logging_bench(
        checkpoint=args.checkpoint, oracle_perception=args.oracle_perception,
        state_period=args.state_period, episodes=args.episodes, repeats=args.repeats, seed=args.seed,
        n_objects=args.objects, image_size=args.image_size, robot=getattr(args, "robot", None), out_dir=args.out
    )
    print(json.dumps(figures, indent=None if args.json else 2))
    return 0
