"""Replay: rebuild an episode's scene from its logged seed and scene spec, restore each
observation's logged sim state and re-render it, and re-run perception on the logged frames.

A replay that could compare only part of the episode is never a match: ``match`` is None
then, so a log that cannot show what perception saw never passes for one that did.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from maple_agent.episode.checks import installed_checkpoint
from maple_agent.episode.logged import Episode, ObservationRecord, PerceptionRecord, SimState, grasps_2d
from maple_agent.perception.metrics import angle_difference, mask_iou

RGB_TOLERANCE = 2  # levels; replayed frames vs logged ones
DEPTH_TOLERANCE_M = 1e-3
PIXELS_SAME = 0.995  # fraction of pixels within tolerance for a replayed frame to match


def replay(episode: Episode, checkpoint: str | Path | None = None, render: bool = True,
           threads: int | None = 1) -> dict:
    """Rebuild the scene from the logged seed and scene spec, restore the logged sim states
    and re-render each observation, and re-run perception on the logged frames.

    ``match`` is True when every comparison that could run matched and every observation's
    own state was restored, False when one did not match, None when nothing could be
    compared or some observation's state could not be restored (``states_restored`` of
    ``states_needed``; ``unrestored`` names them). ``notes`` says what was compared and how.
    """
    verdicts: list[bool] = []
    report: dict = {"states": [], "perception": [], "notes": [], "states_needed": len(episode.observations),
                    "states_restored": 0, "unrestored": []}
    _replay_states(episode, render, report, verdicts)
    unrestored = report["unrestored"]
    if unrestored:
        report["notes"].append(f"could not restore the state {len(unrestored)} of {len(episode.observations)} "
                               "observations were taken in "
                               f"({', '.join(unrestored[:10])}): replay cannot show what perception saw there")
    _replay_perception(episode, checkpoint, threads, report, verdicts)
    if not verdicts or (all(verdicts) and unrestored):
        report["match"] = None  # nothing compared, or not all of it: never a MATCH
    else:
        report["match"] = all(verdicts)
    return report


# -- states ------------------------------------------------------------------------------------
def _replay_states(episode: Episode, render: bool, report: dict, verdicts: list[bool]) -> None:
    """Rebuild the scene, then restore and (``render``) re-render every observation's state."""
    notes = report["notes"]
    scene_dict = episode.meta.get("scene") or episode.meta.get("scene_spec")
    seed = episode.meta.get("seed")
    if scene_dict is None or seed is None:
        notes.append("the log has no seed or scene spec: the scene cannot be rebuilt")
        report["unrestored"].extend(o.observation_id for o in episode.observations)
        return
    from maple_agent.world.scene import SceneSpec
    from maple_agent.world.world import World

    world = World(image_size=_image_size(episode))
    try:
        world.reset(int(seed), scene=SceneSpec.from_dict(scene_dict))
        expected = world.sim_state().size
        notes.append(f"scene rebuilt from seed {seed}: {len(world.scene.objects)} objects, state size {expected}")
        _compare_initial_state(episode, world, expected, notes, verdicts)
        for record in episode.observations:
            entry = _restore(episode, world, record, expected, render, verdicts)
            if "note" in entry:
                report["unrestored"].append(record.observation_id)
            else:
                report["states_restored"] += 1
            report["states"].append(entry)
        if render:
            _note_rendering(report, len(episode.observations))
    finally:
        world.close()


def _image_size(episode: Episode) -> tuple[int, int]:
    if not episode.observations:
        return (320, 240)
    first = episode.observations[0]
    intrinsics = first.intrinsics[first.cameras[0]]
    return int(intrinsics["width"]), int(intrinsics["height"])


def _compare_initial_state(episode: Episode, world, expected: int, notes: list[str], verdicts: list[bool]) -> None:
    first = episode.sim_states[0] if episode.sim_states else None
    if first is not None and abs(first.sim_time - world.time) < 1e-9 and first.state.size == expected:
        gap = float(np.max(np.abs(world.sim_state() - first.state)))
        verdicts.append(gap == 0.0)
        notes.append(f"rebuilt initial state vs the first logged one: max |Δ| = {gap:.3g}")


def _state_at(episode: Episode, log_time: int) -> SimState | None:
    earlier = [s for s in episode.sim_states if s.log_time <= log_time]
    return earlier[-1] if earlier else None


def _restore(episode: Episode, world, record: ObservationRecord, expected: int, render: bool,
             verdicts: list[bool]) -> dict:
    """One observation's entry: its state restored (a ``note`` says why not, or not exactly) and re-rendered."""
    state = _state_at(episode, record.log_time)
    entry: dict = {"observation_id": record.observation_id, "state_sim_time": None if state is None else state.sim_time,
                   "obs_sim_time": record.time}
    if state is None:
        entry["note"] = "no sim state logged before this observation"
        return entry
    if state.state.size != expected:
        entry["note"] = (f"logged state has {state.state.size} numbers, this model needs {expected} (another scene or "
                         "MuJoCo version)")
        verdicts.append(False)
        return entry
    world.restore_state(state.state)
    if abs(state.sim_time - record.time) > 1e-9:
        entry["note"] = (f"nearest logged state is at sim time {state.sim_time:.3f} s, the observation at "
                         f"{record.time:.3f} s")
    if render:
        rendered = world.observe(tuple(record.cameras))
        for camera in record.cameras:
            logged = episode.view(record.observation_id, camera)
            rgb_gap = np.abs(rendered.views[camera].rgb.astype(np.int16) - logged.rgb.astype(np.int16)).max(axis=2)
            depth_gap = np.abs(rendered.views[camera].depth - logged.depth)
            entry[camera] = {
                "rgb_max_abs_diff": int(rgb_gap.max()),
                "rgb_pixels_same": round(float((rgb_gap <= RGB_TOLERANCE).mean()), 6),
                "depth_pixels_same": round(float((depth_gap <= DEPTH_TOLERANCE_M).mean()), 6),
            }
            if "note" not in entry:
                pixels_same = min(entry[camera]["rgb_pixels_same"], entry[camera]["depth_pixels_same"])
                verdicts.append(pixels_same >= PIXELS_SAME)
    return entry


def _note_rendering(report: dict, observations: int) -> None:
    same = [min(v["rgb_pixels_same"], v["depth_pixels_same"])
            for e in report["states"] if "note" not in e for v in e.values() if isinstance(v, dict)]
    if same:
        report["notes"].append(
            f"restored {report['states_restored']} of {observations} observations' logged states and re-rendered: at "
            "worst "
            f"{min(same) * 100:.3f} % of pixels within {RGB_TOLERANCE} RGB levels and {DEPTH_TOLERANCE_M * 1000:.0f} "
            "mm (a frame shows "
            "the kinematics of the start of MuJoCo's last step, a restored state its end: moving edges may shift a "
            "pixel)"
        )


# -- perception ----------------------------------------------------------------------------------
def _replay_perception(episode: Episode, checkpoint: str | Path | None, threads: int | None, report: dict,
                       verdicts: list[bool]) -> None:
    """Re-run MapleGrasp on every logged frame it saw and compare masks and top grasps."""
    notes = report["notes"]
    path = Path(checkpoint) if checkpoint else installed_checkpoint()
    if path is None or not path.is_file():
        notes.append("no checkpoint: perception not re-run (pass --checkpoint or install the shipped model)")
        return
    if not episode.perceptions:
        notes.append("the episode has no perception results to compare")
        return
    import torch

    from maple_agent.perception.detector import MapleDetector

    if threads:
        torch.set_num_threads(threads)
    detector = MapleDetector(path)
    logged_sha = episode.meta.get("checkpoint_sha256")
    if logged_sha and logged_sha != detector.sha256:
        notes.append(f"warning: replaying with {path.name} ({detector.sha256[:12]}…), the episode ran "
                     f"{logged_sha[:12]}…")
    for perception in episode.perceptions:
        entry = _rerun(episode, detector, perception)
        if "match" in entry:
            verdicts.append(entry["match"])
        report["perception"].append(entry)
    compared = [e for e in report["perception"] if "match" in e]
    notes.append(f"re-ran perception on {len(compared)} logged frames with {path.name}: "
                 f"{sum(e['match'] for e in compared)} match")
    for e in compared:
        if not e["match"]:
            moved = (f", top grasp moved {e['top_grasp_shift_px']} px / {e['top_grasp_turn_rad']} rad"
                     if "top_grasp_shift_px" in e else "")
            notes.append(f"  {e['mask_id']} (step {e['step']}, '{e['query']}'): mask IoU {e['mask_iou']}{moved}")


def _rerun(episode: Episode, detector, perception: PerceptionRecord) -> dict:
    """One logged mask against MapleGrasp's on the same frame: ``match`` unless it was skipped (``note``)."""
    entry: dict = {"mask_id": perception.mask_id, "step": perception.step}
    record = episode.observation_of(perception)
    if not perception.query or record is None:
        entry["note"] = "no query or observation recorded for this mask: skipped"
        return entry
    source = perception.grasps.source or "maplegrasp"
    if source != "maplegrasp":
        entry["note"] = f"mask from the {source} source: replay re-runs MapleGrasp alone; skipped"
        return entry
    view = episode.view(record.observation_id, perception.camera)
    logged_grasps = grasps_2d(perception.grasps)
    detection = detector.detect(view, perception.query, k=max(1, len(logged_grasps) or 5))
    logged_mask = episode.mask(perception)
    iou = mask_iou(detection.mask, logged_mask)
    entry.update({"query": perception.query, "observation_id": record.observation_id, "mask_iou": round(iou, 4),
                  "mask_max_abs_diff": round(float(np.max(np.abs(detection.mask - logged_mask))), 4)})
    same = iou >= 0.99
    if logged_grasps and detection.grasps:
        g0, r0 = logged_grasps[0], detection.grasps[0]
        shift = float(np.hypot(g0.u - r0.u, g0.v - r0.v))
        turn = angle_difference(g0.theta, r0.theta)
        entry.update({"top_grasp_shift_px": round(shift, 3), "top_grasp_turn_rad": round(turn, 5)})
        same = same and shift <= 1.0 and turn <= 1e-2
    elif logged_grasps or detection.grasps:
        same = False
    entry["match"] = bool(same)
    return entry
