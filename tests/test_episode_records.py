"""The log's records: what the recorder writes is exactly its channel's record, the
registered schemas are the records', and a format-1 log still reads as it did.
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest
from test_episode import META, run_synthetic_episode, synthetic_observation

from maple_agent.cli import main
from maple_agent.episode import mcap_scan, records
from maple_agent.episode.channels import JSON_SCHEMAS, record_schema
from maple_agent.episode.logged import grasps_2d
from maple_agent.episode.reader import read_episode
from maple_agent.episode.recorder import RECORDER_VERSION, EpisodeRecorder, RecorderError

V1_LOG = Path(__file__).parent / "data" / "episode_v1.mcap"  # made by tests/data/make_episode_v1.py


@pytest.fixture
def v2_log(tmp_path) -> Path:
    path = tmp_path / "ep-v2.mcap"
    with EpisodeRecorder(path, META) as recorder:
        run_synthetic_episode(recorder)
    return path


def test_every_json_message_is_its_channels_record(v2_log):
    contents = mcap_scan.read(v2_log)
    seen = set()
    for message in contents.messages:
        channel = contents.channels[message.channel_id]
        if channel.message_encoding != "json":
            continue
        name, schema = JSON_SCHEMAS[channel.topic]
        assert contents.schemas[channel.schema_id].name == name
        assert json.loads(contents.schemas[channel.schema_id].data) == schema
        record = records.parse(channel.topic, message.data)
        # the bytes are the record's own dump: nothing written that the record does not hold
        assert json.loads(message.data) == json.loads(record.model_dump_json(by_alias=True))
        seen.add(channel.topic)
    assert seen == set(records.CHANNELS)  # the hand-formatted /robot/joints included


def test_the_schemas_are_derived_from_the_records():
    for topic, (name, model) in records.CHANNELS.items():
        assert JSON_SCHEMAS[topic] == (name, record_schema(name, model))
        assert '"$ref":' not in json.dumps(JSON_SCHEMAS[topic][1])  # inlined: Foxglove follows no $ref
    assert records.FORMAT_VERSION == RECORDER_VERSION == 2


def test_annotations_are_logged_with_the_schema_and_give_the_categories(v2_log):
    episode = read_episode(v2_log)
    assert episode.format_version == 2
    assert episode.tool_annotations["execute_grasp"].moves_robot and episode.tool_annotations["verify_grasp"].reads_only
    assert {s.tool: s.category for s in episode.steps} == {
        "observe": "perception",
        "detect_grasp": "perception",
        "execute_grasp": "motion",
        "verify_grasp": "perception",
    }


def test_the_writer_refuses_what_is_not_a_record_and_the_log_goes_on(tmp_path):
    path = tmp_path / "refused.mcap"
    with EpisodeRecorder(path, {"episode_id": "refused"}) as recorder:
        recorder.tool_call(0, "observe", {}, 1, None, {"type": "object"})
        recorder.observation("obs-0", synthetic_observation(0.1))
        with pytest.raises(RecorderError, match="grasps_2d"):  # format 1's spelling: not a field of Grasps
            recorder.perception("mask-0", "overhead", np.zeros((120, 160)), None, {"grasps_2d": [[1, 2, 0, 3, 4, 0.5]]})
        with pytest.raises(RecorderError, match="attempt"):
            recorder.tool_call(1, "observe", {}, 0, None, {})
        recorder.tool_result(0, "observe", {"ok": True, "observation_id": "obs-0"}, 0.01, {"type": "object"})
    with pytest.raises(RecorderError, match="EpisodeMeta"):
        EpisodeRecorder(tmp_path / "bad-meta.mcap", {"episode_id": "x", "colour": "red"})
    episode = read_episode(path)
    assert [s.step for s in episode.steps] == [0] and episode.steps[0].ok and not episode.malformed


def test_a_format_1_log_reads_as_it_did(tmp_path, capsys):
    episode = read_episode(V1_LOG)
    assert episode.format_version == 1 and episode.meta["recorder"]["version"] == 1 and not episode.malformed
    summary = episode.summary()
    assert (summary["task"], summary["success"], summary["attempts"], summary["steps"]) == (
        "pick the red box",
        True,
        2,
        7,
    )
    # format 1's categories were name lists: verify_grasp was motion, put_back other
    assert (summary["perception_s"], summary["motion_s"], summary["other_s"]) == (0.09, 0.901, 0.3)
    first, second = episode.perceptions
    assert [g.u for g in grasps_2d(first.grasps)] == [40.0, 40.0]  # written as grasps_2d rows
    assert [g.u for g in grasps_2d(second.grasps)] == [110.0] and second.grasps.source == "maplegrasp"  # as ranked_2d
    assert (first.query, first.observation_id) == ("the red box", "obs-0")
    assert episode.view("obs-0", "overhead").rgb.shape == (120, 160, 3) and len(episode.sim_states) == 4
    copy = tmp_path / V1_LOG.name
    shutil.copy(V1_LOG, copy)
    assert main(["audit", str(copy), "--json"]) == 0
    report = json.loads(capsys.readouterr().out)
    assert all(check["ok"] is not False for check in report["checks"]), report["checks"]


def test_a_format_2_record_missing_a_field_is_left_out_and_named(tmp_path):
    from mcap.writer import Writer

    path = tmp_path / "loose-v2.mcap"
    with open(path, "wb") as stream:
        writer = Writer(stream)
        writer.start(library="maple-agent recorder v2")
        for topic, body in (
            ("/tool/call", {"tool": "observe", "attempt": 1, "parent": None, "args": {}}),
            (
                "/tool/result",
                {"step": "0", "tool": "observe", "ok": True, "result": {}, "error": None, "duration_s": 0.0},
            ),
        ):
            name, schema = JSON_SCHEMAS[topic]
            channel = writer.register_channel(
                topic, "json", writer.register_schema(name, "jsonschema", json.dumps(schema).encode())
            )
            writer.add_message(
                channel, log_time=1_700_000_000_000_000_000, data=json.dumps(body).encode(), publish_time=0
            )
        writer.finish()
    episode = read_episode(path)
    assert episode.format_version == 2 and episode.steps == [] and len(episode.malformed) == 2
    assert "/tool/call #0: it has no 'step'; left out" in episode.malformed[0]
    assert "'step'" in episode.malformed[1]  # a string where the record has an integer: no coercion
