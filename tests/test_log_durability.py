"""The episode log's promise: a kill loses at most the step in flight.

Real callers in their own process groups, killed with ``os.killpg`` (SIGKILL, SIGHUP,
SIGTERM: a terminal hang-up, ``timeout``, a service stop) or with the writer killed
alone, at seeded moments; then ``maple-agent audit --recover`` and the official ``mcap``
reader must find every step whose call returned.
"""

from __future__ import annotations

import json
import os
import random
import select
import signal
import struct
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader

from maple_agent.cli import build_parser
from maple_agent.episode import mcap_recover, mcap_scan
from maple_agent.episode.reader import read_episode
from maple_agent.episode.writer_process import ProcessRecorder, WriterProcess
from maple_agent.errors import ToolInputError

TESTS = Path(__file__).resolve().parent

CALLER = """
import signal, sys, time
signal.signal(signal.SIGHUP, signal.SIG_DFL)  # a caller under nohup would ignore the group's hang-up
import numpy as np
sys.path.insert(0, {tests!r})
from test_episode import synthetic_observation
from maple_agent.episode.recorder import RecorderError
from maple_agent.episode.writer_process import open_recorder
recorder = open_recorder({path!r}, {{"episode_id": "killed", "seed": 1}})
print("writer", recorder.writer_pid, flush=True)
for step in range(400):
    recorder.tool_call(step, "observe", {{"n": step}}, 1, None, {{"type": "object"}})
    recorder.observation(f"obs-{{step}}", synthetic_observation(0.1 * step, shift=step % 5))
    recorder.robot_state(0.1 * step, {{"joint1": 0.1 * step}}, {{}}, np.full(32, float(step)))
    try:
        recorder.tool_result(step, "observe", {{"ok": True, "observation_id": f"obs-{{step}}"}}, 0.001,
                             {{"type": "object"}})
    except RecorderError as error:
        print("lost", step, flush=True)
        continue
    print("returned", step, flush=True)
time.sleep(600)  # never end on its own: on a slow machine all 400 steps may return before the kill
"""


def _alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except (FileNotFoundError, ProcessLookupError, IndexError):
        return False
    return state not in ("Z", "X")


def _wait_gone(pid: int, timeout_s: float = 60.0) -> None:
    deadline = time.monotonic() + timeout_s
    while _alive(pid):
        if time.monotonic() > deadline:
            raise AssertionError(f"process {pid} still running after {timeout_s} s")
        time.sleep(0.02)


def _recover(path: Path) -> dict:
    args = build_parser().parse_args(["audit", "recover", str(path), "--in-place", "--json"])
    assert args.func(args) == 0
    return args


def _run_and_kill(tmp_path: Path, seed: int, target: str, sig: signal.Signals) -> tuple[list[int], Path]:
    """Start a caller, kill its group (or its writer) after a seeded number of steps and a
    seeded delay; return the steps whose ``tool_result`` returned, and the log."""
    rng = random.Random(seed)
    path = tmp_path / f"killed-{seed}.mcap"
    script = tmp_path / f"caller-{seed}.py"
    script.write_text(CALLER.format(tests=str(TESTS), path=str(path)))
    caller = subprocess.Popen([sys.executable, str(script)], stdout=subprocess.PIPE, stderr=subprocess.DEVNULL,
                              text=True,
                              start_new_session=True, cwd=tmp_path)
    words = caller.stdout.readline().split()
    assert words[0] == "writer", words
    writer_pid = int(words[1])
    returned: list[int] = []
    wait_steps = rng.randint(0, 5)
    while len(returned) < wait_steps:
        line = caller.stdout.readline().split()
        assert line, "the caller ended early"
        if line[0] == "returned":
            returned.append(int(line[1]))
    time.sleep(rng.uniform(0.0, 0.05))
    if target == "group":
        os.killpg(caller.pid, sig)
    else:
        os.kill(writer_pid, sig)
        time.sleep(rng.uniform(0.05, 0.2))  # the caller runs on without its writer
        os.killpg(caller.pid, signal.SIGKILL)
    for line in caller.stdout:  # what it printed before it died
        words = line.split()
        if words and words[0] == "returned":
            returned.append(int(words[1]))
    caller.wait(timeout=30)
    _wait_gone(writer_pid)
    return returned, path


@pytest.mark.parametrize("target", ["group", "writer"])
def test_every_returned_step_survives_a_kill(tmp_path, target):
    signals = [signal.SIGKILL, signal.SIGHUP, signal.SIGTERM]
    for seed in range(6):
        sig = signals[seed % len(signals)]
        returned, path = _run_and_kill(tmp_path, seed, target, sig)
        if path.stat().st_size == 0:  # a writer killed before its first write: nothing had returned
            assert not returned, f"seed {seed}: steps {returned} returned into an empty log"
            continue
        _recover(path)
        episode = read_episode(path)
        finished = {s.step for s in episode.steps if s.finished and s.ok}
        missing = sorted(set(returned) - finished)
        assert not missing, (f"seed {seed}, {target} {sig.name}: steps {missing} returned but are not in the log "
                             f"{sorted(finished)}; {episode.scan.problems}")
        assert {o.observation_id for o in episode.observations} >= {f"obs-{n}" for n in returned}
        with open(path, "rb") as stream:  # the official reader agrees
            tool_results = [json.loads(m.data)["step"]
                            for _, c, m in make_reader(stream).iter_messages(topics=["/tool/result"])]
        assert set(returned) <= set(tool_results)


def test_the_writer_outlives_a_group_kill_and_says_why_the_log_ends(tmp_path):
    returned, path = _run_and_kill(tmp_path, 11, "group", signal.SIGHUP)
    episode = read_episode(path)
    assert set(returned) <= {s.step for s in episode.steps}
    assert episode.logs and "without closing its log" in episode.logs[-1].message


def test_a_stray_maple_agent_folder_in_the_current_folder_never_runs_in_the_writer(tmp_path, monkeypatch):
    stray = tmp_path / "maple_agent"
    (stray / "episode").mkdir(parents=True)
    marker = tmp_path / "stray-ran"
    (stray / "__init__.py").write_text(f"open({str(marker)!r}, 'w').write('imported')\nraise SystemExit(3)\n")
    (stray / "episode" / "__init__.py").write_text("")
    (stray / "episode" / "writer_process.py").write_text(f"open({str(marker)!r}, 'w').write('ran')\nraise "
                                                         "SystemExit(3)\n")
    monkeypatch.chdir(tmp_path)
    writer = WriterProcess()
    with ProcessRecorder(tmp_path / "real.mcap", {"episode_id": "real"}, writer=writer) as recorder:
        recorder.tool_call(0, "observe", {}, 1, None, {"type": "object"})
        recorder.tool_result(0, "observe", {"ok": True}, 0.0, {"type": "object"})
        assert recorder.steps_logged == 1
    assert not marker.exists()
    assert [s.step for s in read_episode(tmp_path / "real.mcap").steps] == [0]


# -- audit --recover on damaged files ------------------------------------------------------------
def _finished_log(tmp_path: Path, name: str = "whole.mcap") -> Path:
    sys.path.insert(0, str(TESTS))
    from test_episode import META, run_synthetic_episode

    from maple_agent.episode.recorder import EpisodeRecorder

    path = tmp_path / name
    with EpisodeRecorder(path, META) as recorder:
        run_synthetic_episode(recorder)
    return path


def _official_topics(path: Path) -> list[str]:
    with open(path, "rb") as stream:
        return sorted({channel.topic for _, channel, _ in make_reader(stream).iter_messages()})


def test_a_flipped_bit_in_the_summary_renames_no_channel(tmp_path):
    path = _finished_log(tmp_path)
    topics = sorted(c.topic for c in mcap_scan.read(path).channels.values())
    data = bytearray(path.read_bytes())
    at = data.rindex(b"/camera/overhead/calibration")  # the summary's copy (the last one in the file)
    data[at + len("/camera/over")] ^= 0x01  # 'h' -> 'i'
    path.write_bytes(bytes(data))
    contents = mcap_scan.read(path)
    assert sorted(c.topic for c in contents.channels.values()) == topics
    assert any("summary fails its CRC" in p for p in contents.report.problems)
    _recover(path)
    assert _official_topics(path) == topics and "/camera/overiead/calibration" not in _official_topics(path)


@pytest.mark.parametrize("change", [+1000, -7, 1 << 40])
def test_a_chunk_whose_length_field_alone_is_damaged_is_kept(tmp_path, change):
    path = _finished_log(tmp_path)
    before = mcap_scan.read(path)
    chunk = sorted({m.offset for m in before.messages})[1]
    data = bytearray(path.read_bytes())
    (length,) = struct.unpack_from("<Q", data, chunk + 1)
    struct.pack_into("<Q", data, chunk + 1, length + change)
    path.write_bytes(bytes(data))
    after = mcap_scan.read(path)
    assert len(after.messages) == len(before.messages)
    assert any("damaged length field" in p for p in after.report.problems)
    _recover(path)
    assert [s.step for s in read_episode(path).steps] == [0, 1, 2, 3, 4]
    with open(path, "rb") as stream:
        assert make_reader(stream).get_summary().statistics.message_count == len(before.messages)


def test_recover_never_overwrites_an_earlier_unfinished_copy(tmp_path, capsys):
    path = _finished_log(tmp_path)
    path.write_bytes(path.read_bytes()[: path.stat().st_size // 2])  # cut short, as a kill leaves it
    precious = path.with_name(path.name + ".unfinished")
    precious.write_bytes(b"an earlier original")
    capsys.readouterr()
    _recover(path)
    outcome = json.loads(capsys.readouterr().out)
    assert precious.read_bytes() == b"an earlier original"
    assert outcome["original_kept_as"].endswith(".unfinished.2") and "already existed" in outcome["note"]
    assert (Path(outcome["original_kept_as"]).stat().st_size
            == path.with_name(path.name + ".unfinished.2").stat().st_size)
    assert mcap_scan.scan(path).ok
    with pytest.raises(ToolInputError, match="never overwrites"):
        mcap_recover.recover(path.with_name(path.name + ".unfinished.2"), precious)


# -- audit never tracebacks --------------------------------------------------------------------
def _stepless_log(path: Path) -> Path:
    """A valid MCAP from another writer: its /tool/call and /tool/result JSON lack ``step``."""
    from mcap.writer import Writer

    with open(path, "wb") as stream:
        writer = Writer(stream)
        writer.start()
        schema = writer.register_schema("loose", "jsonschema", b'{"type": "object"}')
        for topic, body in (("/tool/call", {"tool": "observe", "args": {}}),
                            ("/tool/result", {"tool": "observe", "ok": True})):
            channel = writer.register_channel(topic, "json", schema)
            writer.add_message(channel, log_time=1_700_000_000_000_000_000, data=json.dumps(body).encode(),
                               publish_time=0)
        writer.finish()
    return path


def test_a_log_whose_calls_lack_a_step_is_audited_with_a_warning(tmp_path, capsys):
    from maple_agent.cli import main

    folder = tmp_path / "logs"
    folder.mkdir()
    stepless = _stepless_log(folder / "other-writer.mcap")
    _finished_log(folder, "ours.mcap")
    capsys.readouterr()
    assert main(["audit", str(stepless), "--json"]) == 1
    report = json.loads(capsys.readouterr().out)
    assert report["timeline"] == []
    schema_check = next(c for c in report["checks"] if c["name"].startswith("messages validate"))
    assert schema_check["ok"] is False and "/tool/call #0: it has no 'step'; left out" in schema_check["detail"]
    assert main(["audit", str(stepless), "--export", str(tmp_path / "frames")]) == 1
    assert "exported 0 frames" in capsys.readouterr().out
    assert main(["audit", str(folder), "--json"]) == 0
    rows = {row["file"]: row for row in json.loads(capsys.readouterr().out)}
    assert set(rows) == {"other-writer.mcap", "ours.mcap"}
    assert "no 'step'" in rows["other-writer.mcap"]["problem"] and rows["ours.mcap"]["success"] is True


@pytest.mark.parametrize("where", ["a file", "under a file"])
def test_export_to_a_file_or_under_one_is_a_typed_error(tmp_path, capsys, where):
    from maple_agent.cli import main

    path = _finished_log(tmp_path)
    taken = tmp_path / "taken.png"
    taken.write_bytes(b"not a folder")
    target = taken if where == "a file" else taken / "frames"
    capsys.readouterr()
    assert main(["audit", str(path), "--export", str(target)]) == 2
    error = json.loads(capsys.readouterr().err)["error"]
    assert error["kind"] == "export" and str(taken) in error["message"]
    assert taken.read_bytes() == b"not a folder"


def test_camera_names_cannot_point_exported_files_outside_the_folder(tmp_path, capsys):
    sys.path.insert(0, str(TESTS))
    from test_episode import synthetic_view

    from maple_agent.cli import main
    from maple_agent.episode.recorder import EpisodeRecorder
    from maple_agent.types import Observation

    path = tmp_path / "sly.mcap"
    evil = "../../evil"
    with EpisodeRecorder(path, {"episode_id": "sly"}) as recorder:
        recorder.tool_call(0, "observe", {}, 1, None, {"type": "object"})
        recorder.observation("obs-0",
                             Observation(0.0, {evil: synthetic_view(evil), "overhead": synthetic_view("overhead")},
                                         np.zeros(7), 0.08))
        recorder.tool_result(0, "observe", {"ok": True, "observation_id": "obs-0"}, 0.0, {"type": "object"})
    out = tmp_path / "deep" / "frames"
    capsys.readouterr()
    assert main(["audit", str(path), "--export", str(out), "--json"]) == 0
    export = json.loads(capsys.readouterr().out)["export"]
    on_disk = sorted(p.name for p in out.iterdir())
    assert (sorted([Path(f).name for f in export["frames"]] + ["contact-sheet.png"]) == on_disk
            and len(export["frames"]) == 2)
    assert all(Path(f).resolve().parent == out.resolve() for f in export["frames"])
    assert [p.parent for p in tmp_path.glob("**/*evil*")] == [out]  # the only such file is inside the folder


# -- the toolbox's log: sources, failures, the first observation's state -------------------------
def test_log_lines_name_their_real_source_and_a_failed_step_is_logged_once(world, tmp_path):
    from maple_agent.skills.toolbox import Toolbox

    world.reset(seed=3, n_objects=3)
    with Toolbox(world, log_dir=tmp_path, episode_id="sources") as toolbox:
        toolbox.call("observe", {})
        failed = toolbox.call("lift", {"height_m": "high"})
        line = sys._getframe().f_lineno + 1
        toolbox.log("info", "a line from the test")
    assert not failed["ok"]
    logs = read_episode(tmp_path / "sources.mcap").logs
    assert not [entry for entry in logs if entry.file == "writer_process.py"]
    ours = next(entry for entry in logs if entry.message == "a line from the test")
    assert (ours.file, ours.line) == ("test_log_durability.py", line)
    failures = [entry for entry in logs if "lift failed" in entry.message]
    assert (len(failures) == 1 and failures[0].file == "toolbox.py" and failures[0].line > 0
            and failures[0].level == "warning")


def test_replay_restores_the_state_of_every_observation_and_says_so(world, tmp_path):
    from maple_agent.episode.recorder import EpisodeRecorder
    from maple_agent.episode.replay import replay
    from maple_agent.skills.toolbox import Toolbox

    world.reset(seed=5, n_objects=3)
    with Toolbox(world, log_dir=tmp_path, episode_id="seen") as toolbox:
        toolbox.call("observe", {"cameras": ["overhead"]})
        toolbox.call("move_home", {})
        toolbox.call("observe", {"cameras": ["overhead"]})
        meta = toolbox.meta()
    episode = read_episode(tmp_path / "seen.mcap")
    first = episode.observations[0]
    assert any(s.log_time < first.log_time and s.sim_time == first.time for s in episode.sim_states)
    report = replay(episode, render=True)
    assert report["states_restored"] == report["states_needed"] == 2 and not report["unrestored"]
    assert report["match"] is True and any("restored 2 of 2" in note for note in report["notes"])

    # Without a state logged with it, replay says it could not restore it, and no MATCH.
    world.reset(seed=5, n_objects=3)
    with EpisodeRecorder(tmp_path / "stateless.mcap", {**meta, "episode_id": "stateless"}) as recorder:
        recorder.tool_call(0, "observe", {}, 1, None, {"type": "object"})
        recorder.observation("obs-0", world.observe(("overhead",)))
        recorder.tool_result(0, "observe", {"ok": True, "observation_id": "obs-0"}, 0.0, {"type": "object"})
    report = replay(read_episode(tmp_path / "stateless.mcap"), render=True)
    assert report["states_restored"] == 0 and report["unrestored"] == ["obs-0"] and report["match"] is not True
    assert any("could not restore" in note for note in report["notes"])


# -- the user is told: `maple-agent run` when its writer dies --------------------------------------
def _children(pid: int) -> list[int]:
    return [int(c) for c in Path(f"/proc/{pid}/task/{pid}/children").read_text().split()]


def test_a_dead_writer_makes_run_exit_non_zero_and_say_how_many_steps_are_logged(tmp_path, checkpoint_path):
    from maple_agent.episode.log_status import LOG_FAILED_EXIT, logged_steps

    repo = TESTS.parent
    command = [sys.executable, "-m", "maple_agent.cli", "run", str(repo / "plans/pick_and_lift.yaml"), "--seed", "4",
               "--json",
               "--log-dir", str(tmp_path), "--checkpoint", str(checkpoint_path), "--var", "query=I need the carton."]
    run = subprocess.Popen(command, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=repo,
                           env={**os.environ, "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl")})
    deadline = time.monotonic() + 300
    killed = None
    while killed is None and run.poll() is None and time.monotonic() < deadline:
        logs = list(tmp_path.glob("*.mcap"))
        if logs and logged_steps(logs[0]) >= 1:
            (writer,) = [c for c in _children(run.pid) if "writer_process" in Path(f"/proc/{c}/cmdline").read_text()]
            os.kill(writer, signal.SIGKILL)
            killed = logs[0]
        time.sleep(0.02)
    out, err = run.communicate(timeout=300)
    assert killed is not None, f"the writer was not killed in time: {err[-2000:]}"
    summary = json.loads(out)
    status = summary["logging"]
    assert status["ok"] is False and "writer process" in status["error"]
    assert status["steps"] == len(summary["steps"]) > status["steps_logged"] >= 1  # the episode ran on
    assert status["steps_logged"] == logged_steps(killed) and status["path"] == str(killed)
    expected = {"success": LOG_FAILED_EXIT, "failed": 1, "refused": 3}[summary["outcome"]]
    assert run.returncode == expected != 0
    _recover(killed)
    assert len([s for s in read_episode(killed).steps if s.finished]) == status["steps_logged"]


def _kill_writer_of(process: subprocess.Popen, timeout_s: float = 120.0) -> int:
    """SIGKILL the writer process of ``process`` as soon as it has one; its pid."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline and process.poll() is None:
        writers = [c for c in _children(process.pid) if "writer_process" in Path(f"/proc/{c}/cmdline").read_text()]
        if writers:
            os.kill(writers[0], signal.SIGKILL)
            _wait_gone(writers[0])
            return writers[0]
        time.sleep(0.005)
    raise AssertionError(f"{process.args[3:5]} had no writer process to kill")


def _cli_env() -> dict:
    return {**os.environ, "PYTHONPATH": str(TESTS.parent), "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl")}


def test_a_dead_writer_makes_skill_exit_4_and_say_so_in_its_json(tmp_path):
    """A writer killed while the Toolbox is still opening the episode refuses the command before
    anything moves (exit 2, a typed ``recorder`` error); killed later, the lift is done and the
    log's failure is said (exit 4). Which one a kill lands in is a race: both must be clean, and
    the later one must be seen."""
    from maple_agent.episode.log_status import LOG_FAILED_EXIT

    for attempt in range(8):
        folder = tmp_path / str(attempt)
        command = [sys.executable, "-m", "maple_agent.cli", "skill", "lift", "--args", '{"height_m": 0.05}',
                   "--objects", "1", "--log-dir", str(folder)]
        skill = subprocess.Popen(command, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                                 cwd=TESTS.parent, env=_cli_env())
        _kill_writer_of(skill)
        out, err = skill.communicate(timeout=120)
        if not out.strip():  # refused while opening: nothing ran
            refusal = json.loads(err.strip().splitlines()[-1])
            assert skill.returncode == 2 and refusal["error"]["kind"] == "recorder", err
            continue
        result = json.loads(out)
        assert result["ok"] is True and skill.returncode == LOG_FAILED_EXIT, err[-2000:]  # the lift itself succeeded
        status = result["logging"]
        assert (status["ok"] is False and "writer process" in status["error"]
                and status["steps"] == 1 > status["steps_logged"])
        assert "LOG FAILED: 0 of 1 steps are logged" in err
        return
    raise AssertionError("every kill landed while the episode was opening")


class _RawMcpClient:
    """JSON-RPC lines to ``serve-mcp``'s stdin and from its stdout, each read with a deadline."""

    def __init__(self, process: subprocess.Popen) -> None:
        self.process, self.buffer, self.ids, self.notes = process, b"", iter(range(1, 1000)), []

    def send(self, method: str, params: dict | None = None, notify: bool = False) -> int | None:
        message = {"jsonrpc": "2.0", "method": method, **({"params": params} if params is not None else {})}
        if not notify:
            message["id"] = next(self.ids)
        self.process.stdin.write((json.dumps(message) + "\n").encode())
        self.process.stdin.flush()
        return message.get("id")

    def reply(self, request_id: int, timeout_s: float = 120.0) -> dict:
        deadline = time.monotonic() + timeout_s
        while True:
            while b"\n" in self.buffer:
                line, self.buffer = self.buffer.split(b"\n", 1)
                message = json.loads(line)
                if message.get("id") == request_id:
                    return message
                self.notes.append(message)
            assert time.monotonic() < deadline, f"no reply to request {request_id} in {timeout_s} s"
            if select.select([self.process.stdout], [], [], 0.1)[0]:
                chunk = os.read(self.process.stdout.fileno(), 65536)
                assert chunk, "serve-mcp closed its stdout"
                self.buffer += chunk

    def call(self, name: str, arguments: dict) -> dict:
        return self.reply(self.send("tools/call", {"name": name, "arguments": arguments}))["result"]


def test_serve_mcp_results_say_the_log_failed_and_it_exits_4(tmp_path):
    from maple_agent.episode.log_status import LOG_FAILED_EXIT
    from maple_agent.mcp_server import LOGGING_META

    command = [sys.executable, "-m", "maple_agent.cli", "serve-mcp", "--objects", "1", "--log-dir", str(tmp_path)]
    server = subprocess.Popen(command, stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                              cwd=TESTS.parent, env=_cli_env())
    try:
        client = _RawMcpClient(server)
        client.reply(client.send("initialize", {"protocolVersion": "2025-06-18", "capabilities": {},
                                                "clientInfo": {"name": "kill-test", "version": "1"}}))
        client.send("notifications/initialized", notify=True)
        first = client.call("observe", {"cameras": ["overhead"]})
        assert first["structuredContent"]["ok"] and "_meta" not in first and len(first["content"]) == 1
        _kill_writer_of(server)
        after = [client.call("observe", {"cameras": ["overhead"]}) for _ in range(2)]
        server.stdin.close()
        assert server.wait(timeout=60) == LOG_FAILED_EXIT
        err = server.stderr.read().decode()
    finally:
        if server.poll() is None:
            server.kill()
    for n, result in enumerate(after, start=2):  # the tool's own result unchanged; the failure beside it
        assert result["structuredContent"]["ok"] is True and result["isError"] is False
        status = result["_meta"][LOGGING_META]
        assert status["ok"] is False and "writer process" in status["error"] and status["steps"] == n
        assert status["steps_logged"] == 1 and result["content"][1]["text"].startswith("LOG FAILED: 1 of")
    told = [m for m in client.notes if m.get("method") == "notifications/message"]
    assert len(told) == 1 and told[0]["params"]["level"] == "error", client.notes
    assert "LOG FAILED: 1 of 3 steps are logged" in err
