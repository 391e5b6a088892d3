"""A scripted loopback HTTP server and the three providers' wire formats, for judge tests.

The server records every request and answers from a script: a queue of replies for POSTs
(generation) and one reply for GETs (model look-ups). Reply bodies are built here in each
provider's JSON, so the real SDKs parse them as they would the real services'.
"""

from __future__ import annotations

import base64
import json
import socket
import threading
import time
from collections import deque
from dataclasses import dataclass, field
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from typing import Any

from goalladder.judges.prompt import decode_png


@dataclass
class Reply:
    status: int = 200
    body: Any = None
    headers: dict[str, str] = field(default_factory=dict)
    delay_s: float = 0.0


@dataclass
class Recorded:
    method: str
    path: str
    headers: dict[str, str]
    body: bytes

    def json(self) -> Any:
        return json.loads(self.body) if self.body else None


class LoopbackServer:
    """``post(*replies)`` queues generation replies (the last one repeats); ``gets`` queues
    GET replies, then ``get`` answers every GET. ``requests`` lists what arrived, ``posts``
    the POSTs only."""

    def __init__(self) -> None:
        self.requests: list[Recorded] = []
        self._posts: deque[Reply] = deque([Reply(500, {"error": {"message": "no script"}})])
        self.get: Reply = Reply(200, {})
        self.gets: deque[Reply] = deque()
        self._lock = threading.Lock()
        server = self

        class Handler(BaseHTTPRequestHandler):
            protocol_version = "HTTP/1.1"

            def _answer(self) -> None:
                length = int(self.headers.get("content-length") or 0)
                body = self.rfile.read(length) if length else b""
                headers = {k.lower(): v for k, v in self.headers.items()}
                reply = server._record(Recorded(self.command, self.path, headers, body))
                if reply.delay_s:
                    time.sleep(reply.delay_s)
                payload = (
                    reply.body if isinstance(reply.body, bytes) else json.dumps(reply.body).encode()
                )
                try:
                    self.send_response(reply.status)
                    self.send_header("content-type", "application/json")
                    self.send_header("content-length", str(len(payload)))
                    for name, value in reply.headers.items():
                        self.send_header(name, value)
                    self.end_headers()
                    self.wfile.write(payload)
                except (BrokenPipeError, ConnectionResetError):
                    pass  # the client timed out and left

            do_GET = do_POST = _answer

            def log_message(self, *args: object) -> None:
                pass

        self._server = ThreadingHTTPServer(("127.0.0.1", 0), Handler)
        self._server.daemon_threads = True
        self._server.block_on_close = False
        self._thread = threading.Thread(
            target=self._server.serve_forever, kwargs={"poll_interval": 0.02}, daemon=True
        )
        self._thread.start()

    @property
    def url(self) -> str:
        host, port = self._server.server_address[:2]
        return f"http://{host!s}:{port}"

    def post(self, *replies: Reply) -> None:
        with self._lock:
            self._posts = deque(replies)

    @property
    def posts(self) -> list[Recorded]:
        return [r for r in self.requests if r.method == "POST"]

    def _record(self, request: Recorded) -> Reply:
        with self._lock:
            self.requests.append(request)
            if request.method != "POST":
                if self.gets:  # a scripted sequence of GET replies first
                    return self.gets.popleft()
                return self.get
            return self._posts.popleft() if len(self._posts) > 1 else self._posts[0]

    def close(self) -> None:
        self._server.shutdown()
        self._server.server_close()


def closed_port_url() -> str:
    """A loopback URL where nothing listens."""
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        port = sock.getsockname()[1]
    return f"http://127.0.0.1:{port}"


# --- Gemini -----------------------------------------------------------------------------


def gemini_text(text: str | None, finish: str = "STOP", tokens: tuple[int, int] = (1000, 50)):
    parts = [] if text is None else [{"text": text}]
    candidate: dict[str, Any] = {"finishReason": finish, "index": 0}
    if parts:
        candidate["content"] = {"role": "model", "parts": parts}
    return {
        "candidates": [candidate],
        "usageMetadata": {
            "promptTokenCount": tokens[0],
            "candidatesTokenCount": tokens[1],
            "totalTokenCount": sum(tokens),
        },
    }


def gemini_blocked_prompt() -> dict[str, Any]:
    return {
        "promptFeedback": {"blockReason": "SAFETY"},
        "usageMetadata": {"promptTokenCount": 900, "totalTokenCount": 900},
    }


def gemini_error(code: int, message: str = "error") -> dict[str, Any]:
    status = {429: "RESOURCE_EXHAUSTED", 503: "UNAVAILABLE", 404: "NOT_FOUND"}.get(code, "ERROR")
    return {"error": {"code": code, "message": message, "status": status}}


def gemini_images(body: dict[str, Any]) -> list[tuple[str, bytes]]:
    """(text just before, PNG bytes) for each inline image of a generateContent request."""
    parts = [part for content in body["contents"] for part in content["parts"]]
    found, last_text = [], ""
    for part in parts:
        if "text" in part:
            last_text = part["text"]
        inline = part.get("inlineData") or part.get("inline_data")
        if inline:
            assert (inline.get("mimeType") or inline.get("mime_type")) == "image/png"
            data = inline["data"]
            found.append((last_text, base64.urlsafe_b64decode(data + "=" * (-len(data) % 4))))
    return found


# --- OpenAI-compatible ------------------------------------------------------------------


def openai_text(
    text: str | None,
    finish: str = "stop",
    tokens: tuple[int, int] = (1000, 50),
    refusal: str | None = None,
):
    message: dict[str, Any] = {"role": "assistant", "content": text}
    if refusal is not None:
        message["refusal"] = refusal
    return {
        "id": "chatcmpl-1",
        "object": "chat.completion",
        "created": 0,
        "model": "m",
        "choices": [{"index": 0, "message": message, "finish_reason": finish}],
        "usage": {
            "prompt_tokens": tokens[0],
            "completion_tokens": tokens[1],
            "total_tokens": sum(tokens),
        },
    }


def openai_error(message: str = "error", kind: str = "server_error") -> dict[str, Any]:
    return {"error": {"message": message, "type": kind, "param": None, "code": kind}}


def openai_models(*ids: str) -> dict[str, Any]:
    return {
        "object": "list",
        "data": [{"id": i, "object": "model", "created": 0, "owned_by": "x"} for i in ids],
    }


def openai_images(body: dict[str, Any]) -> list[tuple[str, bytes]]:
    found, last_text = [], ""
    for item in body["messages"][0]["content"]:
        if item["type"] == "text":
            last_text = item["text"]
        elif item["type"] == "image_url":
            prefix, data = item["image_url"]["url"].split(",", 1)
            assert prefix == "data:image/png;base64"
            found.append((last_text, base64.b64decode(data)))
    return found


# --- Anthropic --------------------------------------------------------------------------


def anthropic_text(
    text: str | None, stop: str = "end_turn", tokens: tuple[int, int] = (1000, 50)
) -> dict[str, Any]:
    content = [] if text is None else [{"type": "text", "text": text}]
    return {
        "id": "msg_1",
        "type": "message",
        "role": "assistant",
        "model": "m",
        "content": content,
        "stop_reason": stop,
        "stop_sequence": None,
        "usage": {"input_tokens": tokens[0], "output_tokens": tokens[1]},
    }


def anthropic_error(kind: str = "api_error", message: str = "error") -> dict[str, Any]:
    return {"type": "error", "error": {"type": kind, "message": message}}


def anthropic_model(model: str) -> dict[str, Any]:
    return {
        "type": "model",
        "id": model,
        "display_name": model,
        "created_at": "2025-10-01T00:00:00Z",
    }


def anthropic_images(body: dict[str, Any]) -> list[tuple[str, bytes]]:
    found, last_text = [], ""
    for block in body["messages"][0]["content"]:
        if block["type"] == "text":
            last_text = block["text"]
        elif block["type"] == "image":
            assert block["source"]["media_type"] == "image/png"
            found.append((last_text, base64.b64decode(block["source"]["data"])))
    return found


def first_pixel(png: bytes) -> list[int]:
    return decode_png(png)[0, 0].tolist()
