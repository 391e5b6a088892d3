"""Claude judge on the official ``anthropic`` SDK (Messages API).

One user message: "Image 1:", the first PNG (base64 image block), "Image 2:", the second, the
prompt; JSON by ``output_config`` json_schema unless ``structured_output`` is off. No
temperature is sent: the 2.x SDK and its API version (2026-10-21) have dropped the sampling
parameters and reject them. The base URL is the host without ``/v1`` (the SDK adds
``/v1/messages``). The SDK's retries are off (``max_retries=0``):
:class:`~goalladder.judges.wrappers.RetryingJudge` is the only retry layer.
"""

from __future__ import annotations

import base64
from typing import Any

import anthropic

from goalladder.judges.base import Answer, Query
from goalladder.judges.config import JudgeConfig
from goalladder.judges.errors import ProviderFailure, redact, status_failure
from goalladder.judges.parse import ProviderReply, call_and_parse
from goalladder.judges.prompt import ANSWER_SCHEMA, IMAGE_LABELS, build_prompt, encode_frame_png

_ANSWERED = {"end_turn", "max_tokens", "stop_sequence"}


class AnthropicJudge:
    def __init__(self, config: JudgeConfig, api_key: str) -> None:
        self._model = config.resolved_model()
        self._api_key = api_key
        self._base_url = config.base_url
        self._min_image_size = config.min_image_size
        self._structured = config.structured_output
        self._max_output_tokens = config.max_output_tokens
        self._price = config.price_usd_per_mtok()
        self._timeout_s = config.timeout_s
        self._client = anthropic.Anthropic(
            api_key=api_key, base_url=config.base_url, timeout=config.timeout_s, max_retries=0
        )

    @property
    def name(self) -> str:
        return f"anthropic/{self._model}"

    @property
    def cache_identity(self) -> str:
        return (
            f"anthropic|{self._model}|{self._base_url or ''}|structured={self._structured}"
            f"|min_image_size={self._min_image_size}"
        )

    def judge(self, query: Query) -> Answer:
        return call_and_parse(lambda: self._request(query), self._price)

    def probe(self) -> None:
        """Look the model up (free): fails on a bad key, URL or model name."""
        try:
            self._client.models.retrieve(self._model)
        except Exception as exc:
            raise self._failure(exc) from exc

    def close(self) -> None:
        self._client.close()

    def _request(self, query: Query) -> ProviderReply:
        content: list[Any] = [
            {"type": "text", "text": IMAGE_LABELS[0]},
            _image_block(encode_frame_png(query.first.frame, self._min_image_size)),
            {"type": "text", "text": IMAGE_LABELS[1]},
            _image_block(encode_frame_png(query.second.frame, self._min_image_size)),
            {"type": "text", "text": build_prompt(query.instruction)},
        ]
        options: dict[str, Any] = {}
        if self._structured:
            options["output_config"] = {"format": {"type": "json_schema", "schema": ANSWER_SCHEMA}}
        try:
            message = self._client.messages.create(
                model=self._model,
                max_tokens=self._max_output_tokens,
                messages=[{"role": "user", "content": content}],
                **options,
            )
        except Exception as exc:
            raise self._failure(exc) from exc
        text = "".join(block.text for block in message.content if block.type == "text")
        stop = message.stop_reason
        blocked = None if stop is None or stop in _ANSWERED else str(stop)
        usage = message.usage
        return ProviderReply(text, usage.input_tokens, usage.output_tokens, blocked=blocked)

    def _failure(self, exc: Exception) -> ProviderFailure:
        if isinstance(exc, anthropic.APIStatusError):
            return status_failure(
                exc.status_code,
                redact(_error_message(exc), self._api_key),
                exc.response.headers.get("retry-after"),
            )
        if isinstance(exc, anthropic.APITimeoutError):
            return ProviderFailure(f"timeout after {self._timeout_s:g}s", retryable=True)
        if isinstance(exc, anthropic.APIConnectionError):
            cause = exc.__cause__ or exc
            return ProviderFailure(
                redact(f"connection error: {cause}", self._api_key), retryable=True
            )
        return ProviderFailure(redact(f"{type(exc).__name__}: {exc}", self._api_key))


def _image_block(png: bytes) -> dict[str, Any]:
    data = base64.b64encode(png).decode("ascii")
    return {"type": "image", "source": {"type": "base64", "media_type": "image/png", "data": data}}


def _error_message(exc: anthropic.APIStatusError) -> str:
    body = exc.body
    if isinstance(body, dict):
        inner = body.get("error", body)
        if isinstance(inner, dict) and isinstance(inner.get("message"), str):
            return f"{inner.get('type', 'error')}: {inner['message']}"
    return str(exc.message)
