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

from goalladder.judges.base import Answer, Query
from goalladder.judges.config import JudgeConfig
from goalladder.judges.errors import ProviderFailure, redact, status_failure
from goalladder.judges.parse import ProviderReply, call_and_parse
from goalladder.judges.prompt import ANSWER_SCHEMA, IMAGE_LABELS, build_prompt, encode_frame_png


class OpenAICompatibleJudge:
    def __init__(self, config: JudgeConfig, api_key: str) -> None:
        self._model = config.resolved_model()
        self._api_key = api_key
        self._base_url = config.base_url
        self._min_image_size = config.min_image_size
        self._structured = config.structured_output
        self._max_output_tokens = config.max_output_tokens
        self._price = config.price_usd_per_mtok()
        self._timeout_s = config.timeout_s
        self._client = openai.OpenAI(
            api_key=api_key, base_url=config.base_url, timeout=config.timeout_s, max_retries=0
        )

    @property
    def name(self) -> str:
        return f"openai/{self._model}"

    @property
    def cache_identity(self) -> str:
        return (
            f"openai|{self._model}|{self._base_url or ''}|structured={self._structured}"
            f"|min_image_size={self._min_image_size}"
        )

    def judge(self, query: Query) -> Answer:
        return call_and_parse(lambda: self._request(query), self._price)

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
        if not any(_same_model(self._model, served_id) for served_id in served):
            shown = ", ".join(served[:10]) + (", ..." if len(served) > 10 else "")
            raise ProviderFailure(
                f"model {self._model!r} is not among the server's models ({shown or 'none'})",
                status=404,
            )

    def close(self) -> None:
        self._client.close()

    def _probe_by_completion(self) -> None:
        try:
            self._client.chat.completions.create(
                model=self._model,
                messages=[{"role": "user", "content": "Reply with OK."}],
                max_tokens=1,
            )
        except Exception as exc:
            raise self._failure(exc) from exc

    def _request(self, query: Query) -> ProviderReply:
        content: list[Any] = [
            {"type": "text", "text": IMAGE_LABELS[0]},
            _image_part(encode_frame_png(query.first.frame, self._min_image_size)),
            {"type": "text", "text": IMAGE_LABELS[1]},
            _image_part(encode_frame_png(query.second.frame, self._min_image_size)),
            {"type": "text", "text": build_prompt(query.instruction)},
        ]
        options: dict[str, Any] = {}
        if self._structured:
            options["response_format"] = {
                "type": "json_schema",
                "json_schema": {"name": "comparison", "schema": ANSWER_SCHEMA, "strict": True},
            }
        try:
            completion = self._client.chat.completions.create(
                model=self._model,
                messages=[{"role": "user", "content": content}],
                temperature=0,
                max_tokens=self._max_output_tokens,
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
        if isinstance(exc, openai.APIStatusError):
            return status_failure(
                exc.status_code,
                redact(_error_message(exc), self._api_key),
                exc.response.headers.get("retry-after"),
            )
        if isinstance(exc, openai.APITimeoutError):
            return ProviderFailure(f"timeout after {self._timeout_s:g}s", retryable=True)
        if isinstance(exc, openai.APIConnectionError):
            cause = exc.__cause__ or exc
            return ProviderFailure(
                redact(f"connection error: {cause}", self._api_key), retryable=True
            )
        return ProviderFailure(redact(f"{type(exc).__name__}: {exc}", self._api_key))


def _image_part(png: bytes) -> dict[str, Any]:
    data_url = "data:image/png;base64," + base64.b64encode(png).decode("ascii")
    return {"type": "image_url", "image_url": {"url": data_url}}


def _error_message(exc: openai.APIStatusError) -> str:
    body = exc.body
    if isinstance(body, dict):
        inner = body.get("error", body)
        if isinstance(inner, dict) and isinstance(inner.get("message"), str):
            return inner["message"]
    return str(exc.message)


def _same_model(wanted: str, served: str) -> bool:
    """Ollama serves a model asked for as "llava" under the id "llava:latest"."""
    return served in (wanted, f"{wanted}:latest") or served.removesuffix(":latest") == wanted
