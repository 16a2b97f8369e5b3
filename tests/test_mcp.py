"""``maple-agent serve-mcp`` through a real MCP client session over stdio: the tools listed with
their schemas and annotations, calls with structured results and typed errors, progress
during a motion, a cancelled motion, and every call on the episode log."""

from __future__ import annotations

import os
import sys
from pathlib import Path

import anyio
from mcp import ClientSession, StdioServerParameters
from mcp.client.stdio import stdio_client

from maple_agent.episode.audit import read_episode

REPO = Path(__file__).resolve().parents[1]


def _server(log_dir: Path, *extra: str) -> StdioServerParameters:
    env = {"PYTHONPATH": os.pathsep.join(p for p in (str(REPO), os.environ.get("PYTHONPATH", "")) if p),
           "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl")}
    return StdioServerParameters(command=sys.executable, cwd=str(REPO), env=env,
                                 args=["-m", "maple_agent.cli", "serve-mcp", "--seed", "3", "--objects", "2",
                                       "--log-dir", str(log_dir), *extra])


def test_mcp_lists_and_calls_the_tools_over_stdio(tmp_path):
    seen: dict = {}

    async def session() -> None:  # at real-time pace, so the cancel lands mid-lift however busy the machine
        async with stdio_client(_server(tmp_path, "--realtime-factor", "1")) as (read, write), ClientSession(read, write) as client:
            await client.initialize()
            tools = {t.name: t for t in (await client.list_tools()).tools}
            seen["tools"] = tools
            seen["observe"] = await client.call_tool("observe", {"cameras": ["overhead"]})  # checked against its outputSchema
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
    assert tools["observe"].annotations.read_only_hint is True and tools["observe"].annotations.destructive_hint is False
    assert tools["lift"].annotations.read_only_hint is False and tools["lift"].annotations.destructive_hint is True
    assert tools["lift"].input_schema["properties"]["height_m"]["maximum"] == 0.4
    assert tools["observe"].output_schema["type"] == "object" and "observation_id" in tools["observe"].output_schema["properties"]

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
        async with stdio_client(_server(tmp_path, "--allow", "reads_only")) as (read, write), ClientSession(read, write) as client:
            await client.initialize()
            names = [t.name for t in (await client.list_tools()).tools]
            refused = await client.call_tool("move_home", {})
            return names, refused

    names, refused = anyio.run(session)
    assert "observe" in names and "move_home" not in names and "lift" not in names
    assert refused.is_error and refused.structured_content["error"]["kind"] == "not_allowed"
