"""Episode logs: write one, read it back, kill one mid-episode, damage one, export, replay.

A user's day: the robot ran, something went wrong on the third attempt, and days later
``maple-agent audit`` must say what it saw and decided from the one MCAP file.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import cv2
import numpy as np
import pytest

from maple_agent.cli import build_parser
from maple_agent.episode import mcap_scan
from maple_agent.episode.checks import run_checks
from maple_agent.episode.encoding import inline_refs
from maple_agent.episode.export import export_frames
from maple_agent.episode.feeding import episode_path, new_episode_id, safe_episode_id
from maple_agent.episode.logged import grasps_2d
from maple_agent.episode.protobuf import decode_protobuf
from maple_agent.episode.reader import read_episode
from maple_agent.episode.recorder import EpisodeRecorder, RecorderError
from maple_agent.episode.replay import replay
from maple_agent.episode.writer_process import ProcessRecorder, WriterProcess, open_recorder
from maple_agent.errors import MapleAgentError, ToolInputError
from maple_agent.types import CameraIntrinsics, CameraView, Observation, Pose

REPO = Path(__file__).resolve().parents[1]

# Required fields of Foxglove's published JSON schemas (foxglove-sdk, schemas/jsonschema/*.json),
# nested where a field is itself a message. Protobuf spells a Timestamp's sec/nsec seconds/nanos.
FOXGLOVE_REQUIRED = {
    "foxglove.CompressedImage": ["timestamp", "frame_id", "data", "format"],
    "foxglove.RawImage": ["timestamp", "frame_id", "width", "height", "encoding", "step", "data"],
    "foxglove.CameraCalibration": ["timestamp", "frame_id", "width", "height", "distortion_model", "D", "K", "R", "P"],
    "foxglove.FrameTransforms": ["transforms"],
    "foxglove.FrameTransform": ["timestamp", "parent_frame_id", "child_frame_id", "translation", "rotation"],
    "foxglove.Vector3": ["x", "y", "z"],
    "foxglove.Quaternion": ["x", "y", "z", "w"],
    "foxglove.Log": ["timestamp", "level", "message", "name", "file", "line"],
    "google.protobuf.Timestamp": ["seconds", "nanos"],  # Foxglove's time: sec, nsec
}
# Fields whose value must not be empty for the message to mean anything.
NON_EMPTY = {"frame_id", "data", "format", "encoding", "width", "height", "step", "K", "P", "R", "transforms",
             "parent_frame_id", "child_frame_id", "message", "distortion_model"}

TOOL_SCHEMA = {
    "type": "object",
    "properties": {"observation_id": {"type": "string"}, "query": {"type": "string"},
                   "grasp": {"$ref": "#/$defs/GraspRef"}},
    "$defs": {"GraspRef": {"type": "object", "properties": {"id": {"type": "string"}}, "required": ["id"]}},
}
RESULT_SCHEMA = {"type": "object", "properties": {"ok": {"type": "boolean"}}}


# -- a synthetic episode -----------------------------------------------------------------------
def synthetic_view(name: str, shift: int = 0) -> CameraView:
    """A 160x120 tabletop: grey table, two coloured boxes, depth plane with the boxes raised."""
    h, w = 120, 160
    rgb = np.full((h, w, 3), (150, 130, 110), np.uint8)
    ids = np.zeros((h, w), np.int32)
    depth = np.full((h, w), 0.9, np.float32)
    for k, (u, v, colour) in enumerate(((40 + shift, 50, (200, 30, 30)), (110, 70, (30, 60, 200))), start=1):
        rgb[v - 12 : v + 12, u - 10 : u + 10] = colour
        ids[v - 12 : v + 12, u - 10 : u + 10] = k
        depth[v - 12 : v + 12, u - 10 : u + 10] = 0.85
    intrinsics = CameraIntrinsics(w, h, 200.0, 200.0, (w - 1) / 2, (h - 1) / 2)
    return CameraView(name, rgb, depth, ids, intrinsics,
                      Pose(np.array([0.53, 0.0, 0.9]), np.array([0.0, 0.7071, 0.7071, 0.0])))


def synthetic_observation(t: float, shift: int = 0) -> Observation:
    return Observation(t, {"overhead": synthetic_view("overhead", shift), "wrist": synthetic_view("wrist", -shift)},
                       np.linspace(-1, 1, 7), 0.08)


SCENE = {"split": "seen", "seed": 7, "objects": []}
META = {"episode_id": "ep-test", "seed": 7, "scene": SCENE, "plan": {"task": "pick the red box"},
        "checkpoint_sha256": None, "versions": {"test": "1"}}
# the tools' annotations as the registry declares them (tools/*.json)
_READS = {"reads_only": True, "moves_robot": False, "changes_world": False}
_MOVES = {"reads_only": False, "moves_robot": True, "changes_world": True}
ANNOTATIONS = {"observe": _READS, "detect_grasp": _READS, "execute_grasp": _MOVES, "verify_grasp": _READS}


def run_synthetic_episode(recorder: EpisodeRecorder) -> list[dict]:
    """observe, detect, a failing grasp, its retry, verify. Returns what each step logged."""
    steps = []
    rng = np.random.default_rng(0)

    def step(number, tool, args, body, attempt=1, parent=None, duration=0.01):
        recorder.tool_call(number, tool, args, attempt, parent, TOOL_SCHEMA, ANNOTATIONS[tool])
        result = body()
        recorder.tool_result(number, tool, result, duration, RESULT_SCHEMA)
        steps.append({"step": number, "tool": tool, "args": args, "attempt": attempt, "parent": parent,
                      "result": result, "duration_s": duration})

    def observe():
        recorder.observation("obs-0", synthetic_observation(0.6))
        return {"ok": True, "observation_id": "obs-0"}

    def detect():
        mask = np.zeros((120, 160), np.float32)
        mask[38:62, 30:50] = 0.97
        quality = (mask * 0.8).astype(np.float32)
        rows = [[40.0, 50.0, 0.0, 30.0, 8.0, 0.9], [40.0, 48.0, 0.3, 28.0, 8.0, 0.7]]
        grasps = {"ranked_2d": [dict(zip(("u", "v", "theta", "width", "height", "quality"), row), rank=i)
                                for i, row in enumerate(rows)],
                  "grasps_6d": [{"position": [0.4, 0.1, 0.03], "quat_wxyz": [0, 1, 0, 0], "width": 0.04, "score": 0.9}]}
        # the mask's own query and observation
        recorder.perception("mask-0", "overhead", mask, quality, grasps, "the red box", "obs-0")
        return {"ok": True, "mask_id": "mask-0", "grasps": [{"id": "g0"}, {"id": "g1"}]}

    def motion(ok):
        def body():
            for k in range(6):
                joints = {f"joint{i}": float(np.sin(k + i)) for i in range(1, 8)}
                frames = {"tcp": Pose(np.array([0.4, 0.1, 0.3 - 0.02 * k])),
                          "object1": (np.array([0.4, 0.1, 0.03]), np.array([1.0, 0, 0, 0]))}
                recorder.robot_state(0.6 + 0.05 * (k + 1) + 0.3 * len(steps), joints, frames, rng.random(64))
            if ok:
                return {"ok": True, "holding": True}
            recorder.log("warning", "fingers closed on nothing")
            return {"ok": False,
                    "error": {"kind": "grasp_failed", "message": "jaw closed to 0.0 mm",
                              "hint": "Try the next-ranked grasp."}}

        return body

    step(0, "observe", {"cameras": ["overhead", "wrist"]}, observe, duration=0.02)
    step(1, "detect_grasp", {"observation_id": "obs-0", "query": "the red box"}, detect, duration=0.05)
    step(2, "execute_grasp", {"grasp": {"id": "g0"}}, motion(False), duration=0.4)
    step(3, "execute_grasp", {"grasp": {"id": "g1"}}, motion(True), attempt=2, parent=2, duration=0.5)
    step(4, "verify_grasp", {}, lambda: {"ok": True, "success": True}, duration=0.001)
    return steps


WRITERS = ["process", "in-process"]


@pytest.fixture(params=WRITERS)
def episode_file(tmp_path, request) -> tuple[Path, list[dict]]:
    """The synthetic episode written by each writer: both must give the same log."""
    path = tmp_path / "ep-test.mcap"
    with open_recorder(path, META, in_process=request.param == "in-process") as recorder:
        written = run_synthetic_episode(recorder)
    return path, written


# -- write, read back --------------------------------------------------------------------------
def test_episode_reads_back_step_for_step(episode_file):
    path, written = episode_file
    episode = read_episode(path)
    assert len(episode.steps) == len(written)
    for step, expected in zip(episode.steps, written):
        result = expected["result"]
        assert ((step.step, step.tool, step.attempt, step.parent, step.args)
                == (expected["step"], expected["tool"], expected["attempt"], expected["parent"], expected["args"]))
        assert step.ok == result["ok"] and step.result == result and step.duration_s == expected["duration_s"]
        assert step.error == result.get("error")
        assert step.finished_at >= step.called_at
    summary = episode.summary()
    assert summary["task"] == "pick the red box" and summary["success"] is True and summary["attempts"] == 2
    assert summary["retries"] == [{"step": 3, "tool": "execute_grasp", "attempt": 2, "after_step": 2,
                                   "why": "step 2 execute_grasp: grasp_failed: jaw closed to 0.0 mm"}]
    # categories from the tools' logged annotations: verify_grasp reads only, so it counts as perception
    assert summary["perception_s"] == pytest.approx(0.071) and summary["motion_s"] == pytest.approx(0.9)
    assert [line.message for line in episode.logs if line.level == "warning"][0] == "fingers closed on nothing"

    # Images come back exactly (PNG and raw float32 are lossless); the mask to 1/255.
    sent = synthetic_observation(0.6)
    for camera in ("overhead", "wrist"):
        view = episode.view("obs-0", camera)
        assert np.array_equal(view.rgb, sent.views[camera].rgb)
        assert np.array_equal(view.depth, sent.views[camera].depth)
        assert np.array_equal(view.instance_ids, sent.views[camera].instance_ids)
        assert view.intrinsics == sent.views[camera].intrinsics
    (perception,) = episode.perceptions
    assert perception.query == "the red box" and perception.observation_id == "obs-0" and perception.step == 1
    assert episode.mask(perception)[50, 40] == pytest.approx(0.97, abs=1 / 255)
    assert episode.quality(perception)[50, 40] == pytest.approx(0.97 * 0.8)
    assert [g.u for g in grasps_2d(perception.grasps)] == [40.0, 40.0]
    assert len(episode.sim_states) >= 2 and episode.sim_states[0].state.shape == (64,)

    checks = {c["name"]: c for c in run_checks(episode)}
    assert all(c["ok"] is not False for c in checks.values()), checks
    assert checks["checkpoint hash matches the installed model"]["ok"] is None  # none logged

    # The official reader agrees on what is in the file.
    from mcap.reader import make_reader

    with open(path, "rb") as stream:
        assert sum(1 for _ in make_reader(stream).iter_messages()) == episode.scan.messages


def test_tool_schemas_are_registered_without_ref(episode_file):
    path, _ = episode_file
    episode = read_episode(path)
    recorded = episode.tool_schemas[("detect_grasp", "call")]
    assert "$ref" not in json.dumps(recorded) and recorded["properties"]["grasp"]["required"] == ["id"]
    contents = episode.contents
    for channel in contents.channels.values():
        schema = contents.schemas[channel.schema_id]
        if schema.encoding == "jsonschema":
            assert "\"$ref\"" not in schema.data.decode()
    assert inline_refs({"a": {"$ref": "#/$defs/B"}, "$defs": {"B": {"type": "integer"}}}) == {"a": {"type": "integer"}}


def _check_required(message, problems: list[str], where: str) -> None:
    descriptor = message.DESCRIPTOR
    required = FOXGLOVE_REQUIRED.get(descriptor.full_name)
    if required is None:
        problems.append(f"{where}: no required-field list for {descriptor.full_name}")
        return
    fields = descriptor.fields_by_name
    for name in required:
        if name not in fields:
            problems.append(f"{where}: {descriptor.full_name} lacks the field {name}")
            continue
        field = fields[name]
        value = getattr(message, name)
        repeated = field.is_repeated if hasattr(field, "is_repeated") else field.label == field.LABEL_REPEATED
        if field.message_type is not None and not repeated:
            if not message.HasField(name):
                problems.append(f"{where}: {name} is not set")
            else:
                _check_required(value, problems, f"{where}.{name}")
        elif name in NON_EMPTY and not value:
            problems.append(f"{where}: {name} is empty")
        elif field.message_type is not None:  # repeated messages
            for k, item in enumerate(value):
                _check_required(item, problems, f"{where}.{name}[{k}]")


def test_foxglove_topics_carry_the_required_fields(episode_file):
    path, _ = episode_file
    contents = mcap_scan.read(path)
    problems: list[str] = []
    seen = set()
    for message in contents.messages:
        channel = contents.channels[message.channel_id]
        schema = contents.schemas[channel.schema_id]
        if channel.message_encoding != "protobuf":
            assert channel.message_encoding == "json" and schema.encoding == "jsonschema", channel.topic
            continue
        assert schema.name.startswith("foxglove.") and schema.encoding == "protobuf"
        seen.add((channel.topic, schema.name))
        _check_required(decode_protobuf(schema, message.data), problems, channel.topic)
    assert not problems, problems[:10]
    assert {
        ("/camera/overhead/image", "foxglove.CompressedImage"),
        ("/camera/overhead/depth", "foxglove.RawImage"),
        ("/camera/overhead/calibration", "foxglove.CameraCalibration"),
        ("/perception/mask", "foxglove.RawImage"),
        ("/perception/quality", "foxglove.RawImage"),
        ("/tf", "foxglove.FrameTransforms"),
        ("/log", "foxglove.Log"),
    } <= seen
    depth = [m for m in contents.messages if contents.topic(m) == "/camera/overhead/depth"][0]
    decoded = decode_protobuf(contents.schemas[contents.channels[depth.channel_id].schema_id], depth.data)
    assert decoded.encoding == "32FC1" and decoded.step == 4 * decoded.width


# -- a killed process ------------------------------------------------------------------------------
KILLED_EPISODE = """
import sys, time
import numpy as np
sys.path.insert(0, {tests!r})
from test_episode import synthetic_observation
from maple_agent.episode.writer_process import open_recorder
recorder = open_recorder({path!r}, {{"episode_id": "killed", "seed": 1}}, in_process={in_process!r})
print(getattr(recorder, "writer_pid", 0), flush=True)
for step in range(200):
    recorder.tool_call(step, "observe", {{"n": step}}, 1, None, {{"type": "object"}})
    recorder.observation(f"obs-{{step}}", synthetic_observation(0.1 * step, shift=step % 5))
    recorder.robot_state(0.1 * step, {{"joint1": 0.1 * step}}, {{}}, np.full(32, float(step)))
    recorder.tool_result(step, "observe", {{"ok": True, "observation_id": f"obs-{{step}}"}}, 0.001,
                         {{"type": "object"}})
    print(step, flush=True)
    time.sleep(0.02)
"""


def _wait_for_exit(pid: int, timeout_s: float = 30.0) -> None:
    """Until ``pid`` is gone (or a zombie: an orphan's reaper may be slow)."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        try:
            state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
        except (FileNotFoundError, ProcessLookupError, IndexError):
            return
        if state in ("Z", "X"):
            return
        time.sleep(0.05)
    raise AssertionError(f"process {pid} still running after {timeout_s} s")


@pytest.mark.parametrize("writer", WRITERS)
def test_sigkilled_episode_keeps_every_finished_step(tmp_path, writer):
    path = tmp_path / "killed.mcap"
    script = KILLED_EPISODE.format(tests=str(Path(__file__).parent), path=str(path), in_process=writer == "in-process")
    process = subprocess.Popen([sys.executable, "-c", script], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                               text=True, cwd=REPO)
    writer_pid = int(process.stdout.readline() or 0)
    printed = []
    deadline = time.monotonic() + 60
    while len(printed) < 6 and time.monotonic() < deadline:
        line = process.stdout.readline()
        if not line:
            break
        printed.append(int(line))
    process.send_signal(signal.SIGKILL)
    process.wait(timeout=10)
    assert len(printed) >= 6, process.stderr.read()
    if writer_pid:  # the writer process outlives its caller and writes what the pipe held
        _wait_for_exit(writer_pid)

    episode = read_episode(path)
    logged = [s.step for s in episode.steps]
    assert set(printed) <= set(logged) <= set(printed) | {max(printed) + 1}
    assert all(s.finished and s.ok for s in episode.steps if s.step in printed)  # the step in flight may be half there
    assert {o.observation_id for o in episode.observations} >= {f"obs-{n}" for n in printed}
    assert np.array_equal(episode.view(f"obs-{printed[-1]}", "overhead").rgb,
                          synthetic_observation(0, shift=printed[-1] % 5).views["overhead"].rgb)
    scan = episode.scan
    assert not scan.complete and any("never closed" in p for p in scan.problems)
    if writer_pid:
        assert "without closing its log" in episode.logs[-1].message and episode.logs[-1].level == "error"
    assert next(c for c in run_checks(episode) if c["name"] == "log file is whole")["ok"] is False

    # audit recover --in-place turns it into an indexed, finished file with the same steps.
    args = build_parser().parse_args(["audit", "recover", str(path), "--in-place", "--json"])
    assert args.func(args) == 0
    assert path.with_name(path.name + ".unfinished").is_file()
    recovered = read_episode(path)
    assert recovered.scan.ok and recovered.scan.summary and [s.step for s in recovered.steps] == logged
    from mcap.reader import make_reader

    with open(path, "rb") as stream:
        assert make_reader(stream).get_summary().statistics.message_count == recovered.scan.messages


# -- damaged files ------------------------------------------------------------------------------------
def test_a_corrupt_chunk_is_skipped_and_named(episode_file, tmp_path):
    path, written = episode_file
    contents = mcap_scan.read(path)
    result_of_step_2 = next(m for m in contents.messages
                            if contents.topic(m) == "/tool/result" and json.loads(m.data)["step"] == 2)
    data = bytearray(path.read_bytes())
    for k in range(60, 90):  # inside the chunk's compressed records
        data[result_of_step_2.offset + k] ^= 0xFF
    broken = tmp_path / "corrupt.mcap"
    broken.write_bytes(bytes(data))

    episode = read_episode(broken)
    scan = episode.scan
    assert len(scan.damaged_chunks) == 1 and scan.damaged_chunks[0]["offset"] == result_of_step_2.offset
    assert any("CRC" in p or "decompress" in p for p in scan.problems)
    steps = {s.step: s for s in episode.steps}
    assert 2 not in steps or not steps[2].finished  # the damaged chunk held step 2's call and result
    assert all(steps[n].ok == written[n]["result"]["ok"] for n in (0, 1, 3, 4))  # the rest reads on
    assert next(c for c in run_checks(episode) if c["name"] == "log file is whole")["ok"] is False


def test_a_truncated_file_reads_as_far_as_it_is_whole(episode_file, tmp_path):
    path, _ = episode_file
    contents = mcap_scan.read(path)
    cut_inside = next(m for m in contents.messages
                      if contents.topic(m) == "/tool/call" and json.loads(m.data)["step"] == 3).offset + 50
    truncated = tmp_path / "truncated.mcap"
    truncated.write_bytes(path.read_bytes()[:cut_inside])
    episode = read_episode(truncated)
    assert [s.step for s in episode.steps if s.finished] == [0, 1, 2]
    scan = episode.scan
    assert scan.truncated_at is not None and not scan.complete
    assert any(f"ends at byte {cut_inside}" in p for p in scan.problems)
    assert len(episode.observations) == 1 and len(episode.perceptions) == 1


def test_a_file_that_is_not_mcap_gets_a_clear_error(tmp_path):
    text = tmp_path / "notes.mcap"
    text.write_text("these are not the logs you are looking for\n")
    with pytest.raises(mcap_scan.NotMcapError, match="not an MCAP log") as caught:
        read_episode(text)
    assert caught.value.kind == "not_mcap" and isinstance(caught.value, MapleAgentError)
    (tmp_path / "empty.mcap").write_bytes(b"")
    with pytest.raises(mcap_scan.NotMcapError, match="empty"):
        mcap_scan.scan(tmp_path / "empty.mcap")


# -- export -------------------------------------------------------------------------------------
def test_exported_frames_show_the_mask_and_grasps(episode_file, tmp_path):
    path, _ = episode_file
    episode = read_episode(path)
    out = export_frames(episode, tmp_path / "frames")
    frames = [Path(p) for p in out["frames"]]
    assert len(frames) == 3 and all(p.is_file() for p in frames) and Path(out["contact_sheet"]).is_file()
    masked = next(p for p in frames if "mask" in p.name)
    drawn = cv2.cvtColor(cv2.imread(str(masked)), cv2.COLOR_BGR2RGB)
    raw = episode.view("obs-0", "overhead").rgb
    body = drawn[drawn.shape[0] - raw.shape[0] :]  # below the caption band
    assert body.shape == raw.shape
    inside = np.zeros(raw.shape[:2], bool)
    inside[41:59, 33:47] = True  # within the mask, away from its outline
    differs = np.any(body != raw, axis=2)
    assert differs[inside].mean() > 0.95
    far = np.zeros(raw.shape[:2], bool)
    far[90:115, 5:25] = True  # table far from mask and grasps
    assert not differs[far].any()
    sheet = cv2.imread(out["contact_sheet"])
    assert sheet.shape[1] == 4 * 320


# -- ids, folder table, CLI ------------------------------------------------------------------------
def test_episode_ids_never_leave_the_log_folder(tmp_path):
    assert safe_episode_id("pick-red-can_01") == "pick-red-can_01"
    assert safe_episode_id("run-3.mcap") == "run-3"
    for bad in ("../escape", "/etc/passwd", "a/b", "a\\b", "", ".", "..", ".hidden", "x\x00y", "a..b", "run.3",
                "x" * 65, 5):
        with pytest.raises(ToolInputError):
            safe_episode_id(bad)
    assert episode_path(tmp_path, "ok-1").parent == tmp_path.resolve()
    assert safe_episode_id(new_episode_id())


def test_audit_cli_on_a_folder_and_a_file(tmp_path, capsys):
    for number in range(2):
        with EpisodeRecorder(tmp_path / f"ep-{number}.mcap", {**META, "episode_id": f"ep-{number}"}) as recorder:
            run_synthetic_episode(recorder)
        time.sleep(0.01)
    parser = build_parser()
    args = parser.parse_args(["audit", "show", str(tmp_path), "--json"])
    assert args.func(args) == 0
    rows = json.loads(capsys.readouterr().out)
    assert [r["episode_id"] for r in rows] == ["ep-1", "ep-0"]  # newest first
    assert rows[0]["success"] is True and rows[0]["attempts"] == 2 and rows[0]["task"] == "pick the red box"
    args = parser.parse_args(["audit", "show", str(tmp_path / "ep-0.mcap")])
    assert args.func(args) == 0
    text = capsys.readouterr().out
    assert "execute_grasp" in text and "retry: step 3" in text and "[PASS] every call has a result" in text
    args = parser.parse_args(["audit", "export", str(tmp_path / "ep-0.mcap"), str(tmp_path / "x"), "--json"])
    assert args.func(args) == 0
    report = json.loads(capsys.readouterr().out)
    assert (report["summary"]["retries"][0]["why"].startswith("step 2 execute_grasp: grasp_failed")
            and report["export"]["contact_sheet"])


# -- a real episode in the simulator, audited and replayed --------------------------------------------
def test_a_simulated_pick_is_logged_whole(world, tmp_path, checkpoint_path):
    from maple_agent.bench.logging import simulate_episode
    from maple_agent.control.motions import Motions
    from maple_agent.perception.detector import MapleDetector

    path = tmp_path / "pick.mcap"  # written by the writer process, as the Toolbox writes

    def make(scene):
        return ProcessRecorder(path, {"episode_id": "pick", "seed": 2, "scene": scene.to_dict(), "plan": None,
                                      "checkpoint_sha256": None, "versions": {}})
    figures, recorder = simulate_episode(world, Motions(world), 2, 3, make, detector=MapleDetector(checkpoint_path))
    recorder.close()
    episode = read_episode(path)
    assert [s.tool for s in episode.steps][:4] == ["observe", "detect_grasp", "grasp_6dof", "execute_grasp"]
    assert all(c["ok"] is not False for c in run_checks(episode)), run_checks(episode)
    assert len(episode.joint_states) > 20 and len(episode.sim_states) >= len(episode.steps)
    report = replay(episode, checkpoint=checkpoint_path, render=True)
    assert report["match"] is True, report["notes"]


def test_replay_reruns_perception_on_the_logged_frames(world, tmp_path, checkpoint_path):
    import torch

    from maple_agent.perception.detector import MapleDetector

    torch.set_num_threads(1)
    checkpoint = checkpoint_path
    detector = MapleDetector(checkpoint)
    scene = world.reset(seed=4, n_objects=3)
    target = world.ground_truth()[0]
    path = tmp_path / "perceive.mcap"
    query = f"the {target.label}"
    meta = {"episode_id": "perceive", "seed": 4, "scene": scene.to_dict(), "plan": None,
            "checkpoint_sha256": detector.sha256, "versions": {}}
    with EpisodeRecorder(path, meta) as recorder:
        recorder.tool_call(0, "observe", {}, 1, None, {})
        recorder.robot_state(*world.snapshot())
        observation = world.observe(("overhead",))
        recorder.observation("obs-0", observation)
        recorder.tool_result(0, "observe", {"ok": True, "observation_id": "obs-0"}, 0.01, {})
        recorder.tool_call(1, "detect_grasp", {"observation_id": "obs-0", "query": query}, 1, None, {})
        detection = detector.detect(observation.view("overhead"), query)
        grasps = {"ranked_2d": [{"u": g.u, "v": g.v, "theta": g.theta, "width": g.width, "height": g.height,
                                 "quality": g.quality} for g in detection.grasps]}
        recorder.perception("mask-0", "overhead", detection.mask, detection.quality, grasps, query, "obs-0")
        recorder.tool_result(1, "detect_grasp", {"ok": True, "mask_id": "mask-0"}, 0.05, {})
    episode = read_episode(path)
    checks = {c["name"]: c["ok"] for c in run_checks(episode, checkpoint=checkpoint)}
    assert checks["checkpoint hash matches the installed model"] is True
    report = replay(episode, checkpoint=checkpoint)
    assert report["match"] is True, report
    (entry,) = report["perception"]
    assert entry["mask_iou"] >= 0.99 and entry["top_grasp_shift_px"] <= 1.0


@pytest.mark.parametrize("writer", WRITERS)
def test_the_recorder_refuses_to_overwrite_or_write_after_close(tmp_path, writer):
    path = tmp_path / "once.mcap"
    recorder = open_recorder(path, {}, in_process=writer == "in-process")
    recorder.close()
    recorder.close()  # idempotent
    with pytest.raises(MapleAgentError, match="closed"):
        recorder.log("info", "too late")
    with pytest.raises(ToolInputError, match="already exists"):
        open_recorder(path, {}, in_process=writer == "in-process")
    assert mcap_scan.scan(path).ok
    assert os.path.getsize(path) > 0


def test_a_failure_in_the_writer_process_reaches_the_caller_and_keeps_the_log(tmp_path):
    path = tmp_path / "failed.mcap"
    recorder = ProcessRecorder(path, {"episode_id": "failed"})
    recorder.tool_call(0, "observe", {}, 1, None, {"type": "object"})
    recorder.observation("obs-0", synthetic_observation(0.1))
    recorder.tool_result(0, "observe", {"ok": True, "observation_id": "obs-0"}, 0.01, {"type": "object"})
    recorder.tool_call(1, "detect_grasp", {"query": "the red box"}, 1, None, {"type": "object"})
    recorder.perception("mask-0", "overhead", np.zeros((2, 3, 4)), None, {})  # not (H, W): the writer refuses it
    with pytest.raises(RecorderError, match="a mask must be"):
        for _ in range(100):  # the writer answers asynchronously: by the next tool result, or a later one
            recorder.tool_result(1, "detect_grasp", {"ok": True}, 0.01, {"type": "object"})
            time.sleep(0.05)
    with pytest.raises(RecorderError, match="failed earlier"):
        recorder.log("info", "after the failure")
    with pytest.raises(RecorderError, match="a mask must be"):
        recorder.close()
    episode = read_episode(path)  # what came before the failure is there, and why it ends
    assert ([s.step for s in episode.steps if s.finished] == [0]
            and episode.view("obs-0", "overhead").rgb.shape == (120, 160, 3))
    assert "the recorder failed" in episode.logs[-1].message


def test_a_dead_writer_process_is_an_error_and_the_next_log_gets_a_new_one(tmp_path):
    writer = WriterProcess()
    recorder = ProcessRecorder(tmp_path / "a.mcap", {}, writer=writer)
    os.kill(writer.pid, signal.SIGKILL)
    writer._process.wait(timeout=10)
    with pytest.raises(RecorderError, match="writer process"):
        for _ in range(10):  # a pipe accepts a few writes before it notices
            recorder.tool_result(0, "observe", {"ok": True}, 0.0, {})
    assert not writer.alive()
    with ProcessRecorder(tmp_path / "b.mcap", {"episode_id": "b"}) as fresh:
        fresh.log("info", "a new writer")
    assert read_episode(tmp_path / "b.mcap").logs[-1].message == "a new writer"


def test_the_logging_bench_pairs_real_episodes_and_writes_its_table_and_plot(tmp_path):
    from maple_agent.bench.logging import run_logging_bench

    figures = run_logging_bench(episodes=1, repeats=2, oracle_perception=True, out_dir=tmp_path / "out",
                                work_dir=tmp_path / "logs")
    assert figures["overhead_pairs"] == 2
    low, high = figures["overhead_fraction_90ci"]
    assert low <= figures["overhead_fraction"] <= high
    assert 0 < figures["overhead_fraction_on_thread"] < 1 and figures["mb_per_episode"] > 0.05
    assert (figures["meets_goal"]
            == (figures["overhead_fraction"] <= 0.05 and figures["overhead_fraction_on_thread"] <= 0.05))
    table = (tmp_path / "out" / "logging.md").read_text()
    assert "median of 2 pairs" in table and "| process (the Toolbox default) |" in table and "| in-process |" in table
    assert set(figures["writers"]) == {"process", "in-process"} and figures["writer"] == "process"
    assert figures["overhead_fraction"] == figures["writers"]["process"]["overhead_fraction"]
    assert cv2.imread(str(tmp_path / "out" / "logging.png")) is not None
    logged = sorted((tmp_path / "logs").glob("*.mcap"))
    assert logged and all(mcap_scan.read(p).messages for p in logged)
