"""``maple-agent audit`` and ``maple-agent bench logging``: the episode log's command line.

Wire into ``cli.build_parser``::

    from maple_agent.episode.commands import add_audit_commands, add_logging_bench
    add_audit_commands(commands)   # the top-level subparsers
    add_logging_bench(benches)     # the ``bench`` subparsers

Each command sets ``func``, which ``cli.main`` calls with the parsed arguments.
"""

from __future__ import annotations

import argparse
import json
import os
import time
from pathlib import Path

import numpy as np

from maple_agent.episode.recorder import ROBOT_STATE_PERIOD
from maple_agent.errors import MapleAgentError, ToolInputError


# -- audit ----------------------------------------------------------------------------------
def _cmd_audit(args: argparse.Namespace) -> int:
    from maple_agent.episode import mcap_scan
    from maple_agent.episode.export import export_frames
    from maple_agent.episode.reader import read_episode
    from maple_agent.episode.replay import replay
    from maple_agent.episode.report import audit_report, folder_table, format_folder, format_report

    target = Path(args.log)
    if not target.exists():
        raise ToolInputError(f"no episode log or folder at {target}")
    if args.recover:
        if not target.is_file():
            raise ToolInputError("--recover takes one log file, not a folder")
        before = mcap_scan.scan(target)
        if before.complete and not before.problems:
            outcome = {"recovered": False, "file": str(target), "detail": "the log is complete and whole; nothing to recover"}
        else:
            result = mcap_scan.recover(target, _free_name(target, ".recovering"))
            backup = _keep_original(target)
            Path(result.output).replace(target)
            outcome = {
                "recovered": True,
                "file": str(target),
                "original_kept_as": str(backup),
                "messages": result.messages,
                "channels": result.channels,
                "lost": result.problems,
            }
            usual = target.with_name(target.name + ".unfinished")
            if backup != usual:
                outcome["note"] = f"{usual.name} already existed and was left as it is; the original is kept as {backup.name}"
        print(json.dumps(outcome) if args.json else "\n".join(f"{k}: {v}" for k, v in outcome.items()))
        return 0
    if target.is_dir():
        rows = folder_table(target)
        print(json.dumps(rows) if args.json else format_folder(rows))
        return 0
    episode = read_episode(target)
    report = audit_report(episode, checkpoint=args.checkpoint)
    if args.export:
        report["export"] = export_frames(episode, args.export)
    if args.replay:
        report["replay"] = replay(episode, checkpoint=args.checkpoint)
    if args.json:
        print(json.dumps(report, default=str))
    else:
        print(format_report(report))
        if "export" in report:
            export = report["export"]
            sheet = f" and the contact sheet {export['contact_sheet']}" if export["contact_sheet"] else ""
            print(f"\nexported {len(export['frames'])} frames to {args.export}{sheet}")
            for reason in export["skipped"]:
                print(f"  warning: not exported: {reason}")
    failed = any(check["ok"] is False for check in report["checks"])
    failed = failed or ("replay" in report and report["replay"]["match"] is not True)  # incomplete is no pass either
    return 1 if failed else 0


def _free_name(target: Path, suffix: str) -> Path:
    """``target`` + ``suffix``, or + ``suffix.2``, ``.3``… : the first name no file has."""
    for number in range(1, 10_000):
        candidate = target.with_name(target.name + suffix + ("" if number == 1 else f".{number}"))
        if not (candidate.exists() or candidate.is_symlink()):
            return candidate
    raise ToolInputError(f"no free name for {target.name}{suffix} in {target.parent}", hint="Move the old copies away.")


def _keep_original(target: Path) -> Path:
    """Link the original log under a free ``.unfinished`` name (never over an existing file)."""
    while True:
        backup = _free_name(target, ".unfinished")
        try:
            os.link(target, backup)
            return backup
        except FileExistsError:  # taken meanwhile: try the next name
            continue


def add_audit_commands(subparsers: argparse._SubParsersAction) -> argparse.ArgumentParser:
    """``maple-agent audit LOG|DIR [--json] [--export DIR] [--replay] [--recover] [--checkpoint PATH]``."""
    parser = subparsers.add_parser(
        "audit",
        help="read an episode log back: timeline, summary, checks; a folder gives a table of its episodes",
        description="Audit an episode log (MCAP): a timeline of its steps, a summary, integrity and schema checks. "
        "Given a folder, a table of its episodes, newest first. Exit status 1 when a check fails "
        "(or a --replay does not match in full).",
    )
    parser.add_argument("log", metavar="LOG|DIR", help="an episode log (.mcap) or a folder of them (e.g. logs/)")
    parser.add_argument("--json", action="store_true", help="print the same as one JSON document")
    parser.add_argument("--export", metavar="DIR", help="write PNG frames with masks and ranked grasps drawn, and a contact sheet")
    parser.add_argument("--replay", action="store_true", help="rebuild the scene, restore logged states, re-run perception and compare")
    parser.add_argument("--recover", action="store_true", help="rewrite an unfinished or damaged log into an indexed one (original kept as .unfinished)")
    parser.add_argument("--checkpoint", metavar="PATH", help="the model to compare hashes with and replay perception with (default: the installed one)")
    parser.set_defaults(func=_cmd_audit)
    return parser


# -- bench logging -----------------------------------------------------------------------------
class _Probe:
    """Feeds a recorder (or nothing) the way the Toolbox will, and times it."""

    def __init__(self, world, recorder, period: float) -> None:
        self.world, self.recorder, self.period = world, recorder, period
        self.step = 0
        self.next_state = 0.0
        self.gather_seconds = 0.0

    def on_tick(self, world) -> None:
        if self.recorder is None or world.time + 1e-9 < self.next_state:
            return
        start = time.perf_counter()
        self.next_state = world.time + self.period
        args = self.world.snapshot()
        self.gather_seconds += time.perf_counter() - start
        self.recorder.robot_state(*args)

    def run(self, tool: str, args: dict, body, attempt: int = 1, parent: int | None = None):
        step = self.step
        self.step += 1
        schema = {"type": "object", "properties": {k: {} for k in args}}
        if self.recorder is not None:
            self.recorder.tool_call(step, tool, args, attempt, parent, schema)
        start = time.perf_counter()
        try:
            value, result = body()
            result = {"ok": True, **result}
        except MapleAgentError as error:
            value, result = None, {"ok": False, "error": error.to_dict()}
        duration = time.perf_counter() - start
        if self.recorder is not None:
            gather = time.perf_counter()
            args = self.world.snapshot()
            self.gather_seconds += time.perf_counter() - gather
            self.recorder.robot_state(*args)
            self.recorder.tool_result(step, tool, result, duration, {"type": "object"})
        return value, result


def _grasp_2d(view, grasp) -> list[float]:
    centre = grasp.pose.position
    closing = grasp.closing_axis * grasp.width / 2
    (u, v), (u1, v1) = view.project_world(np.stack([centre, centre + closing]))
    theta = float(np.arctan2(-(v1 - v), u1 - u))
    theta = theta - np.pi if theta > np.pi / 2 else theta + np.pi if theta <= -np.pi / 2 else theta
    return [float(u), float(v), theta, float(2 * np.hypot(u1 - u, v1 - v)), 12.0, float(grasp.score)]


def simulate_episode(
    world, motions, seed: int, n_objects: int, make_recorder=None, detector=None, state_period: float = ROBOT_STATE_PERIOD
) -> tuple[dict, object]:
    """One realistic pick: observe, perceive, choose a reachable grasp, grasp, lift, verify,
    place, go home, observe.

    Perception runs ``detector`` (a ``MapleDetector``) on the overhead view when given, and
    logs its mask, quality map and grasps; without one the ground-truth mask and the
    oracle's grasps stand in. Either way the arm executes the oracle's best reachable
    grasp, so the pick does not depend on how well the model is trained.

    ``make_recorder(scene_spec)`` returns the recorder (or None to run without one); the
    episode's wall time includes it. Returns the figures and the (still open) recorder.
    """
    from maple_agent.world.oracle import oracle_grasps

    wall0 = time.perf_counter()
    scene = world.reset(seed=seed, n_objects=n_objects)
    recorder = make_recorder(scene) if make_recorder is not None else None
    probe = _Probe(world, recorder, state_period)
    motions.on_tick = probe.on_tick
    if recorder is not None:
        probe.on_tick(world)  # the settled initial state, so replay can check the rebuild
    rng = np.random.default_rng(seed)
    target = world.ground_truth()[int(rng.integers(n_objects))]
    counter = {"obs": 0}

    def observe():
        observation = world.observe()
        observation_id = f"obs-{counter['obs']}"
        counter["obs"] += 1
        if recorder is not None:
            recorder.observation(observation_id, observation)
        return observation, {"observation_id": observation_id, "cameras": list(observation.views)}

    observation, _ = probe.run("observe", {"cameras": ["overhead", "wrist"]}, observe)
    candidates = oracle_grasps(target, tilt=0.0)
    query = f"the {target.label}"

    def detect():
        view = observation.view("overhead")
        if detector is not None:
            detection = detector.detect(view, query)
            mask, quality = detection.mask, detection.quality
            ranked = [[g.u, g.v, g.theta, g.width, g.height, g.quality] for g in detection.grasps]
        else:
            mask = (view.instance_ids == target.instance_id).astype(np.float32)
            quality = (mask * 0.8).astype(np.float32)
            ranked = [_grasp_2d(view, g) for g in candidates]
        grasps = {"grasps_2d": ranked, "grasps_6d": [{"position": g.pose.position.tolist(), "quat_wxyz": g.pose.quat.tolist(), "width": g.width, "score": g.score} for g in candidates]}
        if recorder is not None:
            recorder.perception("mask-0", "overhead", mask, quality, grasps)
        return None, {"mask_id": "mask-0", "grasps": [{"id": f"g{i}", "quality": r[5]} for i, r in enumerate(ranked)]}

    probe.run("detect_grasp", {"observation_id": "obs-0", "query": query}, detect)

    def choose():
        grasp = next((g for g in candidates if motions.reachable(g)), candidates[0])
        return grasp, {"grasp_id": "g0", "width": grasp.width}

    grasp, _ = probe.run("grasp_6dof", {"mask_id": "mask-0"}, choose)

    def execute():
        report = motions.grasp(grasp)
        return None, {"width": report.width, "holding": report.holding}

    _, grasped = probe.run("execute_grasp", {"grasp_id": "g0"}, execute)
    probe.run("lift", {"height": 0.2}, lambda: (motions.lift(), {"sim_seconds": world.time}))

    def verify():
        left, right = world.finger_contacts()
        body = world.model.body(target.body).id
        return None, {"success": bool(body in left and body in right)}

    probe.run("verify_grasp", {}, verify)
    if grasped.get("ok"):
        place_at = np.array([0.45, -0.25 if target.pose.position[1] > 0 else 0.25, 0.05])
        probe.run("place", {"position": place_at.tolist()}, lambda: (motions.place(place_at), {"placed": True}))
    probe.run("move_home", {}, lambda: (motions.home(), {"home": True}))
    probe.run("observe", {"cameras": ["overhead", "wrist"]}, observe)
    wall = time.perf_counter() - wall0
    motions.on_tick = None
    figures = {"wall_s": wall, "sim_s": world.time, "steps": probe.step, "observations": counter["obs"], "gather_s": probe.gather_seconds}
    return figures, recorder


def _best_seconds(fn, repeats: int = 5) -> float:
    best = float("inf")
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - start)
    return best


def _encoding_figures(world, repeats: int = 10) -> dict:
    """Per-frame cost of the candidate encodings on a rendered frame (what the choice rests on)."""
    import base64
    import warnings

    import cv2

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DeprecationWarning)
        import foxglove.messages as fox

    from maple_agent.episode.recorder import PNG_PARAMS

    view = world.observe(("overhead",)).view("overhead")
    bgr = cv2.cvtColor(view.rgb, cv2.COLOR_RGB2BGR)

    def timed(fn):
        fn()
        start = time.perf_counter()
        for _ in range(repeats):
            out = fn()
        return (time.perf_counter() - start) / repeats * 1000, out

    codecs = {}
    for name, ext, params in (
        ("png-1", ".png", [cv2.IMWRITE_PNG_COMPRESSION, 1]),
        ("png-1 no filter (chosen)", ".png", PNG_PARAMS),
        ("png-6", ".png", [cv2.IMWRITE_PNG_COMPRESSION, 6]),
        ("webp-lossless", ".webp", [cv2.IMWRITE_WEBP_QUALITY, 101]),
        ("jpeg-90", ".jpg", [cv2.IMWRITE_JPEG_QUALITY, 90]),
    ):
        ms, (_, buf) = timed(lambda: cv2.imencode(ext, bgr, params))
        lossless = bool(np.array_equal(cv2.imdecode(buf, cv2.IMREAD_COLOR), bgr))
        codecs[name] = {"encode_ms": round(ms, 3), "kb": round(len(buf) / 1e3, 1), "lossless": lossless}
    _, png = cv2.imencode(".png", bgr, [cv2.IMWRITE_PNG_COMPRESSION, 1])
    png = png.tobytes()
    depth = view.depth.astype("<f4").tobytes()
    h, w = view.depth.shape
    stamp = fox.Timestamp(1, 2)
    image_proto, _ = timed(lambda: fox.CompressedImage(timestamp=stamp, frame_id="overhead", data=png, format="png").encode())
    image_json, _ = timed(lambda: json.dumps({"timestamp": {"sec": 1, "nsec": 2}, "frame_id": "overhead", "data": base64.b64encode(png).decode(), "format": "png"}).encode())
    depth_proto, proto_bytes = timed(lambda: fox.RawImage(timestamp=stamp, frame_id="overhead", width=w, height=h, encoding="32FC1", step=4 * w, data=depth).encode())
    depth_json, json_bytes = timed(
        lambda: json.dumps({"timestamp": {"sec": 1, "nsec": 2}, "frame_id": "overhead", "width": w, "height": h, "encoding": "32FC1", "step": 4 * w, "data": base64.b64encode(depth).decode()}).encode()
    )
    import zstandard

    return {
        "frame": [w, h],
        "rgb_codecs": codecs,
        "compressed_image_encode_ms": {"protobuf": round(image_proto, 4), "json_base64": round(image_json, 4)},
        "depth_raw_image_encode_ms": {"protobuf": round(depth_proto, 4), "json_base64": round(depth_json, 4)},
        "depth_kb": {"protobuf": round(len(proto_bytes) / 1e3, 1), "json_base64": round(len(json_bytes) / 1e3, 1), "protobuf_zstd": round(len(zstandard.compress(proto_bytes)) / 1e3, 1)},
    }


WRITERS = ("process", "in-process")  # the Toolbox's default first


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
        "overhead_fraction_mean": round(float(sum(r["wall_s"] for r in mine) / sum(without[(r["seed"], r["repeat"])] for r in mine) - 1), 4),
        "overhead_pairs": len(ratios),
        "overhead_fraction_fastest": round(sum(best.values()) / sum(best_without.values()) - 1, 4),
        "overhead_fraction_on_thread": round(float(np.mean([r["caller_s"] / r["wall_s"] for r in mine])), 4),
        "recorder_calls_fraction": round(float(np.mean([(r["caller_s"] - r["gather_s"]) / r["wall_s"] for r in mine])), 4),
        "background_cpu_fraction": round(float(np.mean([r["background_cpu_s"] / r["wall_s"] for r in mine])), 4),
        "wall_s_median": round(float(np.median([r["wall_s"] for r in mine])), 3),
    }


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
    as the Toolbox would, unless ``oracle_perception`` or no checkpoint exists: then the
    ground truth stands in and episodes are shorter, so the overhead reads higher.

    Each of ``episodes`` seeds runs ``repeats`` times in each arm, the three back to back in
    rotating order, so drift in machine load favours none. A writer's overhead is the
    median over its runs of (wall with / wall of the same seed's run without − 1), with a
    bootstrap 90 % interval: single episodes here vary by ±10 % run to run, so a comparison
    of a few fastest runs swung between −3 % and +15 % on the same code (still reported, as
    ``overhead_fraction_fastest``). The on-thread figure adds up the time spent inside
    recorder calls and gathering their arguments, which is not noisy; ``background_cpu``
    is the PNG threads' CPU (in-process) or the writer process's (process), which on two
    cores is not free either.
    """
    import tempfile

    from maple_agent.control.motions import Motions
    from maple_agent.episode import mcap_scan
    from maple_agent.episode.reader import read_episode
    from maple_agent.episode.recorder import EpisodeRecorder, new_episode_id, package_versions
    from maple_agent.episode.writer_process import open_recorder
    from maple_agent.world.world import World

    world = World(robot, image_size=image_size)
    motions = Motions(world)
    versions = package_versions()
    detector, perception = None, "oracle (ground-truth mask and grasps)"
    if not oracle_perception:
        from maple_agent.episode.checks import installed_checkpoint

        path = Path(checkpoint) if checkpoint else installed_checkpoint()
        if path is not None and path.is_file():
            import torch

            from maple_agent.perception.detector import MapleDetector

            torch.set_num_threads(1)
            detector = MapleDetector(path)
            perception = f"MapleGrasp {path.name} ({detector.sha256[:12]})"
    own_tmp = tempfile.TemporaryDirectory() if work_dir is None else None
    folder = Path(work_dir) if work_dir is not None else Path(own_tmp.name)
    folder.mkdir(parents=True, exist_ok=True)
    open_recorder(folder / "writer-warm-up.mcap", {}).close()  # the writer process starts once, before the clock
    arms = ("none", *WRITERS)
    rows = []
    try:
        for k in range(episodes):
            episode_seed = seed * 1000 + k
            for repeat in range(repeats):
                turn = (k + repeat) % len(arms)
                for writer in arms[turn:] + arms[:turn]:
                    path = folder / f"{new_episode_id()}-{k}-{repeat}-{writer}.mcap"

                    def make_recorder(scene, path=path, episode_seed=episode_seed, writer=writer):
                        sha = detector.sha256 if detector is not None else None
                        meta = {"episode_id": path.stem, "seed": episode_seed, "scene": scene.to_dict(), "plan": {"task": "pick and place"}, "checkpoint_sha256": sha, "versions": versions}
                        return open_recorder(path, meta, in_process=writer == "in-process")

                    figures, recorder = simulate_episode(world, motions, episode_seed, n_objects, make_recorder if writer != "none" else None, detector, state_period)
                    if recorder is not None:
                        close = time.perf_counter()
                        recorder.close()
                        figures["close_s"] = time.perf_counter() - close
                        figures["wall_s"] += figures["close_s"]
                        figures["caller_s"] = recorder.caller_seconds + figures["gather_s"]
                        figures["background_cpu_s"] = recorder.encoder_cpu_seconds
                        figures["bytes"] = path.stat().st_size
                        figures["path"] = str(path)
                    figures.update(writer=writer, seed=episode_seed, repeat=repeat)
                    rows.append(figures)
        default = [r for r in rows if r["writer"] == WRITERS[0]]
        # Per observation: a log of observations only, divided by their number.
        obs_path = folder / "observations-only.mcap"
        n_obs = 5
        recorder = EpisodeRecorder(obs_path, {"episode_id": "observations-only"})
        for i in range(n_obs):
            recorder.tool_call(i, "observe", {}, 1, None, {})
            recorder.observation(f"obs-{i}", world.observe())
            recorder.tool_result(i, "observe", {"ok": True}, 0.0, {})
        recorder.close()
        # Write throughput: what the writer's own work (caller side and writer process) moved.
        counted = [mcap_scan.read(r["path"]) for r in default]
        messages = sum(len(c.messages) for c in counted)
        raw_bytes = sum(len(m.data) for c in counted for m in c.messages)
        written = sum(r["bytes"] for r in default)
        work_s = sum(r["caller_s"] - r["gather_s"] + r["background_cpu_s"] for r in default)
        # Read throughput on the largest episode, the best of a few reads (the first pays for
        # lazy imports and cold caches: 18 ms against 3-4 ms measured).
        largest = max(default, key=lambda r: r["bytes"])
        episode = read_episode(largest["path"])
        scan_s = _best_seconds(lambda: mcap_scan.read(largest["path"]))
        read_s = _best_seconds(lambda: read_episode(largest["path"]))
        writers = {writer: _overhead(rows, writer) for writer in WRITERS}
        figures = {
            "benchmark": "logging",
            "episodes": episodes,
            "repeats": repeats,
            "image_size": list(image_size),
            "objects": n_objects,
            "perception": perception,
            "state_period_s": state_period,
            "writer": WRITERS[0],
            **writers[WRITERS[0]],
            "writers": writers,
            "process_vs_in_process_overhead": round(writers["process"]["overhead_fraction"] / max(writers["in-process"]["overhead_fraction"], 1e-9), 3),
            "episode_wall_s_without_median": round(float(np.median([r["wall_s"] for r in rows if r["writer"] == "none"])), 3),
            "episode_sim_s": round(float(np.mean([r["sim_s"] for r in default])), 2),
            "goal_fraction": 0.05,
            "mb_per_episode": round(written / len(default) / 1e6, 3),
            "mb_per_observation": round(obs_path.stat().st_size / n_obs / 1e6, 4),
            "observations_per_episode": default[0]["observations"],
            "robot_states_per_episode": round(len(episode.sim_states), 1),
            "messages_per_episode": round(messages / len(default)),
            "write_mb_per_s": round(written / 1e6 / max(work_s, 1e-9), 1),
            "write_uncompressed_mb_per_s": round(raw_bytes / 1e6 / max(work_s, 1e-9), 1),
            "write_messages_per_s": round(messages / max(work_s, 1e-9)),
            "read_mb_per_s": round(largest["bytes"] / 1e6 / read_s, 1),
            "read_messages_per_s": round(len(episode.contents.messages) / read_s),
            "scan_mb_per_s": round(largest["bytes"] / 1e6 / scan_s, 1),
            "uncompressed_to_file_ratio": round(raw_bytes / written, 2),
            "encodings": _encoding_figures(world),
        }
        figures["meets_goal"] = bool(figures["overhead_fraction"] <= 0.05 and figures["overhead_fraction_on_thread"] <= 0.05)
    finally:
        world.close()
        if own_tmp is not None:
            own_tmp.cleanup()
    if out_dir is not None:
        _write_report(Path(out_dir), figures, rows)
    return figures


def _write_report(out_dir: Path, figures: dict, rows: list[dict]) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out_dir.mkdir(parents=True, exist_ok=True)
    for row in rows:
        row.pop("path", None)
    (out_dir / "logging.json").write_text(json.dumps({"figures": figures, "episodes": rows}, indent=2))
    lines = [
        "| seed | repeat | writer | wall s | sim s | steps | on caller's thread s | writer's CPU off the thread s | MB |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        lines.append(
            f"| {r['seed']} | {r['repeat']} | {r['writer']} | {r['wall_s']:.3f} | {r['sim_s']:.2f} | {r['steps']} | "
            f"{r.get('caller_s', 0):.3f} | {r.get('background_cpu_s', 0):.3f} | {r.get('bytes', 0) / 1e6:.3f} |"
        )
    lines += [
        "",
        f"| writer | overhead, median of {figures['overhead_pairs']} pairs (90 % interval) | mean | on the control loop's thread | recorder calls alone | CPU off the thread |",
        "|---|---|---|---|---|---|",
    ]
    for name, w in figures["writers"].items():
        lines.append(
            f"| {name}{' (the Toolbox default)' if name == figures['writer'] else ''} | {w['overhead_fraction'] * 100:.2f} % ({w['overhead_fraction_90ci'][0] * 100:.2f} to "
            f"{w['overhead_fraction_90ci'][1] * 100:.2f} %) | {w['overhead_fraction_mean'] * 100:.2f} % | {w['overhead_fraction_on_thread'] * 100:.2f} % | "
            f"{w['recorder_calls_fraction'] * 100:.2f} % | {w['background_cpu_fraction'] * 100:.2f} % |"
        )
    lines += [
        "",
        f"goal <= 5 %; process / in-process overhead: {figures['process_vs_in_process_overhead']}",
        f"{figures['mb_per_episode']} MB per episode, {figures['mb_per_observation']} MB per observation; "
        f"read {figures['read_mb_per_s']} MB/s ({figures['read_messages_per_s']} messages/s)",
        "",
        "| RGB codec | encode ms | KB | lossless |",
        "|---|---|---|---|",
    ]
    for name, c in figures["encodings"]["rgb_codecs"].items():
        lines.append(f"| {name} | {c['encode_ms']} | {c['kb']} | {c['lossless']} |")
    (out_dir / "logging.md").write_text("\n".join(lines) + "\n")
    fig, (left, right) = plt.subplots(1, 2, figsize=(10, 3.8))
    seeds = sorted({r["seed"] for r in rows})
    x = np.arange(len(seeds))
    for offset, writer, colour in ((-0.27, "none", "tab:grey"), (0.0, "process", "tab:blue"), (0.27, "in-process", "tab:orange")):
        walls = [min(r["wall_s"] for r in rows if r["seed"] == s and r["writer"] == writer) for s in seeds]
        left.bar(x + offset, walls, width=0.27, color=colour, label="without a recorder" if writer == "none" else f"{writer} writer")
    left.set_xticks(x, [str(s) for s in seeds])
    left.set_xlabel("episode seed")
    left.set_ylabel("episode wall s (fastest of repeats)")
    left.set_title(f"{figures['writer']} writer: overhead {figures['overhead_fraction'] * 100:.1f} % (A/B), {figures['overhead_fraction_on_thread'] * 100:.1f} % on thread")
    left.legend()
    codecs = figures["encodings"]["rgb_codecs"]
    right.bar(list(codecs), [c["encode_ms"] for c in codecs.values()], color=["tab:blue" if c["lossless"] else "tab:red" for c in codecs.values()])
    right.set_yscale("log")
    right.tick_params(axis="x", labelrotation=25, labelsize=8)
    right.set_ylabel("ms per frame (log)")
    right.set_title("RGB encode at {}x{} (red: lossy)".format(*figures["encodings"]["frame"]))
    fig.tight_layout()
    fig.savefig(out_dir / "logging.png", dpi=110)
    plt.close(fig)


def _size(text: str) -> tuple[int, int]:
    try:
        w, h = (int(x) for x in text.lower().split("x"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected WIDTHxHEIGHT, e.g. 320x240, got {text!r}") from None
    return w, h


def _cmd_bench_logging(args: argparse.Namespace) -> int:
    figures = run_logging_bench(
        checkpoint=args.checkpoint, oracle_perception=args.oracle_perception,
        state_period=args.state_period, episodes=args.episodes, repeats=args.repeats, seed=args.seed, n_objects=args.objects, image_size=args.image_size, robot=getattr(args, "robot", None), out_dir=args.out
    )
    print(json.dumps(figures, indent=None if args.json else 2))
    return 0


def add_logging_bench(bench_subparsers: argparse._SubParsersAction) -> argparse.ArgumentParser:
    """``maple-agent bench logging [--episodes N] [--seed S] [--objects N] [--image-size WxH] [--out DIR] [--json]``."""
    parser = bench_subparsers.add_parser("logging", help="episode-log overhead, size and throughput (without a recorder, with the writer process, in process)")
    parser.add_argument("--episodes", type=int, default=10, help="episode seeds (each run without a recorder and with each writer)")
    parser.add_argument("--repeats", type=int, default=3, help="back-to-back runs of each seed in each arm")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--objects", type=int, default=5, help="objects on the table")
    parser.add_argument("--image-size", type=_size, default=(320, 240), metavar="WxH", help="camera resolution")
    parser.add_argument("--checkpoint", metavar="PATH", help="MapleGrasp weights for the perception step (default: the installed model)")
    parser.add_argument("--state-period", type=float, default=ROBOT_STATE_PERIOD, metavar="S", help="sim seconds between joint states (the Toolbox's rate by default)")
    parser.add_argument("--oracle-perception", action="store_true", help="ground truth instead of the network (shorter episodes)")
    parser.add_argument("--out", default="bench_out", help="folder for logging.json, logging.md and logging.png")
    parser.add_argument("--json", action="store_true", help="print the figures as one line of JSON")
    parser.set_defaults(func=_cmd_bench_logging)
    return parser


__all__ = ["add_audit_commands", "add_logging_bench", "run_logging_bench", "simulate_episode"]
