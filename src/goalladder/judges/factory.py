"""Build the judge a config asks for, wrapped and pooled; check it works before any compute.

``probe_judge`` runs at start-up and turns every set-up problem (no key, bad base URL,
unreachable endpoint, unknown model, rejected key) into one :class:`JudgeSetupError` line.
``build_judge_pool`` stacks the wrappers (see :mod:`goalladder.judges.wrappers` for the order)
and writes the query log into the run directory. The simulated teacher runs inline, without
cache, retries or log: it has nothing to pay for and nothing to fail.
"""

from __future__ import annotations

import ipaddress
import os
import time
from dataclasses import replace
from pathlib import Path
from urllib.parse import urlparse

from goalladder.judges.base import Judge
from goalladder.judges.cache import CachingJudge, default_cache_dir
from goalladder.judges.config import (
    DEFAULT_KEY_ENVS,
    LOCAL_PLACEHOLDER_KEY,
    JudgeConfig,
    estimate_cost_usd,
)
from goalladder.judges.errors import JudgeSetupError, ProviderFailure
from goalladder.judges.pool import JudgePool
from goalladder.judges.provider import ProviderJudge
from goalladder.judges.query_log import QUERY_LOG_NAME, QueryLogJudge
from goalladder.judges.wrappers import (
    BudgetJudge,
    RateLimitedJudge,
    RetryingJudge,
    SwapDebiasJudge,
)
from goalladder.runs import run_id

CACHE_FILE_NAME = "vlm_cache.sqlite"
PROBE_TIMEOUT_S = 15.0
PROBE_ATTEMPTS = 4  # a busy endpoint (429, 5xx) is asked again after 1, 2, 4 s (or retry-after)
PROBE_MAX_WAIT_S = 10.0


def validate_base_url(url: str) -> None:
    parsed = urlparse(url)
    if parsed.scheme not in ("http", "https") or not parsed.hostname:
        raise JudgeSetupError(
            f"invalid base URL {url!r}: expected http(s)://host[:port][/path], "
            "e.g. http://localhost:11434/v1"
        )
    try:
        _ = parsed.port
    except ValueError as exc:
        raise JudgeSetupError(f"invalid base URL {url!r}: {exc}") from exc


def is_loopback_url(url: str | None) -> bool:
    host = urlparse(url).hostname if url else None
    if host is None:
        return False
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def resolve_api_key(config: JudgeConfig) -> str:
    """The key from the environment; a placeholder for an OpenAI-compatible server on
    loopback (local servers ignore it)."""
    names = (config.api_key_env,) if config.api_key_env else DEFAULT_KEY_ENVS[config.kind]
    for name in names:
        value = os.environ.get(name, "").strip()
        if value:
            return value
    if config.kind == "openai" and config.api_key_env is None and is_loopback_url(config.base_url):
        return LOCAL_PLACEHOLDER_KEY
    raise JudgeSetupError(
        f"{config.kind} judge: no API key: set {' or '.join(names)} in the environment "
        "(or use --judge.kind simulated)"
    )


def make_provider_judge(config: JudgeConfig) -> ProviderJudge:
    """The bare provider judge (no wrappers); imports only the SDK it needs."""
    if config.kind == "simulated":
        raise ValueError("the simulated teacher is not a provider judge")
    if config.base_url is not None:
        validate_base_url(config.base_url)
    api_key = resolve_api_key(config)
    try:
        if config.kind == "gemini":
            from goalladder.judges.gemini import GeminiJudge

            return GeminiJudge(config, api_key)
        if config.kind == "openai":
            from goalladder.judges.openai_compat import OpenAICompatibleJudge

            return OpenAICompatibleJudge(config, api_key)
        from goalladder.judges.anthropic_judge import AnthropicJudge

        return AnthropicJudge(config, api_key)
    except ImportError as exc:
        raise JudgeSetupError(
            f"{config.kind} judge: its SDK is missing ({exc.name}): "
            f"pip install 'goalladder[{config.kind}]'"
        ) from exc


def probe_judge(config: JudgeConfig) -> None:
    """Check the judge can answer before any compute; JudgeSetupError with one clear line."""
    if config.kind == "simulated":
        return
    judge = make_provider_judge(replace(config, timeout_s=min(config.timeout_s, PROBE_TIMEOUT_S)))
    try:
        for attempt in range(PROBE_ATTEMPTS):
            try:
                judge.probe()
                return
            except ProviderFailure as failure:
                # A 429 or 5xx says the endpoint is there but busy: wait and ask again. A
                # refused connection, a bad key or an unknown model is told at once.
                busy = failure.retryable and failure.status is not None
                if not busy or attempt == PROBE_ATTEMPTS - 1:
                    raise JudgeSetupError(_setup_message(config, failure)) from failure
                time.sleep(min(failure.retry_after_s or 2.0**attempt, PROBE_MAX_WAIT_S))
    finally:
        judge.close()


def _setup_message(config: JudgeConfig, failure: ProviderFailure) -> str:
    where = config.base_url or "the provider's default endpoint"
    prefix = f"{config.kind} judge ({config.resolved_model()} at {where})"
    detail = " ".join(str(failure).split())
    if failure.status in (401, 403):
        keys = config.api_key_env or " or ".join(DEFAULT_KEY_ENVS[config.kind])
        return f"{prefix}: authentication failed, check {keys}: {detail}"
    if failure.status == 404:
        return f"{prefix}: unknown model or wrong base URL: {detail}"
    if failure.status is None and failure.retryable:
        return f"{prefix}: cannot reach the endpoint: {detail}"
    return f"{prefix}: probe failed: {detail}"


def build_judge(
    config: JudgeConfig, *, run_dir: Path | None, seed: int, cache_dir: Path | None = None
) -> Judge:
    """The judge with its wrappers, outermost first: swap-debias, query log, budget, cache,
    retries, rate limit, provider."""
    if config.kind == "simulated":
        from goalladder.judges.simulated import SimulatedTeacher

        judge: Judge = _with_budget(SimulatedTeacher(config.teacher, seed), config)
    else:
        judge = make_provider_judge(config)
        if config.requests_per_minute:
            judge = RateLimitedJudge(judge, config.requests_per_minute)
        judge = RetryingJudge(
            judge,
            max_retries=config.max_retries,
            base_delay_s=config.retry_base_delay_s,
            max_delay_s=config.retry_max_delay_s,
            seed=seed,
        )
        if config.cache:
            folder = cache_dir or config.cache_dir or default_cache_dir()
            payer = run_id(Path(run_dir)) if run_dir is not None else None
            judge = CachingJudge(judge, Path(folder) / CACHE_FILE_NAME, payer=payer)
        judge = _with_budget(judge, config)
        if run_dir is not None:
            judge = QueryLogJudge(judge, Path(run_dir) / QUERY_LOG_NAME)
    if config.swap_debias:
        judge = SwapDebiasJudge(judge)
    return judge


# What a comparison is reserved at before its first answer shows the real price: two
# images of up to 384 px and the prompt in, a full answer out.
_RESERVED_INPUT_TOKENS = 1500


def _with_budget(judge: Judge, config: JudgeConfig) -> Judge:
    if config.max_queries is None and config.max_cost_usd is None:
        return judge
    price = config.price_usd_per_mtok() if config.kind != "simulated" else None
    reserve = estimate_cost_usd(price, _RESERVED_INPUT_TOKENS, config.max_output_tokens)
    return BudgetJudge(
        judge,
        max_queries=config.max_queries,
        max_cost_usd=config.max_cost_usd,
        reserve_usd=reserve,
    )


def build_judge_pool(
    config: JudgeConfig, *, run_dir: Path | None, seed: int, cache_dir: Path | None = None
) -> JudgePool:
    """The judge of :func:`build_judge` in a pool: inline for the simulated teacher, else
    ``config.max_concurrency`` worker threads."""
    judge = build_judge(config, run_dir=run_dir, seed=seed, cache_dir=cache_dir)
    concurrency = 0 if config.kind == "simulated" else config.max_concurrency
    return JudgePool(judge, max_concurrency=concurrency)
