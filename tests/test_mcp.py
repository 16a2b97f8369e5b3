"""``maple-agent serve-mcp`` through a real MCP client session over stdio: the tools listed with
their schemas and annotations, calls with structured results and typed errors, progress
during a motion, a cancelled motion, and every call on the episode log."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

import anyio
import pytest
from mcp import ClientSession, StdioServerParameters
from mcp.client.stdio import stdio_client

from maple_agent.episode.reader import read_episode

REPO = Path(__file__).resolve().parents[1]
STRICT_CLIENT = REPO / "tests" / "strict_mcp"  # the official TypeScript SDK: `npm ci --prefix tests/strict_mcp`


def _server(log_dir: Path, *extra: str) -> StdioServerParameters:
    env = {"PYTHONPATH": os.pathsep.join(p for p in (str(REPO), os.environ.get("PYTHONPATH", "")) if p),
           "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl")}
    return StdioServerParameters(command=sys.executable, cwd=str(REPO), env=env,
                                 args=["-m", "maple_agent.cli", "serve-mcp", "--seed", "3", "--objects", "2",
                                       "--log-dir", str(log_dir), *extra])


def test_mcp_lists_and_calls_the_tools_over_stdio(tmp_path):
    seen: dict = {}

    async def session() -> None:  # at real-time pace, so the cancel lands mid-lift however busy the machine
        async with (stdio_client(_server(tmp_path, "--realtime-factor", "1")) as (read, write),
                    ClientSession(read, write) as client):
            await client.initialize()
            tools = {t.name: t for t in (await client.list_tools()).tools}
            seen["tools"] = tools
            # checked against its outputSchema
            seen["observe"] = await client.call_tool("observe", {"cameras": ["overhead"]})
            seen["bad"] = await client.call_tool("lift", {"height_m": 5})
            progress: list = []

            async def on_progress(value, total, message) -> None:
                progress.append((value, message))

            seen["lift"] = await client.call_tool("lift", {"height_m": 0.05}, progress_callback=on_progress)
            seen["progress"] = progress
            with anyio.CancelScope() as scope:  # cancel a long lift as soon as it reports progress
                async def cancel(value, total, message) -> None:
                    scope.cancel()

                await client.call_tool("lift", {"height_m": 0.15}, progress_callback=cancel)
            seen["cancel_caught"] = scope.cancelled_caught
            seen["after"] = await client.call_tool("observe", {})

    anyio.run(session)

    tools = seen["tools"]
    assert set(tools) >= {"observe", "detect_grasp", "execute_grasp", "lift", "verify_grasp", "place", "move_home"}
    assert (tools["observe"].annotations.read_only_hint is True
            and tools["observe"].annotations.destructive_hint is False)
    assert tools["lift"].annotations.read_only_hint is False and tools["lift"].annotations.destructive_hint is True
    assert tools["lift"].input_schema["properties"]["height_m"]["maximum"] == 0.4
    ok, failed = tools["observe"].output_schema["anyOf"]  # the envelope: the output, or the typed error
    assert tools["observe"].output_schema["type"] == "object" and "observation_id" in ok["properties"]
    assert failed["properties"]["error"]["required"] == ["kind", "message", "hint"]

    observed = seen["observe"]
    assert not observed.is_error and observed.structured_content["observation_id"].startswith("obs-")
    bad = seen["bad"]
    assert bad.is_error and bad.structured_content["error"]["kind"] == "invalid_input"
    assert "height_m" in bad.content[0].text
    assert not seen["lift"].is_error and seen["progress"] and "lift: TCP at" in seen["progress"][0][1]
    assert seen["cancel_caught"] and not seen["after"].is_error

    (log,) = tmp_path.glob("*.mcap")
    steps = read_episode(log).steps
    assert [(s.tool, s.error["kind"] if s.error else None) for s in steps] == [
        ("observe", None), ("lift", "invalid_input"), ("lift", None), ("lift", "cancelled"), ("observe", None)
    ]


def test_mcp_serves_only_the_allowed_tools(tmp_path):
    async def session() -> tuple:
        async with (stdio_client(_server(tmp_path, "--allow", "reads_only")) as (read, write),
                    ClientSession(read, write) as client):
            await client.initialize()
            names = [t.name for t in (await client.list_tools()).tools]
            refused = await client.call_tool("move_home", {})
            return names, refused

    names, refused = anyio.run(session)
    assert "observe" in names and "move_home" not in names and "lift" not in names
    assert refused.is_error and refused.structured_content["error"]["kind"] == "not_allowed"


def _server_command(log_dir: Path) -> list[str]:
    return [sys.executable, "-m", "maple_agent.cli", "serve-mcp", "--objects", "1", "--log-dir", str(log_dir)]


@pytest.mark.skipif(shutil.which("node") is None,
                    reason="node is not installed: the strict TypeScript client cannot run")
@pytest.mark.skipif(not (STRICT_CLIENT / "node_modules" / "@modelcontextprotocol" / "sdk").is_dir(),
                    reason="the TypeScript MCP SDK is not installed: run `npm ci --prefix tests/strict_mcp`")
def test_a_strict_typescript_client_sees_every_typed_error(tmp_path):
    """The official TypeScript SDK checks every structuredContent against the declared outputSchema,
    error results too; it must get the typed error (kind and hint), not -32602."""
    env = {**os.environ, "PYTHONPATH": str(REPO), "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl")}
    done = subprocess.run(["node", str(STRICT_CLIENT / "client.mjs"), *_server_command(tmp_path)], cwd=REPO, env=env,
                          capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr[-2000:]
    results = {r["name"]: r for r in json.loads(done.stdout.strip().splitlines()[-1])["results"]}
    assert all("thrown" not in r for r in results.values()), results
    assert not results["observe"]["isError"] and results["observe"]["structured"]["observation_id"].startswith("obs-")
    for name, kind in [("lift", "invalid_input"), ("execute_grasp", "unknown_handle"), ("teleport", "unknown_tool")]:
        error = results[name]["structured"]["error"]
        assert results[name]["isError"] and error["kind"] == kind and error["hint"], (name, error)
        assert json.loads(results[name]["text"])["error"]["kind"] == kind


def test_serve_mcp_exits_promptly_when_stdin_closes(tmp_path):
    env = {**os.environ, "PYTHONPATH": str(REPO), "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl")}
    server = subprocess.Popen(_server_command(tmp_path), cwd=REPO, env=env, stdin=subprocess.PIPE,
                              stdout=subprocess.PIPE)
    hello = {"jsonrpc": "2.0", "id": 1, "method": "initialize",
             "params": {"protocolVersion": "2025-06-18", "capabilities": {},
                        "clientInfo": {"name": "t", "version": "1"}}}
    server.stdin.write((json.dumps(hello) + "\n").encode())
    server.stdin.flush()
    assert b'"id":1' in server.stdout.readline()  # serving: the scene is built and the log open
    closed = time.perf_counter()
    server.stdin.close()
    assert server.wait(timeout=30) == 0
    assert time.perf_counter() - closed < 1.0, "serve-mcp kept the client waiting after stdin closed"
    assert list(tmp_path.glob("*.mcap")), "the episode log was not written"
