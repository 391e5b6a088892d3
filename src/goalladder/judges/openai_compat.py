"""Judge on any OpenAI-compatible chat-completions server, with the official ``openai`` SDK.

OpenAI, vLLM (``http://host:8000/v1``), Ollama (``http://localhost:11434/v1``), LM Studio
(``:1234/v1``), llama.cpp's ``llama-server`` (``--mmproj`` for vision) and OpenRouter all speak
it. One user message: "Image 1:", the first PNG as a data URL, "Image 2:", the second, the
prompt; temperature 0. ``response_format`` json_schema is sent only with ``structured_output``
(not every server honours it) and free text is always parsed. For vLLM, two images per prompt
need ``--limit-mm-per-prompt '{"image": 2}'`` or more. The SDK's retries are off
(``max_retries=0``): :class:`~goalladder.judges.wrappers.RetryingJudge` is the only retry layer.
"""

from __future__ import annotations

import base64
from typing import Any

import openai

from goalladder.judges.base import Query
from goalladder.judges.config import JudgeConfig, ProviderSettings
from goalladder.judges.errors import ProviderFailure, sdk_failure
from goalladder.judges.parse import ProviderReply
from goalladder.judges.prompt import ANSWER_SCHEMA, message_parts
from goalladder.judges.provider import ProviderJudge


class OpenAICompatibleJudge(ProviderJudge):
    def __init__(self, config: JudgeConfig, api_key: str) -> None:
        self.settings = ProviderSettings.of(config)
        self._api_key = api_key
        self._client = openai.OpenAI(
            api_key=api_key, base_url=config.base_url, timeout=config.timeout_s, max_retries=0
        )

    def probe(self) -> None:
        """List the served models (free) and check ours is among them; a server without a
        model list gets a one-token text completion instead."""
        try:
            served = [model.id for model in self._client.models.list()]
        except openai.NotFoundError:
            self._probe_by_completion()
            return
        except Exception as exc:
            raise self._failure(exc) from exc
        if not any(_same_model(self.settings.model, served_id) for served_id in served):
            shown = ", ".join(served[:10]) + (", ..." if len(served) > 10 else "") or "none"
            model = self.settings.model
            raise ProviderFailure(f"model {model!r} is not among the served models ({shown})", 404)

    def close(self) -> None:
        self._client.close()

    def _probe_by_completion(self) -> None:
        try:
            self._client.chat.completions.create(
                model=self.settings.model,
                messages=[{"role": "user", "content": "Reply with OK."}],
                max_tokens=1,
            )
        except Exception as exc:
            raise self._failure(exc) from exc

    def _request(self, query: Query) -> ProviderReply:
        content: list[Any] = [
            _part(part) for part in message_parts(query, self.settings.min_image_size)
        ]
        options: dict[str, Any] = {}
        if self.settings.structured_output:
            options["response_format"] = {
                "type": "json_schema",
                "json_schema": {"name": "comparison", "schema": ANSWER_SCHEMA, "strict": True},
            }
        try:
            completion = self._client.chat.completions.create(
                model=self.settings.model,
                messages=[{"role": "user", "content": content}],
                temperature=0,
                max_tokens=self.settings.max_output_tokens,
                **options,
            )
        except Exception as exc:
            raise self._failure(exc) from exc
        usage = completion.usage
        input_tokens = usage.prompt_tokens if usage else 0
        output_tokens = usage.completion_tokens if usage else 0
        if not completion.choices:
            return ProviderReply("", input_tokens, output_tokens, blocked="no choices")
        choice = completion.choices[0]
        text = choice.message.content or ""
        blocked = None
        if choice.message.refusal:
            blocked = f"refusal: {choice.message.refusal}"
        elif choice.finish_reason == "content_filter":
            blocked = "content_filter"
        return ProviderReply(text, input_tokens or 0, output_tokens or 0, blocked=blocked)

    def _failure(self, exc: Exception) -> ProviderFailure:
        return sdk_failure(exc, openai, secret=self._api_key, timeout_s=self.settings.timeout_s)


def _part(part: str | bytes) -> dict[str, Any]:
    if isinstance(part, str):
        return {"type": "text", "text": part}
    data_url = "data:image/png;base64," + base64.b64encode(part).decode("ascii")
    return {"type": "image_url", "image_url": {"url": data_url}}


def _same_model(wanted: str, served: str) -> bool:
    """Ollama serves a model asked for as "llava" under the id "llava:latest"."""
    return served.removesuffix(":latest") == wanted.removesuffix(":latest")
