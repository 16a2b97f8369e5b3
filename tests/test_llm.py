"""The LLM planner over real HTTP: the official OpenAI and Anthropic clients against a local
server speaking their wire protocols with scripted replies — one a malformed tool call,
one a call to a tool not on the allowlist — which the model reads back and corrects."""

from __future__ import annotations

import json
import socket
import time

import pytest
from conftest import FakeRecorder
from llm_wire import ScriptedLLM, last_tool_results, offered_tools

from maple_agent import cli
from maple_agent.agent.llm import LLMConfig, LLMPlanner
from maple_agent.errors import PlannerError
from maple_agent.skills.toolbox import Toolbox
from maple_agent.world.world import World

ALLOWED = ["observe", "detect_grasp", "verify_grasp"]


@pytest.fixture(scope="module")
def world():
    w = World()
    w.reset(seed=1, split="seen", n_objects=2)
    yield w
    w.close()


def _base_url(server: ScriptedLLM, provider: str) -> str:
    return server.url + "/v1" if provider == "openai" else server.url  # each client's own path layout


def _config(server: ScriptedLLM, provider: str, **more) -> LLMConfig:
    env = {"MAPLE_LLM_PROVIDER": provider, "MAPLE_LLM_MODEL": "scripted-1",
           "MAPLE_LLM_BASE_URL": _base_url(server, provider)}
    return LLMConfig.from_env(env, **more)


def _correcting_script(provider: str) -> list:
    """Malformed observe, then move_home (not allowed), then a correct observe once both errors came back."""
    openai = provider == "openai"

    def malformed(body):
        return [("observe", '{"cameras": ["overhead"' if openai else {"cameras": 5})]

    def forbidden(body):
        (result,) = last_tool_results(body)
        assert result["error"]["kind"] == "invalid_input"
        return [("move_home", "{}" if openai else {})]

    def corrected(body):
        (result,) = last_tool_results(body)
        assert result["error"]["kind"] == "not_allowed"
        # a JSON-string field
        return [("observe", '{"cameras": ["overhead"]}' if openai else {"cameras": '["overhead"]'})]

    def done(body):
        (result,) = last_tool_results(body)
        return f"Observed {result['observation_id']}."

    return [malformed, forbidden, corrected, done]


@pytest.mark.parametrize("provider", ["openai", "anthropic"])
def test_the_llm_planner_recovers_from_a_malformed_call_and_a_forbidden_tool(world, provider):
    recorder = FakeRecorder()
    toolbox = Toolbox(world, recorder=recorder, allow=ALLOWED)
    with ScriptedLLM(_correcting_script(provider)) as server:
        summary = LLMPlanner(_config(server, provider)).run(toolbox, "look at the table")

    assert summary.success, summary.error
    assert [s.error_kind for s in summary.steps] == ["invalid_input", "not_allowed", None]
    assert summary.tool_calls == 3 and summary.turns == 4 and summary.final_text.startswith("Observed obs-")
    assert server.paths == ["/v1/chat/completions" if provider == "openai" else "/v1/messages"] * 4
    first = server.requests[0]
    # the model is shown only what it may call
    assert first["model"] == "scripted-1" and offered_tools(first) == ALLOWED
    if provider == "anthropic":
        answers = server.requests[1]["messages"][-1]["content"]
        assert answers[0]["type"] == "tool_result" and answers[0]["is_error"] is True
    else:
        assert "tool" in [m["role"] for m in server.requests[1]["messages"]]
    logged = [(args[1], args[2]["ok"]) for args in recorder.of("tool_result")]
    assert logged == [("observe", False), ("move_home", False), ("observe", True)]  # every call on the episode log


@pytest.mark.parametrize("provider", ["openai", "anthropic"])
def test_the_step_budget_stops_a_model_that_never_finishes(world, provider):
    toolbox = Toolbox(world, recorder=FakeRecorder())
    def observe(body):
        return [("observe", "{}" if provider == "openai" else {})]
    with ScriptedLLM([observe] * 5) as server:
        summary = LLMPlanner(_config(server, provider, max_steps=2)).run(toolbox, "keep looking")
    assert not summary.success and summary.error["kind"] == "step_budget"
    assert summary.tool_calls == 2 and len(server.requests) == 3


def test_an_unreachable_or_unconfigured_model_is_a_typed_error(world):
    with pytest.raises(PlannerError, match="no model named"):
        LLMConfig.from_env({})
    with pytest.raises(PlannerError, match="unknown LLM provider"):
        LLMConfig.from_env({"MAPLE_LLM_PROVIDER": "carrier-pigeon", "MAPLE_LLM_MODEL": "m"})
    recorder = FakeRecorder()
    with ScriptedLLM([]) as server:  # answers every request with HTTP 500
        summary = LLMPlanner(_config(server, "openai")).run(Toolbox(world, recorder=recorder), "anything")
    assert summary.error["kind"] == "planner" and "InternalServerError" in summary.error["message"]
    assert any("llm planner stopped: planner" in m for m in recorder.logs("error"))


def test_cli_do_with_the_llm_planner(tmp_path, capsys, monkeypatch):
    with ScriptedLLM(_correcting_script("openai")) as server:
        monkeypatch.setenv("MAPLE_LLM_BASE_URL", server.url + "/v1")
        monkeypatch.setenv("MAPLE_LLM_MODEL", "scripted-1")
        code = cli.main(["do", "look at the table", "--planner", "llm", "--allow", "reads_only", "--objects", "2",
                         "--log-dir", str(tmp_path), "--json"])
    data = json.loads(capsys.readouterr().out)
    assert code == 0 and data["success"] and data["tool_calls"] == 3
    assert list(tmp_path.glob("*.mcap")) and data["log_path"].startswith(str(tmp_path))


def _closed_port_url() -> str:
    with socket.socket() as sock:  # a port nothing listens on once this socket is closed
        sock.bind(("127.0.0.1", 0))
        return f"http://127.0.0.1:{sock.getsockname()[1]}/v1"


def test_a_slow_model_times_out_with_the_limit_and_a_remedy(world):
    def slow(body):
        time.sleep(1.5)
        return "too late"

    with ScriptedLLM([slow]) as server:
        env = {"MAPLE_LLM_MODEL": "scripted-1", "MAPLE_LLM_BASE_URL": server.url + "/v1", "MAPLE_LLM_TIMEOUT": "0.3"}
        config = LLMConfig.from_env(env)
        summary = LLMPlanner(config).run(Toolbox(world, recorder=FakeRecorder()), "anything")
    assert config.timeout_s == 0.3 and summary.error["kind"] == "planner"
    assert "0.3 s" in summary.error["message"] and server.url in summary.error["message"]
    assert "MAPLE_LLM_TIMEOUT" in summary.error["hint"] and "--llm-timeout" in summary.error["hint"]
    with pytest.raises(PlannerError, match="not a number"):
        LLMConfig.from_env({**env, "MAPLE_LLM_TIMEOUT": "soon"})
    with pytest.raises(PlannerError, match="positive"):
        LLMConfig.from_env(env, timeout_s=0)


def test_a_refused_connection_names_the_url_before_any_scene(world, capsys):
    url = _closed_port_url()
    config = LLMConfig.from_env({"MAPLE_LLM_MODEL": "m", "MAPLE_LLM_BASE_URL": url})
    with pytest.raises(PlannerError) as refused:
        config.probe()
    assert url in refused.value.message and "MAPLE_LLM_BASE_URL" in refused.value.hint
    summary = LLMPlanner(config).run(Toolbox(world, recorder=FakeRecorder()), "anything")
    assert url in summary.error["message"] and "MAPLE_LLM_BASE_URL" in summary.error["hint"]
    began = time.perf_counter()
    code = cli.main(["do", "look", "--planner", "llm", "--model", "m", "--base-url", url, "--log-dir", "none"])
    printed = capsys.readouterr().err
    assert code == 2 and url in printed and "MAPLE_LLM_BASE_URL" in printed
    assert time.perf_counter() - began < 3, "the scene was built before the endpoint was tried"


def test_the_human_summary_keeps_the_planner_hint(tmp_path, capsys, monkeypatch):
    with ScriptedLLM([]) as server:  # every request answered with HTTP 500, after the endpoint was reached
        monkeypatch.setenv("MAPLE_LLM_BASE_URL", server.url + "/v1")
        monkeypatch.setenv("MAPLE_LLM_MODEL", "scripted-1")
        code = cli.main(["do", "look", "--planner", "llm", "--objects", "1", "--log-dir", str(tmp_path)])
    printed = capsys.readouterr().out
    assert code == 1 and "hint: Check MAPLE_LLM_BASE_URL" in printed, printed


def test_anthropic_with_the_readme_base_url_asks_v1_messages_once(world):
    with ScriptedLLM([lambda body: "done"]) as server:
        env = {"MAPLE_LLM_PROVIDER": "anthropic", "MAPLE_LLM_MODEL": "scripted-1",
               "MAPLE_LLM_BASE_URL": server.url + "/v1/"}
        summary = LLMPlanner(LLMConfig.from_env(env)).run(Toolbox(world, recorder=FakeRecorder()), "nothing to do")
    assert summary.success and server.paths == ["/v1/messages"]
