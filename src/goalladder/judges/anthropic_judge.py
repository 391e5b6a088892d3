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

from goalladder.judges.base import Query
from goalladder.judges.config import JudgeConfig, ProviderSettings
from goalladder.judges.errors import ProviderFailure, sdk_failure
from goalladder.judges.parse import ProviderReply
from goalladder.judges.prompt import ANSWER_SCHEMA, message_parts
from goalladder.judges.provider import ProviderJudge

_ANSWERED = {"end_turn", "max_tokens", "stop_sequence"}


class AnthropicJudge(ProviderJudge):
    def __init__(self, config: JudgeConfig, api_key: str) -> None:
        self.settings = ProviderSettings.of(config)
        self._api_key = api_key
        self._client = anthropic.Anthropic(
            api_key=api_key, base_url=config.base_url, timeout=config.timeout_s, max_retries=0
        )

    def probe(self) -> None:
        """Look the model up (free): fails on a bad key, URL or model name."""
        try:
            self._client.models.retrieve(self.settings.model)
        except Exception as exc:
            raise self._failure(exc) from exc

    def close(self) -> None:
        self._client.close()

    def _request(self, query: Query) -> ProviderReply:
        content: list[Any] = [
            _block(part) for part in message_parts(query, self.settings.min_image_size)
        ]
        options: dict[str, Any] = {}
        if self.settings.structured_output:
            options["output_config"] = {"format": {"type": "json_schema", "schema": ANSWER_SCHEMA}}
        try:
            message = self._client.messages.create(
                model=self.settings.model,
                max_tokens=self.settings.max_output_tokens,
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
        return sdk_failure(exc, anthropic, secret=self._api_key, timeout_s=self.settings.timeout_s)


def _block(part: str | bytes) -> dict[str, Any]:
    if isinstance(part, str):
        return {"type": "text", "text": part}
    data = base64.b64encode(part).decode("ascii")
    return {"type": "image", "source": {"type": "base64", "media_type": "image/png", "data": data}}
