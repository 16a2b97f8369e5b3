"""The LLM planner: a model gets the tools' schemas and drives the Toolbox through tool calls.

Two wire protocols, through their official clients (extra ``[llm]``): OpenAI-compatible
chat completions (OpenAI, vLLM, Ollama, llama.cpp servers — local open-weight models)
and Anthropic's messages API. Configured from the environment (``LLMConfig.from_env``):

    MAPLE_LLM_PROVIDER   openai (default) | anthropic
    MAPLE_LLM_MODEL      the model name, e.g. qwen2.5:7b-instruct, claude-sonnet-4-5
    MAPLE_LLM_BASE_URL   e.g. http://localhost:11434/v1 (Ollama); default: the provider's
    MAPLE_LLM_API_KEY    else OPENAI_API_KEY / ANTHROPIC_API_KEY; not needed for local servers
    MAPLE_LLM_TIMEOUT    seconds one request may take (default 120; a local model loading may need more)

Every tool call passes ``Toolbox.call`` (validated, gated by the allowlist, logged), and
its result — the output, or the typed error with its hint — goes back to the model as
the tool's answer, so a malformed call or a call to a tool it may not use is something
the model reads and corrects, not a crash. A step budget bounds the tool calls.
"""

from __future__ import annotations

import json
import math
import os
import socket
import time
import urllib.parse
from dataclasses import dataclass, field
from typing import Any, Literal

from pydantic import BaseModel, Field

from maple_agent.agent.runner import StepSummary
from maple_agent.errors import MapleAgentError, PlannerError, StepBudgetExceeded
from maple_agent.skills.registry import Skill
from maple_agent.skills.toolbox import Toolbox, anthropic_tools, openai_tools

Provider = Literal["openai", "anthropic"]
DEFAULT_MAX_STEPS = 20
DEFAULT_TIMEOUT_S = 120.0
TIMEOUT_ENV = "MAPLE_LLM_TIMEOUT"
# Where each client goes without a base URL; the Anthropic client adds /v1/messages itself.
DEFAULT_ENDPOINTS = {"openai": "https://api.openai.com/v1", "anthropic": "https://api.anthropic.com"}
PROXY_ENV = ("HTTPS_PROXY", "https_proxy", "HTTP_PROXY", "http_proxy", "ALL_PROXY", "all_proxy")

SYSTEM_PROMPT = """\
You control a simulated Franka Panda arm over a tabletop through tools. Images, masks and
grasps stay on the robot and are passed by handle (observation_id, mask_id, grasp_id);
use only handles that a tool returned in this conversation.
A pick is: observe -> detect_grasp(query, observation_id) -> execute_grasp(grasp_id of the
first candidate) -> lift -> verify_grasp. To put an object on another, segment the
destination first (segment_target), then pick, then place(mask_id=...), then move_home.
Every tool answers with JSON: {"ok": true, ...} or {"ok": false, "error": {"kind",
"message", "hint"}}. On an error, read its kind and hint and correct your next call
(after a failed grasp: open_gripper, then try the next grasp_id or observe again).
Call tools one at a time. When the task is done, or cannot be done, answer in one short
sentence without calling a tool."""


@dataclass(frozen=True)
class LLMConfig:
    """Which model to ask, where, and how many tool calls it may make."""

    provider: Provider = "openai"
    model: str = ""
    base_url: str | None = None
    api_key: str | None = None
    max_steps: int = DEFAULT_MAX_STEPS
    max_tokens: int = 1024
    temperature: float = 0.0  # chat completions only (the messages API of anthropic 2.x takes none)
    timeout_s: float = DEFAULT_TIMEOUT_S

    @property
    def endpoint(self) -> str:
        """The base URL the client is given. For Anthropic without a trailing ``/v1``: its client
        appends ``/v1/messages``, and the README's ``…/v1`` would otherwise ask ``/v1/v1/messages``."""
        url = (self.base_url or DEFAULT_ENDPOINTS[self.provider]).rstrip("/")
        return url.removesuffix("/v1") if self.provider == "anthropic" else url

    def probe(self) -> None:
        """Open (and close) a connection to the endpoint: a wrong URL fails here in a moment,
        before a scene is built. Skipped behind a proxy, where only the client knows the way."""
        if any(os.environ.get(name) for name in PROXY_ENV):
            return
        url = urllib.parse.urlsplit(self.endpoint)
        try:
            port = url.port or (443 if url.scheme == "https" else 80)
            socket.create_connection((url.hostname or "", port), timeout=min(self.timeout_s, 10.0)).close()
        except (OSError, ValueError) as error:
            raise unreachable(self, error) from None

    @classmethod
    def from_env(cls, environ: dict[str, str] | None = None, **overrides: Any) -> LLMConfig:
        """The configuration from ``MAPLE_LLM_*`` (and the providers' own key variables); ``overrides`` win."""
        env = os.environ if environ is None else environ
        given = {k: v for k, v in overrides.items() if v is not None}
        provider = given.pop("provider", env.get("MAPLE_LLM_PROVIDER", "openai"))
        if provider not in ("openai", "anthropic"):
            raise PlannerError(f"unknown LLM provider {provider!r}; choose openai (also vLLM, Ollama, llama.cpp) or "
                               "anthropic")
        fallback_key = "ANTHROPIC_API_KEY" if provider == "anthropic" else "OPENAI_API_KEY"
        config = cls(
            provider=provider,
            model=given.pop("model", env.get("MAPLE_LLM_MODEL", "")),
            base_url=given.pop("base_url", env.get("MAPLE_LLM_BASE_URL")),
            api_key=given.pop("api_key", env.get("MAPLE_LLM_API_KEY") or env.get(fallback_key)),
            timeout_s=given.pop("timeout_s", _seconds(env.get(TIMEOUT_ENV))),
            **given,
        )
        if not config.model:
            raise PlannerError("no model named", hint="set MAPLE_LLM_MODEL (or pass --model), e.g. qwen2.5:7b-instruct")
        if not config.api_key and not config.base_url:
            raise PlannerError(f"no API key for {provider}",
                               hint=f"set MAPLE_LLM_API_KEY or {fallback_key}, or MAPLE_LLM_BASE_URL for a local "
                                    "server")
        if config.max_steps < 1:
            raise PlannerError(f"max_steps must be at least 1, got {config.max_steps}")
        if not (isinstance(config.timeout_s, (int, float)) and math.isfinite(config.timeout_s)
                and config.timeout_s > 0):
            raise PlannerError(f"the LLM timeout must be a positive number of seconds, got {config.timeout_s!r}",
                               hint=f"set {TIMEOUT_ENV} or --llm-timeout to e.g. 300")
        return config


def _seconds(text: str | None) -> float:
    if text is None or not text.strip():
        return DEFAULT_TIMEOUT_S
    try:
        return float(text)
    except ValueError:
        raise PlannerError(f"{TIMEOUT_ENV}={text!r} is not a number of seconds",
                           hint=f"e.g. {TIMEOUT_ENV}=300") from None


def unreachable(config: LLMConfig, error: BaseException) -> PlannerError:
    """The typed error for a request that got no answer: where it went, and what to do."""
    if "Timeout" in type(error).__name__ or isinstance(error, TimeoutError):
        return PlannerError(
            f"the model at {config.endpoint} did not answer within {config.timeout_s:g} s",
            hint=f"A slow or still-loading model needs longer: set {TIMEOUT_ENV}=600 or pass --llm-timeout 600.",
        )
    return PlannerError(
        f"could not connect to the model at {config.endpoint}: {type(error).__name__}: {error}",
        hint="Check that the server runs and that MAPLE_LLM_BASE_URL (or --base-url) points at it, "
             "e.g. http://localhost:11434/v1 for Ollama.",
    )


@dataclass(frozen=True)
class ToolCall:
    """One tool call as the model sent it; ``arguments`` raw (a JSON string, or what the API decoded)."""

    id: str
    name: str
    arguments: Any


@dataclass
class Reply:
    text: str
    calls: list[ToolCall] = field(default_factory=list)


def _client_import(module: str):
    try:
        return __import__(module)
    except ImportError:
        raise PlannerError(f"the {module} client library is not installed",
                           hint="pip install 'maple-agent[llm]'") from None


class OpenAIChat:
    """A conversation over OpenAI-compatible chat completions with tool calling."""

    def __init__(self, config: LLMConfig, skills: list[Skill], instruction: str) -> None:
        openai = _client_import("openai")
        self.config = config
        self.client = openai.OpenAI(base_url=config.endpoint, api_key=config.api_key or "not-needed",
                                    max_retries=0, timeout=config.timeout_s)
        self.connection_errors = (openai.APIConnectionError,)  # its timeout error is one of them
        self.tools = openai_tools(skills)
        self.messages: list[dict] = [{"role": "system", "content": SYSTEM_PROMPT},
                                     {"role": "user", "content": instruction}]

    def reply(self) -> Reply:
        response = self.client.chat.completions.create(
            model=self.config.model, messages=self.messages, tools=self.tools, tool_choice="auto",
            temperature=self.config.temperature, max_tokens=self.config.max_tokens,
        )
        if not response.choices:
            raise PlannerError("the model answered with no choices")
        message = response.choices[0].message
        calls = [ToolCall(c.id, c.function.name, c.function.arguments) for c in message.tool_calls or []]
        said: dict[str, Any] = {"role": "assistant", "content": message.content or ""}
        if calls:
            said["tool_calls"] = [{"id": c.id, "type": "function",
                                   "function": {"name": c.name, "arguments": _as_text(c.arguments)}}
                                  for c in calls]
        self.messages.append(said)
        return Reply(message.content or "", calls)

    def answer(self, results: list[tuple[ToolCall, dict]]) -> None:
        for call, result in results:
            self.messages.append({"role": "tool", "tool_call_id": call.id, "content": json.dumps(result)})


class AnthropicChat:
    """A conversation over Anthropic's messages API with tool use."""

    def __init__(self, config: LLMConfig, skills: list[Skill], instruction: str) -> None:
        anthropic = _client_import("anthropic")
        self.config = config
        self.client = anthropic.Anthropic(base_url=config.endpoint, api_key=config.api_key or "not-needed",
                                          max_retries=0, timeout=config.timeout_s)
        self.connection_errors = (anthropic.APIConnectionError,)  # its timeout error is one of them
        self.tools = anthropic_tools(skills)
        self.messages: list[dict] = [{"role": "user", "content": instruction}]

    def reply(self) -> Reply:
        response = self.client.messages.create(
            model=self.config.model, system=SYSTEM_PROMPT, messages=self.messages, tools=self.tools,
            max_tokens=self.config.max_tokens,
        )
        text = " ".join(b.text for b in response.content if b.type == "text")
        calls = [ToolCall(b.id, b.name, b.input) for b in response.content if b.type == "tool_use"]
        blocks: list[dict] = [{"type": "text", "text": text}] if text else []
        blocks += [{"type": "tool_use", "id": c.id, "name": c.name,
                    "input": c.arguments if isinstance(c.arguments, dict) else {}}
                   for c in calls]
        self.messages.append({"role": "assistant", "content": blocks or [{"type": "text", "text": ""}]})
        return Reply(text, calls)

    def answer(self, results: list[tuple[ToolCall, dict]]) -> None:
        self.messages.append({"role": "user", "content": [
            {"type": "tool_result", "tool_use_id": call.id, "content": json.dumps(result), "is_error": not result["ok"]}
            for call, result in results
        ]})


CHATS = {"openai": OpenAIChat, "anthropic": AnthropicChat}


def _as_text(arguments: Any) -> str:
    return arguments if isinstance(arguments, str) else json.dumps(arguments)


class LLMRunSummary(BaseModel):
    """What happened when the LLM planner ran: outcome, tool calls, the model's last words."""

    planner: str = "llm"
    provider: str
    model: str
    episode_id: str
    instruction: str
    success: bool = Field(description="the model finished within the step budget and its last tool call succeeded")
    error: dict | None = Field(description="why it stopped short: step_budget, planner, or the last call's typed error")
    final_text: str
    turns: int
    tool_calls: int
    steps: list[StepSummary]
    duration_s: float
    log_path: str | None

    def to_dict(self) -> dict:
        return self.model_dump(mode="json")


class LLMPlanner:
    """Runs an instruction by letting a model call the Toolbox's (allowed) tools."""

    def __init__(self, config: LLMConfig) -> None:
        self.config = config

    def run(self, toolbox: Toolbox, instruction: str) -> LLMRunSummary:
        config = self.config
        first_step = toolbox.last_step
        start = time.perf_counter()
        chat = CHATS[config.provider](config, toolbox.skills(), instruction)
        toolbox.log("info", f"llm planner ({config.provider} {config.model}) starts: {instruction!r}")
        used, turns, text, error, last = 0, 0, "", None, None
        while True:
            turns += 1
            try:
                reply = chat.reply()
            except MapleAgentError as failure:
                error = failure.to_dict()
                break
            except chat.connection_errors as failure:  # no answer: refused, unresolvable, or too slow
                error = unreachable(config, failure).to_dict()
                break
            except Exception as failure:  # the client's HTTP and protocol errors
                error = PlannerError(f"the model at {config.endpoint} could not be asked: {type(failure).__name__}: "
                                     f"{failure}").to_dict()
                break
            text = reply.text
            if not reply.calls:
                break
            if used + len(reply.calls) > config.max_steps:
                error = StepBudgetExceeded(
                    f"the model asked for {used + len(reply.calls)} tool calls; the budget is "
                    f"{config.max_steps}").to_dict()
                break
            results = []
            for call in reply.calls:
                last = toolbox.call(call.name, call.arguments)
                results.append((call, last))
            used += len(reply.calls)
            chat.answer(results)
        if error is None and last is not None and not last["ok"]:
            error = last["error"]
        if error is not None:
            toolbox.log("error", f"llm planner stopped: {error['kind']}: {error['message']}")
        else:
            toolbox.log("info", f"llm planner finished after {used} tool calls: {text}")
        return LLMRunSummary(
            provider=config.provider, model=config.model, episode_id=toolbox.episode_id, instruction=instruction,
            success=error is None, error=error, final_text=text, turns=turns, tool_calls=used,
            steps=[StepSummary(step=r.step, tool=r.name, attempt=r.attempt, parent=r.parent, ok=r.ok,
                               duration_s=r.duration_s, error_kind=r.error_kind)
                   for r in toolbox.history if r.step > first_step],
            duration_s=time.perf_counter() - start,
            log_path=str(toolbox.log_path) if toolbox.log_path else None,
        )
