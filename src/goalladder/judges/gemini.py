"""Gemini judge on the official ``google-genai`` SDK (the paper's VLM: Gemini 2.0 Flash).

One ``generateContent`` call per query: "Image 1:", the first PNG, "Image 2:", the second PNG,
the prompt; temperature 0; JSON by ``response_schema`` unless ``structured_output`` is off.
The SDK's own retries stay off (no ``retry_options``): :class:`~goalladder.judges.wrappers.
RetryingJudge` is the only retry layer. The timeout is the SDK's (milliseconds on the wire).
"""

from __future__ import annotations

import re
from typing import Any

import httpx2
from google import genai
from google.genai import errors as genai_errors
from google.genai import types

from goalladder.judges.base import Query
from goalladder.judges.config import JudgeConfig, ProviderSettings
from goalladder.judges.errors import ProviderFailure, redact, status_failure
from goalladder.judges.parse import ProviderReply
from goalladder.judges.prompt import message_parts
from goalladder.judges.provider import ProviderJudge

_ANSWER_SCHEMA = types.Schema(
    type=types.Type.OBJECT,
    properties={
        "reasoning": types.Schema(type=types.Type.STRING),
        "answer": types.Schema(
            type=types.Type.INTEGER,
            minimum=0,
            maximum=2,
            description="1: Image 1, 2: Image 2, 0: no difference or unsure",
        ),
    },
    required=["reasoning", "answer"],
    property_ordering=["reasoning", "answer"],
)
_ANSWERED = {types.FinishReason.STOP, types.FinishReason.MAX_TOKENS}


class GeminiJudge(ProviderJudge):
    def __init__(self, config: JudgeConfig, api_key: str) -> None:
        self.settings = ProviderSettings.of(config)
        self._api_key = api_key
        self._client = genai.Client(
            api_key=api_key,
            http_options=types.HttpOptions(
                base_url=config.base_url, timeout=max(1, round(config.timeout_s * 1000))
            ),
        )
        structured = config.structured_output
        self._generation = types.GenerateContentConfig(
            temperature=0,
            max_output_tokens=config.max_output_tokens,
            response_mime_type="application/json" if structured else None,
            response_schema=_ANSWER_SCHEMA if structured else None,
        )

    def probe(self) -> None:
        """A free call that fails like a query would: no key, bad URL, unknown model."""
        try:
            self._client.models.get(model=self.settings.model)
        except Exception as exc:
            raise self._failure(exc) from exc

    def close(self) -> None:
        self._client.close()

    def _request(self, query: Query) -> ProviderReply:
        contents: list[Any] = [
            part
            if isinstance(part, str)
            else types.Part.from_bytes(data=part, mime_type="image/png")
            for part in message_parts(query, self.settings.min_image_size)
        ]
        try:
            response = self._client.models.generate_content(
                model=self.settings.model, contents=contents, config=self._generation
            )
        except Exception as exc:
            raise self._failure(exc) from exc
        return _reply(response)

    def _failure(self, exc: Exception) -> ProviderFailure:
        if isinstance(exc, genai_errors.APIError):
            headers = exc.response.headers if exc.response is not None else {}
            failure = status_failure(
                exc.code,
                redact(str(exc.message or exc.status), self._api_key),
                headers.get("retry-after"),
            )
            if failure.retry_after_s is None:
                failure.retry_after_s = _retry_delay_s(exc.details)
            return failure
        if isinstance(exc, httpx2.TimeoutException):
            return ProviderFailure(f"timeout after {self.settings.timeout_s:g}s", retryable=True)
        if isinstance(exc, httpx2.TransportError):
            message = redact(f"connection error: {exc}", self._api_key)
            return ProviderFailure(message, retryable=True)
        return ProviderFailure(redact(f"{type(exc).__name__}: {exc}", self._api_key))


def _reply(response: types.GenerateContentResponse) -> ProviderReply:
    usage = response.usage_metadata
    input_tokens = (usage.prompt_token_count or 0) if usage else 0
    output_tokens = (
        (usage.candidates_token_count or 0) + (usage.thoughts_token_count or 0) if usage else 0
    )
    if not response.candidates:
        feedback = response.prompt_feedback
        reason = feedback.block_reason if feedback and feedback.block_reason else None
        why = f"no candidates ({_enum_name(reason)})" if reason else "no candidates"
        return ProviderReply("", input_tokens, output_tokens, blocked=why)
    candidate = response.candidates[0]
    parts = candidate.content.parts if candidate.content and candidate.content.parts else []
    text = "".join(part.text for part in parts if part.text and not part.thought)
    finish = candidate.finish_reason
    blocked = None if finish is None or finish in _ANSWERED else _enum_name(finish)
    return ProviderReply(text, input_tokens, output_tokens, blocked=blocked)


def _enum_name(value: object) -> str:
    return str(getattr(value, "name", value))


def _retry_delay_s(details: object) -> float | None:
    """Gemini's RetryInfo (``"retryDelay": "30s"``) in an error body, when there is no header."""
    body = details.get("error", details) if isinstance(details, dict) else {}
    entries = body.get("details", []) if isinstance(body, dict) else []
    for entry in entries if isinstance(entries, list) else []:
        delay = entry.get("retryDelay") if isinstance(entry, dict) else None
        if isinstance(delay, str) and re.fullmatch(r"[\d.]+s", delay):
            return float(delay[:-1])
    return None
