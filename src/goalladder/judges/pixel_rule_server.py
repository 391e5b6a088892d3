"""A tiny OpenAI-compatible server that judges frame pairs with a pixel rule, on loopback.

It lets a GoalLadder run exercise the real VLM path (OpenAI SDK, HTTP, PNG encoding, parsing,
cache, retries, query log) end to end with no model and no network::

    python -m goalladder.judges.pixel_rule_server --port 8765 --rule cartpole
    goalladder train --env cartpole --judge.kind openai --judge.base-url http://127.0.0.1:8765/v1

``POST /v1/chat/completions`` decodes the two PNG data URLs of the message (in order) and
answers ``{"reasoning": ..., "answer": 1|2|0}`` by the rule:

- ``cartpole``: the image whose pole is more vertical wins. The pole is found by its brown
  colour; as the frame follows the cart, the horizontal distance between the pole's centre of
  mass and the image centre grows with |angle|. Equal within 0.2% of the width: 0.
- ``random``: 1 or 2 at random. ``first`` / ``second``: always 1 / 2 (a fully position-biased
  judge, for trying swap-order debiasing).

``--mistake-rate`` flips decided answers at random. ``--fault-rate`` makes that share of the
chat requests fail the ways providers fail, drawn from ``--faults`` (default all of
:data:`FAULTS`): a 429 storm (that request and the next few get 429 with ``retry-after``), a
500 or a 503, a timeout (no answer for longer than any client waits), a slow answer (2 s), a
truncated body, a garbage body with status 200, a dropped connection. ``faults_injected``
counts them by kind; ``requests`` counts the answers actually judged.

The server binds loopback only, answers to any model name and lists ``pixel-rule`` plus
``--model`` names (default: the openai judge's default model, so the start-up probe passes
without ``--judge.model``). Usage counts are rough estimates.
"""

from __future__ import annotations

import argparse
import base64
import ipaddress
import json
import random
import re
import socket
import sys
import threading
import time
from collections.abc import Callable, Sequence
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from typing import Any

import numpy as np

from goalladder.judges.config import DEFAULT_MODELS
from goalladder.judges.prompt import decode_png

FAULTS = ("429", "500", "503", "timeout", "slow", "truncated", "garbage", "drop")
_STORM = 4  # requests a 429 storm lasts
_TIMEOUT_S = 30.0
_SLOW_S = 2.0

Rule = Callable[[np.ndarray, np.ndarray, random.Random], tuple[int, str]]

_TIE_FRACTION = 0.002
_TOKENS_PER_IMAGE = 258  # what Gemini bills for an image up to 384 px


def pole_tilt(frame: np.ndarray) -> float | None:
    """Horizontal offset of the pole's centre of mass from the image centre, as a fraction of
    the width (0: upright); None when no pole is visible."""
    pixels = frame.astype(np.float32)
    red, green, blue = pixels[..., 0], pixels[..., 1], pixels[..., 2]
    # Brown (202, 152, 101), also blended into white or black at the edges: red > green > blue.
    weight = np.clip((red - blue - 40.0) / 61.0, 0.0, 1.0) * (red >= green) * (green >= blue)
    total = float(weight.sum())
    if total < 1.0:
        return None
    columns = np.arange(frame.shape[1], dtype=np.float32) + 0.5
    centre = float((weight.sum(axis=0) * columns).sum() / total)
    return abs(centre - frame.shape[1] / 2) / frame.shape[1]


def cartpole_rule(first: np.ndarray, second: np.ndarray, rng: random.Random) -> tuple[int, str]:
    tilts = pole_tilt(first), pole_tilt(second)
    if tilts[0] is None or tilts[1] is None:
        return 0, "I cannot find the pole in both images."
    reasoning = f"Pole tilt: Image 1 {tilts[0]:.4f}, Image 2 {tilts[1]:.4f} of the width."
    if abs(tilts[0] - tilts[1]) < _TIE_FRACTION:
        return 0, reasoning + " No clear difference."
    return (1 if tilts[0] < tilts[1] else 2), reasoning


RULES: dict[str, Rule] = {
    "cartpole": cartpole_rule,
    "random": lambda first, second, rng: (rng.choice((1, 2)), "A coin was tossed."),
    "first": lambda first, second, rng: (1, "Always the first image."),
    "second": lambda first, second, rng: (2, "Always the second image."),
}


def request_images(body: dict[str, Any]) -> list[np.ndarray]:
    """The data-URL images of a chat-completions request, in message order."""
    images = []
    for message in body.get("messages", []):
        content = message.get("content")
        for part in content if isinstance(content, list) else []:
            if isinstance(part, dict) and part.get("type") == "image_url":
                url = part["image_url"]["url"]
                match = re.match(r"data:image/[\w.+-]+;base64,(.*)", url, re.DOTALL)
                if match:
                    images.append(decode_png(base64.b64decode(match.group(1))))
    return images


class _QuietServer(ThreadingHTTPServer):
    def handle_error(self, request: Any, client_address: Any) -> None:
        # A client that went away mid-request (killed, timed out) is not the server's fault.
        if not isinstance(sys.exc_info()[1], ConnectionError):
            super().handle_error(request, client_address)


class PixelRuleServer:
    """The server in a background thread; ``url`` is its ``.../v1`` base URL."""

    def __init__(
        self,
        rule: str = "cartpole",
        *,
        host: str = "127.0.0.1",
        port: int = 0,
        seed: int = 0,
        mistake_rate: float = 0.0,
        model_names: Sequence[str] = (DEFAULT_MODELS["openai"],),
        fault_rate: float = 0.0,
        faults: Sequence[str] = FAULTS,
    ) -> None:
        if rule not in RULES:
            raise ValueError(f"unknown rule {rule!r}; choose from {', '.join(RULES)}")
        if not ipaddress.ip_address(socket.gethostbyname(host)).is_loopback:
            raise ValueError(f"the pixel-rule server binds loopback only, not {host!r}")
        unknown = set(faults) - set(FAULTS)
        if unknown or not 0.0 <= fault_rate <= 1.0:
            raise ValueError(f"faults must be among {', '.join(FAULTS)}, fault_rate in [0, 1]")
        self.fault_rate, self.faults = fault_rate, tuple(faults)
        self.faults_injected: dict[str, int] = dict.fromkeys(self.faults, 0)
        self._storm_left = 0
        self._fault_rng = random.Random(seed + 1)
        self.rule = rule
        self.models = ["pixel-rule", *model_names]
        self.requests = 0
        self._rng = random.Random(seed)
        self._mistake_rate = mistake_rate
        self._lock = threading.Lock()
        self._server = _QuietServer((host, port), _handler(self))
        self._server.daemon_threads = True
        self._thread: threading.Thread | None = None

    @property
    def url(self) -> str:
        host, port = self._server.server_address[:2]
        return f"http://{host!s}:{port}/v1"

    def start(self) -> PixelRuleServer:
        self._thread = threading.Thread(
            target=self._server.serve_forever, kwargs={"poll_interval": 0.05}, daemon=True
        )
        self._thread.start()
        return self

    def serve_forever(self) -> None:
        self._server.serve_forever()

    def close(self) -> None:
        if self._thread is not None:
            self._server.shutdown()
        self._server.server_close()

    def next_fault(self) -> str | None:
        """The fault this chat request gets (None: answer it)."""
        with self._lock:
            if self._storm_left > 0:
                self._storm_left -= 1
                self.faults_injected["429"] += 1
                return "429"
            if not self.faults or self._fault_rng.random() >= self.fault_rate:
                return None
            fault = self._fault_rng.choice(self.faults)
            if fault == "429":
                self._storm_left = _STORM - 1
            self.faults_injected[fault] += 1
            return fault

    def answer(self, body: dict[str, Any]) -> tuple[int, dict[str, Any]]:
        """(HTTP status, JSON body) for a chat-completions request."""
        images = request_images(body)
        if len(images) != 2:
            return 400, _error(f"expected 2 images, got {len(images)}")
        with self._lock:
            self.requests += 1
            answer, reasoning = RULES[self.rule](images[0], images[1], self._rng)
            if answer in (1, 2) and self._rng.random() < self._mistake_rate:
                answer, reasoning = 3 - answer, reasoning + " (flipped on purpose)"
        content = json.dumps({"reasoning": reasoning, "answer": answer})
        prompt_tokens = _text_chars(body) // 4 + _TOKENS_PER_IMAGE * len(images)
        output_tokens = len(content) // 4
        return 200, {
            "id": f"chatcmpl-pixel-{self.requests}",
            "object": "chat.completion",
            "created": 0,
            "model": str(body.get("model", "pixel-rule")),
            "choices": [
                {
                    "index": 0,
                    "message": {"role": "assistant", "content": content},
                    "finish_reason": "stop",
                }
            ],
            "usage": {
                "prompt_tokens": prompt_tokens,
                "completion_tokens": output_tokens,
                "total_tokens": prompt_tokens + output_tokens,
            },
        }


def _text_chars(body: dict[str, Any]) -> int:
    """Characters of the text parts of a request (about 4 per token)."""
    total = 0
    for message in body.get("messages", []):
        content = message.get("content")
        if isinstance(content, str):
            total += len(content)
        for part in content if isinstance(content, list) else []:
            if isinstance(part, dict) and part.get("type") == "text":
                total += len(str(part.get("text", "")))
    return total


def _error(message: str) -> dict[str, Any]:
    return {"error": {"message": message, "type": "invalid_request_error", "param": None}}


def _handler(server: PixelRuleServer) -> type[BaseHTTPRequestHandler]:
    class Handler(BaseHTTPRequestHandler):
        protocol_version = "HTTP/1.1"

        def do_GET(self) -> None:
            path = self.path.split("?")[0].rstrip("/")
            if path.endswith("/models"):
                data = [
                    {"id": m, "object": "model", "created": 0, "owned_by": "pixel-rule"}
                    for m in server.models
                ]
                self._send(200, {"object": "list", "data": data})
            elif "/models/" in path:
                model = path.rsplit("/models/", 1)[1]
                self._send(200, {"id": model, "object": "model", "created": 0, "owned_by": "x"})
            else:
                self._send(404, _error(f"no route {self.path}"))

        def do_POST(self) -> None:
            length = int(self.headers.get("content-length") or 0)
            try:
                body = json.loads(self.rfile.read(length) or b"{}")
            except json.JSONDecodeError:
                self._send(400, _error("body is not JSON"))
                return
            if not self.path.rstrip("/").endswith("/chat/completions"):
                self._send(404, _error(f"no route {self.path}"))
                return
            fault = server.next_fault()
            if fault is None or fault == "slow":
                time.sleep(_SLOW_S if fault else 0.0)
                self._send(*server.answer(body))
            elif fault in ("429", "500", "503"):
                retry = {"retry-after": "1"} if fault == "429" else {}
                self._send(int(fault), _error(f"injected {fault}"), retry)
            elif fault == "timeout":
                time.sleep(_TIMEOUT_S)
                self.close_connection = True
            elif fault == "drop":
                self.close_connection = True  # no status line at all
            else:
                payload = b"<html>upstream error" if fault == "garbage" else b'{"id": "chat'
                self._send_raw(
                    200, payload, declared=len(payload) * (2 if fault == "truncated" else 1)
                )

        def _send(
            self, status: int, body: dict[str, Any], headers: dict[str, str] | None = None
        ) -> None:
            self._send_raw(status, json.dumps(body).encode(), headers=headers)

        def _send_raw(
            self,
            status: int,
            payload: bytes,
            *,
            declared: int | None = None,
            headers: dict[str, str] | None = None,
        ) -> None:
            self.send_response(status)
            self.send_header("content-type", "application/json")
            self.send_header("content-length", str(len(payload) if declared is None else declared))
            for name, value in (headers or {}).items():
                self.send_header(name, value)
            self.end_headers()
            self.wfile.write(payload)
            if declared is not None and declared != len(payload):
                self.close_connection = True  # the body stops short of its length

        def log_message(self, *args: object) -> None:
            pass

    return Handler


def main(argv: Sequence[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--port", type=int, default=8765)
    parser.add_argument("--host", default="127.0.0.1")
    parser.add_argument("--rule", choices=sorted(RULES), default="cartpole")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--mistake-rate", type=float, default=0.0)
    parser.add_argument("--fault-rate", type=float, default=0.0)
    parser.add_argument("--faults", nargs="*", choices=FAULTS, default=list(FAULTS))
    parser.add_argument(
        "--model", action="append", default=None, help="model names to list (repeatable)"
    )
    args = parser.parse_args(argv)
    names = args.model or [DEFAULT_MODELS["openai"]]
    try:
        server = PixelRuleServer(
            args.rule,
            host=args.host,
            port=args.port,
            seed=args.seed,
            mistake_rate=args.mistake_rate,
            model_names=names,
            fault_rate=args.fault_rate,
            faults=args.faults,
        )
    except (ValueError, OSError) as error:
        parser.exit(2, f"pixel_rule_server: error: {error}\n")
    print(f"pixel-rule server ({args.rule}) on {server.url}", flush=True)
    try:
        server.serve_forever()
    except KeyboardInterrupt:
        pass
    finally:
        server.close()


if __name__ == "__main__":
    main()
