"""The Toolbox as an MCP server over stdio (``maple-agent serve-mcp``, extra ``[mcp]``).

Any agent that speaks MCP gets the same tools as the Python API and the planners: the
registry's input schemas, the result envelope as the output schema (its output or its
typed error, so a strict client that checks every result against it accepts both;
results come as structured content, and as JSON text for clients that read only text), and the
annotations as MCP hints (reads only → readOnlyHint; moves the robot or changes the
world → destructiveHint). Every call passes ``Toolbox.call``, so it is validated, gated
by the allowlist and the workspace, and logged to the episode's MCAP file.

Long motions report progress (``notifications/progress`` with sim seconds, when the
client asked for it) and stop where they are when the client cancels the request: the
arm is held at its current joints and the call ends as a ``cancelled`` error. The sim
runs 20-30x faster than real time; ``realtime_factor`` paces it (1.0: a real arm's speed)
so that a person watching, or a client deciding to cancel, keeps up with it.

When the episode log fails (its writer died, the disk filled), every later result says so
beside its unchanged structured content: ``_meta["maple-agent/logging"]`` (steps logged,
why), a second text item, and once an MCP log message; ``serve-mcp`` then exits with 4.
"""

from __future__ import annotations

import asyncio
import json
import threading
import time
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from contextlib import contextmanager
from importlib.metadata import PackageNotFoundError, version

from maple_agent.errors import Cancelled, PlannerError
from maple_agent.skills.registry import JSON_SCHEMA_DIALECT, Skill
from maple_agent.skills.toolbox import Toolbox

PROGRESS_PERIOD = 0.1  # s of sim time between progress notifications
LOGGING_META = "maple-agent/logging"  # a result's _meta key once the episode log failed: LogStatus.to_dict()
INSTRUCTIONS = (
    "Tools of a simulated Franka Panda over a tabletop. Images, masks and grasps travel as handles "
    "(observation_id, mask_id, grasp_id). A pick: observe, detect_grasp, execute_grasp, lift, verify_grasp. "
    "Results are {ok: true, ...} or a typed error {ok: false, error: {kind, message, hint}}."
)


def _package_version() -> str:
    try:
        return version("maple-agent")
    except PackageNotFoundError:
        return "0"


def mcp_tool(skill: Skill):
    """The MCP description of one tool: schemas and annotations from the registry."""
    import mcp_types as types

    notes = skill.annotations
    # The whole envelope, the typed error included: strict clients (the TypeScript SDK) check
    # every structuredContent against it, error results too, and refuse a result it does not admit.
    output = {"$schema": JSON_SCHEMA_DIALECT, "type": "object", "anyOf": skill.result_schema["anyOf"]}
    return types.Tool(
        name=skill.name,
        description=skill.description,
        input_schema={k: v for k, v in skill.input_schema.items() if k != "$schema"},
        output_schema=output,
        annotations=types.ToolAnnotations(
            title=skill.name.replace("_", " "),
            read_only_hint=notes.reads_only,
            destructive_hint=notes.changes_world,
            idempotent_hint=notes.reads_only,
            open_world_hint=False,
        ),
    )


@contextmanager
def _watched(toolbox: Toolbox, on_tick: Callable[[], None]):
    """Call ``on_tick`` after every control tick of the motions while the block runs."""
    motions = toolbox.motions
    previous = motions.on_tick

    def tick(world) -> None:
        if previous is not None:
            previous(world)
        on_tick()

    motions.on_tick = tick
    try:
        yield
    finally:
        motions.on_tick = previous


class McpToolbox:
    """Serves one Toolbox's (allowed) tools; calls run one at a time on one worker thread.

    One thread, always the same: the Toolbox and the world are not thread-safe, and the
    renderer's OpenGL context belongs to the thread that made it (so the world is also
    closed there when serving ends).
    """

    def __init__(self, toolbox: Toolbox, realtime_factor: float | None = None) -> None:
        if realtime_factor is not None and not realtime_factor > 0:
            raise PlannerError(f"realtime_factor must be > 0 (sim seconds per wall second), got {realtime_factor}")
        self.toolbox = toolbox
        self.realtime_factor = realtime_factor
        self.worker = ThreadPoolExecutor(max_workers=1, thread_name_prefix="maple-mcp")
        self.told_log_failed = False

    def server(self):
        try:
            import mcp_types as types
            from mcp.server import Server
        except ImportError:
            raise PlannerError("the mcp package is not installed", hint="pip install 'maple-agent[mcp]'") from None
        toolbox, pace = self.toolbox, self.realtime_factor

        async def list_tools(ctx, params) -> types.ListToolsResult:
            return types.ListToolsResult(tools=[mcp_tool(s) for s in toolbox.skills()])

        async def call_tool(ctx, params) -> types.CallToolResult:
            loop = asyncio.get_running_loop()
            cancel = threading.Event()
            last = [toolbox.world.time]
            start, wall_start = toolbox.world.time, time.perf_counter()

            def on_tick() -> None:
                world = toolbox.world
                if pace is not None:
                    time.sleep(max(0.0, (world.time - start) / pace - (time.perf_counter() - wall_start)))
                if cancel.is_set():
                    world.command_arm(world.arm_q())  # hold where it is
                    raise Cancelled(f"{params.name} was cancelled by the client "
                                    f"after {world.time - start:.2f} s of motion")
                if world.time - last[0] >= PROGRESS_PERIOD:
                    last[0] = world.time
                    where = [round(float(x), 3) for x in world.tcp_pose().position]
                    sent = ctx.session.report_progress(world.time - start, None, f"{params.name}: TCP at {where}")
                    asyncio.run_coroutine_threadsafe(sent, loop).result(timeout=10)

            def work() -> dict:
                with _watched(toolbox, on_tick):
                    return toolbox.call(params.name, params.arguments)

            try:
                result = await loop.run_in_executor(self.worker, work)
            except asyncio.CancelledError:
                cancel.set()  # the worker stops at its next tick and logs the cancelled call
                raise
            content, meta = [types.TextContent(text=json.dumps(result))], None
            status = toolbox.log_status() if toolbox.recorder_error else None
            if status is not None and not status.ok:
                # The result itself stays as its schema says; the log's failure rides beside it.
                content.append(types.TextContent(text=status.describe()))
                meta = {LOGGING_META: status.to_dict()}
                await self._tell_once(ctx, status)
            return types.CallToolResult(content=content, structured_content=result, is_error=not result["ok"],
                                        meta=meta)

        return Server("maple-agent", version=_package_version(), instructions=INSTRUCTIONS,
                      on_list_tools=list_tools, on_call_tool=call_tool)

    async def _tell_once(self, ctx, status) -> None:
        """An MCP log message (level error) the first time a result finds the log failed."""
        if self.told_log_failed:
            return
        self.told_log_failed = True
        try:
            await ctx.session.send_log_message("error", status.to_dict(), logger="maple-agent")
        except Exception:  # a client that takes no log messages still has the result's _meta and text
            pass

    def serve_stdio(self) -> None:
        """Serve over stdin/stdout until the client closes the connection."""
        import anyio
        from mcp.server.stdio import stdio_server

        server = self.server()

        async def main() -> None:
            async with stdio_server() as (read, write):
                await server.run(read, write, server.create_initialization_options())

        try:
            anyio.run(main)  # the asyncio backend: call_tool awaits the worker through the loop
        finally:
            self.worker.submit(self.toolbox.world.close).result()
            self.worker.shutdown()
