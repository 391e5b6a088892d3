"""The three VLM judges on their real SDKs against loopback servers speaking each wire format:
requests, answers, retries, timeouts, blocked and garbage answers, cache, budget, probes and
that no key reaches a file."""

from __future__ import annotations

import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from loopback_servers import (
    LoopbackServer,
    Recorded,
    Reply,
    anthropic_error,
    anthropic_images,
    anthropic_model,
    anthropic_text,
    closed_port_url,
    first_pixel,
    gemini_blocked_prompt,
    gemini_error,
    gemini_images,
    gemini_text,
    openai_error,
    openai_images,
    openai_models,
    openai_text,
)

from goalladder.judges import (
    JudgeConfig,
    JudgeSetupError,
    Observation,
    Query,
    Verdict,
    build_judge_pool,
    probe_judge,
)
from goalladder.judges.prompt import IMAGE_LABELS
from goalladder.judges.query_log import QUERY_LOG_NAME

SECRET = "sk-test-SECRET-key-0123456789"
RED, BLUE, GREEN = (250, 10, 10), (10, 10, 250), (10, 250, 10)
INSTRUCTION = "is pole balanced upright"


@dataclass
class Provider:
    kind: str
    key_env: str
    text: Callable[..., dict[str, Any]]
    error: Callable[[int, str], dict[str, Any]]
    images: Callable[[dict[str, Any]], list[tuple[str, bytes]]]
    model_info: Callable[[str], dict[str, Any]]
    url_suffix: str = ""

    def key_sent(self, request: Recorded) -> str:
        headers = request.headers
        if self.kind == "gemini":
            return headers.get("x-goog-api-key", "")
        if self.kind == "anthropic" and "x-api-key" in headers:
            return headers["x-api-key"]
        return headers.get("authorization", "").removeprefix("Bearer ")


PROVIDERS = {
    "gemini": Provider(
        "gemini",
        "GEMINI_API_KEY",
        gemini_text,
        lambda code, message: gemini_error(code, message),
        gemini_images,
        lambda model: {"name": f"models/{model}", "displayName": model},
    ),
    "openai": Provider(
        "openai",
        "OPENAI_API_KEY",
        openai_text,
        lambda code, message: openai_error(message),
        openai_images,
        lambda model: openai_models(model, "other-model"),
        url_suffix="/v1",
    ),
    "anthropic": Provider(
        "anthropic",
        "ANTHROPIC_API_KEY",
        anthropic_text,
        lambda code, message: anthropic_error("api_error", message),
        anthropic_images,
        anthropic_model,
    ),
}


@pytest.fixture(params=list(PROVIDERS))
def provider(request: pytest.FixtureRequest) -> Provider:
    return PROVIDERS[request.param]


@pytest.fixture
def server() -> Iterator[LoopbackServer]:
    loopback = LoopbackServer()
    yield loopback
    loopback.close()


@pytest.fixture(autouse=True)
def keys(monkeypatch: pytest.MonkeyPatch) -> None:
    for name in ("GEMINI_API_KEY", "GOOGLE_API_KEY", "OPENAI_API_KEY", "ANTHROPIC_API_KEY"):
        monkeypatch.setenv(name, SECRET)
    for name in ("GOOGLE_GEMINI_BASE_URL", "OPENAI_BASE_URL", "ANTHROPIC_BASE_URL"):
        monkeypatch.delenv(name, raising=False)


def config_for(provider: Provider, server: LoopbackServer, **overrides: Any) -> JudgeConfig:
    settings: dict[str, Any] = {
        "kind": provider.kind,
        "base_url": server.url + provider.url_suffix,
        "timeout_s": 2.0,
        "max_retries": 2,
        "retry_base_delay_s": 0.01,
        "retry_max_delay_s": 1.0,
        "cache": False,
        "max_concurrency": 2,
    }
    settings.update(overrides)
    return JudgeConfig(**settings)


def frame(color: tuple[int, int, int], size: int = 32) -> np.ndarray:
    return np.full((size, size, 3), color, np.uint8)


def query(first: tuple[int, int, int] = RED, second: tuple[int, int, int] = BLUE) -> Query:
    return Query(Observation(frame(first)), Observation(frame(second)), INSTRUCTION)


def ask(config: JudgeConfig, *queries: Query, run_dir: Path | None = None, cache_dir=None):
    """Answers in submission order, and the pool's stats."""
    pool = build_judge_pool(config, run_dir=run_dir, seed=0, cache_dir=cache_dir)
    try:
        for index, q in enumerate(queries):
            pool.submit(q, tag=index)
        results = sorted(pool.wait_all(timeout=30), key=lambda r: r[0])
        return [answer for _, _, answer in results], pool.stats
    finally:
        pool.close()


def json_answer(answer: int) -> str:
    return f'{{"reasoning": "the pole is more upright", "answer": {answer}}}'


# --- requests and answers ---------------------------------------------------------------


def test_request_carries_both_images_in_order_and_the_key(provider, server) -> None:
    server.post(Reply(200, provider.text(json_answer(2))))
    [answer], stats = ask(config_for(provider, server), query(RED, BLUE))
    assert answer.verdict == Verdict.SECOND and answer.error is None
    assert answer.input_tokens == 1000 and answer.output_tokens == 50
    [request] = server.posts
    assert provider.key_sent(request) == SECRET
    body = request.json()
    images = provider.images(body)
    assert [label for label, _ in images] == list(IMAGE_LABELS)
    assert [first_pixel(png) for _, png in images] == [list(RED), list(BLUE)]
    assert all(len(png) > 0 for _, png in images)
    text = request.body.decode()
    assert "The goal is pole balanced upright." in text
    assert stats["queries"] == 1 and stats["first"] == 0 and stats["second"] == 1


def test_request_options_per_provider(provider, server) -> None:
    server.post(Reply(200, provider.text(json_answer(1))))
    ask(config_for(provider, server, min_image_size=128), query())
    request = server.posts[0]
    body = request.json()
    png = provider.images(body)[0][1]
    from goalladder.judges.prompt import decode_png

    assert decode_png(png).shape == (128, 128, 3)  # 32 px upscaled
    if provider.kind == "gemini":
        assert request.path.endswith("/models/gemini-2.0-flash:generateContent")
        assert request.path.startswith(("/v1/", "/v1beta/"))
        generation = body["generationConfig"]
        assert generation["temperature"] == 0
        assert generation["responseMimeType"] == "application/json"
        assert "answer" in generation["responseSchema"]["properties"]
    elif provider.kind == "openai":
        assert request.path == "/v1/chat/completions"
        assert body["model"] == "gpt-4.1-mini" and body["temperature"] == 0
        assert body["response_format"]["type"] == "json_schema"
        assert body["response_format"]["json_schema"]["strict"] is True
    else:
        assert request.path == "/v1/messages"
        assert body["model"] == "claude-haiku-4-5" and "temperature" not in body
        assert body["output_config"]["format"]["type"] == "json_schema"
        assert "anthropic-version" in request.headers


def test_structured_output_off_sends_no_schema(provider, server) -> None:
    server.post(Reply(200, provider.text("Image 1 is better.")))
    [answer], _ = ask(config_for(provider, server, structured_output=False), query())
    assert answer.verdict == Verdict.FIRST
    body = server.posts[0].json()
    assert "responseSchema" not in body.get("generationConfig", {})
    assert "response_format" not in body and "output_config" not in body


@pytest.mark.parametrize(
    ("text", "verdict", "error"),
    [
        ("```json\n" + json_answer(1) + "\n```", Verdict.FIRST, None),
        ("Image 2 looks more upright.\nAnswer: 2", Verdict.SECOND, None),
        (json_answer(0), Verdict.NO_DECISION, None),
        ("zxcv qwerty", Verdict.NO_DECISION, "unparseable answer"),
        ("I cannot determine this from the images.", Verdict.NO_DECISION, "refusal"),
    ],
)
def test_free_text_and_garbage(provider, server, text, verdict, error) -> None:
    server.post(Reply(200, provider.text(text)))
    [answer], _ = ask(config_for(provider, server), query())
    assert (answer.verdict, answer.error) == (verdict, error)
    assert answer.raw == text
    assert not answer.extra.get("transport_error")


def blocked_replies(kind: str) -> list[dict[str, Any]]:
    if kind == "gemini":
        return [gemini_text(None, finish="SAFETY"), gemini_blocked_prompt()]
    if kind == "openai":
        return [
            openai_text(None, refusal="I can't help with that."),
            openai_text(None, "content_filter"),
        ]
    return [anthropic_text(None, stop="refusal"), anthropic_text("", stop="refusal")]


def test_blocked_and_empty_answers_are_no_decision(provider, server) -> None:
    replies = [*blocked_replies(provider.kind), provider.text("")]
    server.post(*(Reply(200, body) for body in replies))
    answers, stats = ask(config_for(provider, server, max_concurrency=0), *[query()] * len(replies))
    assert [a.verdict for a in answers] == [Verdict.NO_DECISION] * len(replies)
    assert all(a.error and a.error.startswith("blocked") for a in answers[:-1]), answers
    assert answers[-1].error == "empty answer"
    assert len(server.posts) == len(replies)  # a blocked answer is not retried
    assert stats["errors"] == len(replies) and stats["transport_errors"] == 0


# --- failures ---------------------------------------------------------------------------


def test_429_with_retry_after_then_success(provider, server) -> None:
    server.post(
        Reply(429, provider.error(429, "slow down"), headers={"retry-after": "0.3"}),
        Reply(200, provider.text(json_answer(1))),
    )
    start = time.monotonic()
    [answer], stats = ask(config_for(provider, server), query())
    assert time.monotonic() - start >= 0.3  # the server's retry-after beats a 10 ms backoff
    assert answer.verdict == Verdict.FIRST and answer.error is None
    assert answer.extra["attempts"] == 2 and len(server.posts) == 2
    assert stats["queries"] == 1 and stats["errors"] == 0


def test_500_storm_ends_in_no_decision_and_training_goes_on(provider, server) -> None:
    server.post(Reply(500, provider.error(500, "internal")))
    [answer, _second], stats = ask(
        config_for(provider, server, max_concurrency=1), query(), query()
    )
    assert answer.verdict == Verdict.NO_DECISION
    assert answer.error is not None and "HTTP 500" in answer.error and "3 attempts" in answer.error
    assert answer.extra["transport_error"]
    assert len(server.posts) == 6  # 1 + max_retries, for each of the two queries
    assert stats["errors"] == 2 and stats["transport_errors"] == 2 and stats["pending"] == 0


@pytest.mark.parametrize("status", [400, 401, 403, 404])
def test_client_errors_are_not_retried(provider, server, status) -> None:
    server.post(Reply(status, provider.error(status, "bad request")))
    [answer], _ = ask(config_for(provider, server), query())
    assert answer.verdict == Verdict.NO_DECISION and f"HTTP {status}" in (answer.error or "")
    assert len(server.posts) == 1


def test_timeouts_are_retried_then_no_decision(provider, server) -> None:
    server.post(Reply(200, provider.text(json_answer(1)), delay_s=1.5))
    config = config_for(provider, server, timeout_s=0.3, max_retries=1)
    start = time.monotonic()
    [answer], _ = ask(config, query())
    assert answer.verdict == Verdict.NO_DECISION and "timeout" in (answer.error or "")
    assert len(server.posts) == 2
    assert time.monotonic() - start < 1.4  # the SDK timeout cut each wait short


def test_connection_refused_is_no_decision(provider, server) -> None:
    config = config_for(provider, server, base_url=closed_port_url() + provider.url_suffix)
    [answer], _ = ask(config, query())
    assert answer.verdict == Verdict.NO_DECISION and "connection" in (answer.error or "")
    assert answer.extra["attempts"] == 3


# --- cache and budget -------------------------------------------------------------------


def test_cache_hit_after_restart_and_fresh_answers_to_a_repeat(provider, server, tmp_path) -> None:
    server.post(Reply(200, provider.text(json_answer(2))))
    config = config_for(provider, server, cache=True, max_concurrency=0)
    # A pair asked twice in a run is asked twice: each asking is evidence of its own.
    answers, stats = ask(config, query(RED, BLUE), query(RED, BLUE), cache_dir=tmp_path)
    assert len(server.posts) == 2
    assert [a.cached for a in answers] == [False, False] and stats["queries"] == 2
    # The same sequence again (a rerun on the same cache) pays nothing...
    answers, stats = ask(config, query(RED, BLUE), query(RED, BLUE), cache_dir=tmp_path)
    assert len(server.posts) == 2
    assert all(a.cached for a in answers) and answers[1].verdict == Verdict.SECOND
    assert answers[1].cost_usd == 0 and stats["queries"] == 0 and stats["cached"] == 2
    # ...and the other order is another question.
    answers, stats = ask(config, query(BLUE, RED), query(RED, BLUE), cache_dir=tmp_path)
    assert len(server.posts) == 3
    assert [a.cached for a in answers] == [False, True] and stats["queries"] == 1


def test_transport_errors_are_not_cached(provider, server, tmp_path) -> None:
    server.post(Reply(503, provider.error(503, "busy")), Reply(200, provider.text(json_answer(1))))
    config = config_for(provider, server, cache=True, max_retries=0, max_concurrency=0)
    answers, _ = ask(config, query(), query(), cache_dir=tmp_path)
    assert [a.verdict for a in answers] == [Verdict.NO_DECISION, Verdict.FIRST]
    assert [a.cached for a in answers] == [False, False] and len(server.posts) == 2


def test_budget_stops_queries_but_not_cache_hits(provider, server, tmp_path) -> None:
    server.post(Reply(200, provider.text(json_answer(1))))
    config = config_for(provider, server, cache=True, max_queries=2, max_concurrency=0)
    pairs = [query(RED, BLUE), query(BLUE, GREEN), query(GREEN, RED), query(RED, BLUE)]
    answers, stats = ask(config, *pairs, cache_dir=tmp_path)
    assert len(server.posts) == 2
    assert answers[2].verdict == Verdict.NO_DECISION and answers[2].error == "budget exhausted"
    # A pair asked a second time in a run is a new query (fresh evidence), not a cache hit.
    assert not answers[3].cached and answers[3].error == "budget exhausted"
    assert stats["queries"] == 2 and stats["budget_exhausted"] == 1
    assert stats["budget_skipped"] == 2 and stats["errors"] == 0
    # The same run again (a rerun, a resume) is answered from the cache, budget or not.
    again, stats = ask(config, *pairs[:2], cache_dir=tmp_path)
    assert all(a.cached and a.verdict == Verdict.FIRST for a in again)
    assert len(server.posts) == 2 and stats["queries"] == 0


def priced_at_a_tenth_of_a_cent(provider, server, concurrency: int) -> JudgeConfig:
    """$1 per 1M input tokens (answers of 1,000 tokens: $0.001 each), a $0.0035 budget."""
    return config_for(
        provider,
        server,
        max_cost_usd=0.0035,
        usd_per_mtok_input=1.0,
        usd_per_mtok_output=0.0,
        max_concurrency=concurrency,
    )


def test_cost_budget_uses_the_price_table_and_is_never_exceeded(provider, server) -> None:
    server.post(Reply(200, provider.text(json_answer(1), tokens=(1000, 0))))
    # Each answer costs $0.001; a query is reserved at $0.0015 (1,500 input tokens) before it
    # is sent, so a fourth ($0.003 spent + $0.0015 reserved) would pass $0.0035: refused.
    answers, stats = ask(priced_at_a_tenth_of_a_cent(provider, server, 0), *[query()] * 4)
    assert [a.cost_usd for a in answers] == [pytest.approx(0.001)] * 3 + [0.0]
    assert answers[3].error == "budget exhausted"
    assert len(server.posts) == 3 and stats["cost_usd"] == pytest.approx(0.003)


def test_queries_in_flight_cannot_overshoot_the_cost_budget(provider, server) -> None:
    server.post(Reply(200, provider.text(json_answer(1), tokens=(1000, 0)), delay_s=0.3))
    answers, stats = ask(priced_at_a_tenth_of_a_cent(provider, server, 8), *[query()] * 8)
    assert stats["cost_usd"] <= 0.0035 and len(server.posts) == 2  # 2 x $0.0015 reserved
    assert sum(a.error == "budget exhausted" for a in answers) == 6


def test_default_models_have_prices_and_unknown_models_cost_zero(provider, server) -> None:
    server.post(Reply(200, provider.text(json_answer(1), tokens=(1_000_000, 0))))
    [priced], _ = ask(config_for(provider, server), query())
    assert priced.cost_usd > 0 and "cost_note" not in priced.extra
    [unpriced], _ = ask(config_for(provider, server, model="some-local-model"), query())
    assert unpriced.cost_usd == 0 and "no price" in str(unpriced.extra["cost_note"])


# --- secrets ----------------------------------------------------------------------------


def test_key_is_in_no_file_written(provider, server, tmp_path) -> None:
    run_dir, cache_dir = tmp_path / "run", tmp_path / "cache"
    server.post(
        Reply(401, provider.error(401, f"Incorrect API key provided: {SECRET}")),
        Reply(200, provider.text(json_answer(2))),
    )
    config = config_for(provider, server, cache=True, max_concurrency=0)
    answers, _ = ask(config, query(), query(BLUE, RED), run_dir=run_dir, cache_dir=cache_dir)
    assert provider.key_sent(server.posts[0]) == SECRET  # the key did travel, in its header
    assert SECRET not in (answers[0].error or "") and "***" in (answers[0].error or "")
    log_lines = (run_dir / QUERY_LOG_NAME).read_text().splitlines()
    assert len(log_lines) == 2 and '"verdict": "SECOND"' in log_lines[1]
    written = [p for p in tmp_path.rglob("*") if p.is_file()]
    assert any(p.suffix == ".sqlite" for p in written)
    for path in written:
        assert SECRET.encode() not in path.read_bytes(), path


# --- probes -----------------------------------------------------------------------------


def test_probe_passes_on_a_served_model(provider, server) -> None:
    server.get = Reply(200, provider.model_info(JudgeConfig(kind=provider.kind).resolved_model()))
    probe_judge(config_for(provider, server))
    assert [r.method for r in server.requests] == ["GET"]
    assert provider.key_sent(server.requests[0]) == SECRET


def test_probe_retries_a_busy_endpoint(provider, server) -> None:
    busy = Reply(429, provider.error(429, "slow down"), headers={"retry-after": "0.1"})
    server.gets.extend([busy, Reply(503, provider.error(503, "overloaded"))])
    server.get = Reply(200, provider.model_info(JudgeConfig(kind=provider.kind).resolved_model()))
    probe_judge(config_for(provider, server))
    assert [r.method for r in server.requests] == ["GET"] * 3


def test_probe_gives_up_on_an_endpoint_busy_for_long(provider, server, monkeypatch) -> None:
    monkeypatch.setattr("goalladder.judges.factory.PROBE_MAX_WAIT_S", 0.05)
    server.get = Reply(503, provider.error(503, "overloaded"))
    with pytest.raises(JudgeSetupError, match="probe failed") as error:
        probe_judge(config_for(provider, server))
    assert len(server.requests) == 4 and "\n" not in str(error.value)


def test_probe_missing_key(provider, server, monkeypatch) -> None:
    for name in ("GEMINI_API_KEY", "GOOGLE_API_KEY", "OPENAI_API_KEY", "ANTHROPIC_API_KEY"):
        monkeypatch.delenv(name)
    config = config_for(provider, server, base_url=None)
    with pytest.raises(JudgeSetupError, match=f"no API key: set {provider.key_env}"):
        probe_judge(config)


def test_probe_unreachable_endpoint(provider) -> None:
    config = JudgeConfig(kind=provider.kind, base_url=closed_port_url() + provider.url_suffix)
    with pytest.raises(JudgeSetupError, match="cannot reach the endpoint") as error:
        probe_judge(config)
    assert "\n" not in str(error.value)


def test_probe_unknown_model(provider, server) -> None:
    server.get = Reply(404, provider.error(404, "model not found"))
    if provider.kind == "openai":
        server.get = Reply(200, openai_models("llava:latest", "qwen2.5-vl"))
    with pytest.raises(JudgeSetupError, match="unknown model"):
        probe_judge(config_for(provider, server, model="no-such-model"))


def test_probe_rejected_key(provider, server) -> None:
    server.get = Reply(401, provider.error(401, "invalid key"))
    with pytest.raises(JudgeSetupError, match=f"authentication failed, check {provider.key_env}"):
        probe_judge(config_for(provider, server))


@pytest.mark.parametrize("url", ["localhost:8000/v1", "ftp://host/v1", "http://", "http://h:x/"])
def test_probe_invalid_base_url(provider, url) -> None:
    with pytest.raises(JudgeSetupError, match="invalid base URL"):
        probe_judge(JudgeConfig(kind=provider.kind, base_url=url))


def test_probe_simulated_is_a_no_op() -> None:
    probe_judge(JudgeConfig(kind="simulated"))


# --- OpenAI-compatible local servers ----------------------------------------------------


def test_openai_local_server_needs_no_key(server, monkeypatch) -> None:
    monkeypatch.delenv("OPENAI_API_KEY")
    server.get = Reply(200, openai_models("llava:latest"))
    probe_judge(JudgeConfig(kind="openai", base_url=server.url + "/v1", model="llava"))
    assert server.requests[0].headers["authorization"].startswith("Bearer not-needed")
    with pytest.raises(JudgeSetupError, match="no API key"):
        probe_judge(JudgeConfig(kind="openai", base_url="https://api.example.com/v1"))


def test_openai_server_without_model_list_is_probed_by_a_tiny_completion(server) -> None:
    server.get = Reply(404, openai_error("not found"))
    server.post(Reply(200, openai_text("OK")))
    probe_judge(config_for(PROVIDERS["openai"], server, model="served-anyway"))
    assert server.posts[0].json()["max_tokens"] == 1
    server.post(Reply(404, openai_error("model 'x' not found")))
    with pytest.raises(JudgeSetupError, match="unknown model"):
        probe_judge(config_for(PROVIDERS["openai"], server, model="x"))


def test_gemini_retry_delay_from_error_body(server) -> None:
    body = gemini_error(429, "quota")
    body["error"]["details"] = [
        {"@type": "type.googleapis.com/google.rpc.RetryInfo", "retryDelay": "0.3s"}
    ]
    server.post(Reply(429, body), Reply(200, gemini_text(json_answer(2))))
    start = time.monotonic()
    [answer], _ = ask(config_for(PROVIDERS["gemini"], server), query())
    assert answer.verdict == Verdict.SECOND and time.monotonic() - start >= 0.3
