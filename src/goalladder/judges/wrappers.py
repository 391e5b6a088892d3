"""Wrappers that add retries, rate limits, a budget and swap-order debiasing around any
judge (the disk cache is in :mod:`goalladder.judges.cache`); each is itself a
:class:`~goalladder.judges.base.Judge` around ``inner``.

They talk through ``Answer.extra``: ``transport_error`` (no model answer: never cached),
``retryable`` and ``retry_after_s`` (set by provider judges), ``queries`` (provider queries made
for this answer: 0 for a cache hit or a spent budget). The factory stacks them as

    SwapDebias( QueryLog( Budget( Cache( Retrying( RateLimited( provider ))))))

so the budget charges each answer what it cost this run (nothing for an answer another run
paid), a cache hit costs no rate, a retry is one query of the budget but one request of the
rate limit per attempt, and the log sees every ordered pair asked.
"""

from __future__ import annotations

import random
import threading
import time
from collections.abc import Iterator
from dataclasses import replace

from goalladder.judges.base import Answer, Judge, Query, Verdict
from goalladder.judges.errors import budget_exhausted_answer


def iter_judge_chain(judge: Judge) -> Iterator[Judge]:
    """``judge`` and every judge it wraps, outermost first."""
    current: Judge | None = judge
    while current is not None:
        yield current
        current = getattr(current, "inner", None)


class TokenBucket:
    """Blocking token bucket: ``per_minute`` tokens a minute, ``burst`` at most at once."""

    def __init__(self, per_minute: float, burst: int = 1) -> None:
        if per_minute <= 0:
            raise ValueError("per_minute must be positive")
        self._interval_s = 60.0 / per_minute
        self._burst = max(1, burst)
        self._next_free = float("-inf")
        self._lock = threading.Lock()

    def acquire(self) -> float:
        """Take a token, sleeping until one is free; returns the seconds waited."""
        with self._lock:
            now = time.monotonic()
            start = max(self._next_free, now - (self._burst - 1) * self._interval_s)
            self._next_free = start + self._interval_s
        wait = max(0.0, start - now)
        if wait > 0:
            time.sleep(wait)
        return wait


class RateLimitedJudge:
    """At most ``requests_per_minute`` calls of ``inner`` (shared by all threads)."""

    def __init__(self, inner: Judge, requests_per_minute: float) -> None:
        self.inner = inner
        self._bucket = TokenBucket(requests_per_minute)

    @property
    def name(self) -> str:
        return self.inner.name

    def judge(self, query: Query) -> Answer:
        self._bucket.acquire()
        return self.inner.judge(query)

    def close(self) -> None:
        self.inner.close()


def backoff_delay_s(attempt: int, base_s: float, max_s: float, rng: random.Random) -> float:
    """Exponential backoff with jitter: uniform in [1/2, 1] of ``base * 2**attempt``, capped."""
    return min(max_s, base_s * 2.0**attempt) * rng.uniform(0.5, 1.0)


class RetryingJudge:
    """Retries answers marked ``retryable`` (408/409/429/5xx, timeouts, connection errors),
    waiting the backoff or the server's ``retry-after``, whichever is longer (capped at
    ``max_delay_s``). After the last retry the failure's NO_DECISION answer is returned."""

    def __init__(
        self,
        inner: Judge,
        *,
        max_retries: int = 5,
        base_delay_s: float = 1.0,
        max_delay_s: float = 60.0,
        seed: int = 0,
    ) -> None:
        self.inner = inner
        self._max_retries = max_retries
        self._base_delay_s = base_delay_s
        self._max_delay_s = max_delay_s
        self._rng = random.Random(seed)
        self._closed = threading.Event()

    @property
    def name(self) -> str:
        return self.inner.name

    def judge(self, query: Query) -> Answer:
        start = time.monotonic()
        attempt = 0
        while True:
            answer = self.inner.judge(query)
            if not answer.extra.get("retryable") or attempt >= self._max_retries:
                break
            delay = backoff_delay_s(attempt, self._base_delay_s, self._max_delay_s, self._rng)
            retry_after = answer.extra.get("retry_after_s")
            if isinstance(retry_after, int | float):
                delay = max(delay, min(float(retry_after), self._max_delay_s))
            if self._closed.wait(delay):
                break
            attempt += 1
        answer.extra["attempts"] = attempt + 1
        if attempt > 0 and answer.error is not None:
            answer.error = f"{answer.error} (after {attempt + 1} attempts)"
        answer.latency_s = time.monotonic() - start  # all attempts and waits
        return answer

    def stop_waiting(self) -> None:
        """Cut every backoff wait short (from now on): the pool is shutting down."""
        self._closed.set()

    def close(self) -> None:
        self.stop_waiting()
        self.inner.close()


class BudgetJudge:
    """Stops provider queries once ``max_queries`` or ``max_cost_usd`` is spent: later answers
    are NO_DECISION with error "budget exhausted" and count as no query.

    It wraps the cache, so it sees every answer and charges what each cost this run: nothing
    for an answer another run paid, and, after a resume, the stored price of an answer this
    run paid before it was killed (the checkpoint's budget did not have it yet). A query is
    reserved before it is sent, one query and ``reserve_usd`` (at least the dearest answer so
    far), so queries in flight cannot overshoot the budget together; the reservation is
    replaced by the answer's price when it comes."""

    def __init__(
        self,
        inner: Judge,
        *,
        max_queries: int | None = None,
        max_cost_usd: float | None = None,
        reserve_usd: float = 0.0,
    ) -> None:
        self.inner = inner
        self.max_queries = max_queries
        self.max_cost_usd = max_cost_usd
        self.reserve_usd = reserve_usd
        self.queries = 0
        self.cost_usd = 0.0
        self._reserved_queries = 0
        self._reserved_usd = 0.0
        self._lock = threading.Lock()

    @property
    def name(self) -> str:
        return self.inner.name

    @property
    def exhausted(self) -> bool:
        with self._lock:
            return self._spent()

    def _spent(self) -> bool:
        over_queries = self.max_queries is not None and self.queries >= self.max_queries
        over_cost = self.max_cost_usd is not None and self.cost_usd >= self.max_cost_usd
        return over_queries or over_cost

    def _affords(self, reserve_usd: float) -> bool:
        """Whether one more query fits beside those in flight."""
        if self._spent():
            return False
        queries = self.queries + self._reserved_queries + 1
        cost = self.cost_usd + self._reserved_usd + reserve_usd
        fits_queries = self.max_queries is None or queries <= self.max_queries
        return fits_queries and (self.max_cost_usd is None or cost <= self.max_cost_usd)

    def judge(self, query: Query) -> Answer:
        with self._lock:
            reserve = self.reserve_usd
            if not self._affords(reserve):
                return budget_exhausted_answer()
            self._reserved_queries += 1
            self._reserved_usd += reserve
        try:
            answer = self.inner.judge(query)
        finally:
            with self._lock:
                self._reserved_queries -= 1
                self._reserved_usd -= reserve
        with self._lock:
            self.queries += provider_queries(answer)
            self.cost_usd += answer.cost_usd
            self.reserve_usd = max(self.reserve_usd, answer.cost_usd)
        return answer

    def state_dict(self) -> dict[str, float]:
        with self._lock:
            return {
                "queries": float(self.queries),
                "cost_usd": self.cost_usd,
                "reserve_usd": self.reserve_usd,
            }

    def load_state_dict(self, state: dict[str, float]) -> None:
        with self._lock:
            self.queries = int(state.get("queries", 0))
            self.cost_usd = float(state.get("cost_usd", 0.0))
            self.reserve_usd = max(self.reserve_usd, float(state.get("reserve_usd", 0.0)))

    def close(self) -> None:
        self.inner.close()


_SWAPPED = {Verdict.FIRST: Verdict.SECOND, Verdict.SECOND: Verdict.FIRST}


def swapped(verdict: Verdict) -> Verdict:
    """The verdict of the swapped pair read back in the original order."""
    return _SWAPPED.get(verdict, Verdict.NO_DECISION)


class SwapDebiasJudge:
    """Asks (a, b) and (b, a): a verdict only when both orders agree, else NO_DECISION.
    Removes position bias at twice the queries."""

    def __init__(self, inner: Judge) -> None:
        self.inner = inner

    @property
    def name(self) -> str:
        return self.inner.name

    def judge(self, query: Query) -> Answer:
        forward = self.inner.judge(query)
        backward = self.inner.judge(replace(query, first=query.second, second=query.first))
        back_verdict = swapped(backward.verdict)
        agree = forward.verdict == back_verdict and forward.verdict != Verdict.NO_DECISION
        errors = [a.error for a in (forward, backward) if a.error]
        return Answer(
            verdict=forward.verdict if agree else Verdict.NO_DECISION,
            raw=f"{forward.raw}\n\n[swapped order]\n{backward.raw}",
            latency_s=forward.latency_s + backward.latency_s,
            input_tokens=forward.input_tokens + backward.input_tokens,
            output_tokens=forward.output_tokens + backward.output_tokens,
            cost_usd=forward.cost_usd + backward.cost_usd,
            cached=forward.cached and backward.cached,
            error="; ".join(errors) if errors else None,
            extra={
                "orders": [forward.verdict.name, back_verdict.name],
                "swap_agree": agree,
                "queries": provider_queries(forward) + provider_queries(backward),
                "transport_error": bool(
                    forward.extra.get("transport_error") or backward.extra.get("transport_error")
                ),
            },
        )

    def close(self) -> None:
        self.inner.close()


def provider_queries(answer: Answer) -> int:
    """Provider queries behind an answer (a judge that does not say: 1, or 0 if cached)."""
    value = answer.extra.get("queries")
    return int(value) if isinstance(value, int | float) else (0 if answer.cached else 1)
