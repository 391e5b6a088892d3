"""Errors of the judges: set-up failures (fatal, before any compute) and transport failures
(one query lost, training goes on).

A provider judge turns every SDK exception into a :class:`ProviderFailure`, and the failure into
a ``NO_DECISION`` answer whose ``extra`` tells the wrappers what happened: ``transport_error``
(never cache it), ``retryable`` and ``retry_after_s`` (for the retry wrapper) and ``status``.
"""

from __future__ import annotations

import email.utils
import time
from dataclasses import dataclass
from types import ModuleType

from goalladder.judges.base import Answer, Verdict

# 409: conflict (OpenAI's SDK retries it), 529: Anthropic's "overloaded".
RETRYABLE_STATUSES = frozenset({408, 409, 429, 529})


class JudgeSetupError(Exception):
    """A judge cannot be used at all (no key, bad URL, unknown model...). One-line message;
    the command line prints it and exits with status 2."""


@dataclass
class ProviderFailure(Exception):
    """A query that got no model answer: HTTP error, timeout, connection error."""

    message: str
    status: int | None = None
    retryable: bool = False
    retry_after_s: float | None = None

    def __str__(self) -> str:
        return self.message

    def to_answer(self, latency_s: float) -> Answer:
        return Answer(
            verdict=Verdict.NO_DECISION,
            latency_s=latency_s,
            error=self.message,
            extra={
                "transport_error": True,
                "retryable": self.retryable,
                "retry_after_s": self.retry_after_s,
                "status": self.status,
            },
        )


def is_retryable_status(status: int | None) -> bool:
    return status is not None and (status in RETRYABLE_STATUSES or status >= 500)


def status_failure(status: int, message: str, retry_after: str | None = None) -> ProviderFailure:
    """A failure for an HTTP error status; 408/409/429/5xx are worth retrying, other 4xx not."""
    return ProviderFailure(
        message=f"HTTP {status}: {message}",
        status=status,
        retryable=is_retryable_status(status),
        retry_after_s=parse_retry_after(retry_after),
    )


def parse_retry_after(value: str | None, now: float | None = None) -> float | None:
    """Seconds to wait from a ``retry-after`` header: a number of seconds or an HTTP date."""
    if value is None or not value.strip():
        return None
    value = value.strip()
    try:
        return max(0.0, float(value))
    except ValueError:
        pass
    try:
        when = email.utils.parsedate_to_datetime(value)
    except (TypeError, ValueError):
        return None
    now = time.time() if now is None else now
    return max(0.0, when.timestamp() - now)


def redact(text: str, secret: str | None) -> str:
    """``text`` with every occurrence of ``secret`` masked (error messages may echo a key)."""
    if not secret or len(secret) < 4:
        return text
    return text.replace(secret, "***")


def sdk_failure(
    exc: Exception, sdk: ModuleType, *, secret: str, timeout_s: float
) -> ProviderFailure:
    """A failure from an exception of the ``openai`` or ``anthropic`` SDK (both generated from
    the same template: ``APIStatusError``, ``APITimeoutError``, ``APIConnectionError``)."""
    if isinstance(exc, sdk.APIStatusError):
        return status_failure(
            exc.status_code,
            redact(_status_message(exc), secret),
            exc.response.headers.get("retry-after"),
        )
    if isinstance(exc, sdk.APITimeoutError):
        return ProviderFailure(f"timeout after {timeout_s:g}s", retryable=True)
    if isinstance(exc, sdk.APIConnectionError):
        cause = exc.__cause__ or exc
        return ProviderFailure(redact(f"connection error: {cause}", secret), retryable=True)
    return ProviderFailure(redact(f"{type(exc).__name__}: {exc}", secret))


def _status_message(exc: Exception) -> str:
    """``type: message`` from an error body ``{"error": {"type": ..., "message": ...}}``."""
    body = getattr(exc, "body", None)
    inner = body.get("error", body) if isinstance(body, dict) else None
    if isinstance(inner, dict) and isinstance(inner.get("message"), str):
        kind = inner.get("type")
        return f"{kind}: {inner['message']}" if isinstance(kind, str) else inner["message"]
    return str(getattr(exc, "message", exc))


def budget_exhausted_answer() -> Answer:
    """What a spent budget answers: no decision, no query made, nothing to cache."""
    return Answer(
        verdict=Verdict.NO_DECISION,
        error="budget exhausted",
        extra={"transport_error": True, "budget_exhausted": True, "queries": 0},
    )
