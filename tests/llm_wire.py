"""A local LLM server for tests: OpenAI chat completions and Anthropic messages on 127.0.0.1.

It speaks the real wire formats (the official clients parse its answers) and answers
from a script: each turn is a function of the request body that returns either a list
of tool calls ``(name, arguments)`` — arguments as the raw JSON text (OpenAI) or the
decoded input (Anthropic) — or a final text. Every request body is kept for the test.
"""

from __future__ import annotations

import json
import threading
from collections.abc import Callable
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from typing import Any

Turn = Callable[[dict], "list[tuple[str, Any]] | str"]


class ScriptedLLM:
    def __init__(self, script: list[Turn]) -> None:
        self.script = list(script)
        self.requests: list[dict] = []
        self.paths: list[str] = []
        server = self

        class Handler(BaseHTTPRequestHandler):
            def do_POST(self) -> None:  # noqa: N802 (http.server's name)
                body = json.loads(self.rfile.read(int(self.headers["Content-Length"])))
                server.requests.append(body)
                server.paths.append(self.path)
                if not server.script:
                    self._send(500, {"error": {"message": "script exhausted", "type": "server_error"}})
                    return
                turn = server.script.pop(0)(body)
                if self.path.endswith("/chat/completions"):
                    self._send(200, _openai(turn, body, len(server.requests)))
                elif self.path.endswith("/messages"):
                    self._send(200, _anthropic(turn, body, len(server.requests)))
                else:
                    self._send(404, {"error": {"message": f"no route {self.path}"}})

            def _send(self, status: int, payload: dict) -> None:
                data = json.dumps(payload).encode()
                self.send_response(status)
                self.send_header("Content-Type", "application/json")
                self.send_header("Content-Length", str(len(data)))
                self.end_headers()
                self.wfile.write(data)

            def log_message(self, *args) -> None:
                pass

        self.httpd = ThreadingHTTPServer(("127.0.0.1", 0), Handler)
        self.thread = threading.Thread(target=self.httpd.serve_forever, daemon=True)

    @property
    def url(self) -> str:
        return f"http://127.0.0.1:{self.httpd.server_address[1]}"

    def __enter__(self) -> ScriptedLLM:
        self.thread.start()
        return self

    def __exit__(self, *exc) -> None:
        self.httpd.shutdown()
        self.httpd.server_close()


def _openai(turn, body: dict, n: int) -> dict:
    if isinstance(turn, str):
        message, reason = {"role": "assistant", "content": turn}, "stop"
    else:
        message = {"role": "assistant", "content": None, "tool_calls": [
            {"id": f"call_{n}_{i}", "type": "function", "function": {"name": name, "arguments": arguments}}
            for i, (name, arguments) in enumerate(turn)
        ]}
        reason = "tool_calls"
    return {"id": f"chatcmpl-{n}", "object": "chat.completion", "created": 1_700_000_000, "model": body["model"],
            "choices": [{"index": 0, "message": message, "finish_reason": reason, "logprobs": None}],
            "usage": {"prompt_tokens": 10, "completion_tokens": 5, "total_tokens": 15}}


def _anthropic(turn, body: dict, n: int) -> dict:
    if isinstance(turn, str):
        content, reason = [{"type": "text", "text": turn}], "end_turn"
    else:
        content = [{"type": "tool_use", "id": f"toolu_{n}_{i}", "name": name, "input": arguments}
                   for i, (name, arguments) in enumerate(turn)]
        reason = "tool_use"
    return {"id": f"msg_{n}", "type": "message", "role": "assistant", "model": body["model"], "content": content,
            "stop_reason": reason, "stop_sequence": None, "usage": {"input_tokens": 10, "output_tokens": 5}}


def last_tool_results(body: dict) -> list[dict]:
    """The tool results the client sent in this request (either protocol), decoded."""
    messages = body["messages"]
    if messages and messages[-1].get("role") == "tool":
        found = []
        for message in reversed(messages):
            if message.get("role") != "tool":
                break
            found.insert(0, json.loads(message["content"]))
        return found
    last = messages[-1] if messages else {}
    if isinstance(last.get("content"), list):
        return [json.loads(b["content"]) for b in last["content"] if b.get("type") == "tool_result"]
    return []


def offered_tools(body: dict) -> list[str]:
    """The tool names a request offered the model (either protocol)."""
    return [t["function"]["name"] if "function" in t else t["name"] for t in body.get("tools", [])]
