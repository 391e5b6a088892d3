"""JudgePool (inline and threaded, non-blocking, resumable) and the wrappers' own rules."""

from __future__ import annotations

import json
import random
import threading
import time
from collections.abc import Iterator
from email.utils import formatdate

import numpy as np
import pytest
from loopback_servers import LoopbackServer, Reply, openai_error, openai_text

from goalladder.judges import (
    Answer,
    JudgeConfig,
    JudgePool,
    Observation,
    Query,
    TeacherConfig,
    Verdict,
    build_judge_pool,
)
from goalladder.judges.errors import parse_retry_after
from goalladder.judges.query_log import QUERY_LOG_NAME
from goalladder.judges.wrappers import SwapDebiasJudge, TokenBucket, backoff_delay_s, swapped

FRAME = np.zeros((8, 8, 3), np.uint8)
OK = '{"reasoning": "r", "answer": 1}'


def progress_query(first: float, second: float) -> Query:
    return Query(Observation(FRAME, first), Observation(FRAME, second), "open the drawer")


def colour_query(value: int) -> Query:
    return Query(Observation(np.full((8, 8, 3), value, np.uint8)), Observation(FRAME), "x")


@pytest.fixture
def server() -> Iterator[LoopbackServer]:
    loopback = LoopbackServer()
    yield loopback
    loopback.close()


def openai_config(server: LoopbackServer, **overrides: object) -> JudgeConfig:
    settings: dict[str, object] = {
        "kind": "openai",
        "base_url": server.url + "/v1",
        "cache": False,
        "timeout_s": 5.0,
        "retry_base_delay_s": 0.01,
    }
    settings.update(overrides)
    return JudgeConfig(**settings)


def test_simulated_pool_runs_inline_without_threads() -> None:
    threads = threading.active_count()
    pool = build_judge_pool(
        JudgeConfig(teacher=TeacherConfig(preset="oracle")), run_dir=None, seed=0
    )
    pool.submit(progress_query(0.1, 0.9), tag="a")
    [(tag, _, answer)] = pool.poll()
    assert (tag, answer.verdict) == ("a", Verdict.SECOND)
    assert threading.active_count() == threads
    assert pool.poll() == [] and pool.stats["queries"] == 1 and pool.stats["pending"] == 0
    pool.close()


def test_threaded_pool_never_blocks_the_caller(server) -> None:
    server.post(Reply(200, openai_text(OK), delay_s=0.4))
    pool = build_judge_pool(openai_config(server, max_concurrency=4), run_dir=None, seed=0)
    start = time.monotonic()
    for value in range(4):
        pool.submit(colour_query(value), tag=value)
    assert time.monotonic() - start < 0.2
    assert pool.poll() == [] and pool.stats["pending"] == 4
    results = pool.wait_all(timeout=10)
    elapsed = time.monotonic() - start
    assert sorted(tag for tag, _, _ in results) == [0, 1, 2, 3]
    assert elapsed < 1.2, elapsed  # four 0.4 s requests at once, not one after another
    assert pool.stats["pending"] == 0 and pool.stats["queries"] == 4
    pool.close()


def test_rate_limit_spaces_requests(server) -> None:
    server.post(Reply(200, openai_text(OK)))
    config = openai_config(server, max_concurrency=4, requests_per_minute=600)  # one per 0.1 s
    pool = build_judge_pool(config, run_dir=None, seed=0)
    start = time.monotonic()
    for value in range(4):
        pool.submit(colour_query(value))
    assert len(pool.wait_all(timeout=10)) == 4
    assert time.monotonic() - start >= 0.3
    pool.close()


def test_token_bucket_burst_then_rate() -> None:
    bucket = TokenBucket(per_minute=60 * 20, burst=3)  # 20 a second
    waits = [bucket.acquire() for _ in range(5)]
    assert waits[:3] == [0.0, 0.0, 0.0]
    assert 0.0 < waits[3] <= 0.05 + 1e-3 and waits[4] > 0.0


class RaisingJudge:
    name = "raising/test"

    def judge(self, query: Query) -> Answer:
        raise RuntimeError("boom")

    def close(self) -> None:
        pass


def test_a_raising_judge_answers_no_decision() -> None:
    for concurrency in (0, 2):
        pool = JudgePool(RaisingJudge(), max_concurrency=concurrency)
        pool.submit(progress_query(0, 1))
        [(_, _, answer)] = pool.wait_all(timeout=5)
        assert answer.verdict == Verdict.NO_DECISION and "boom" in (answer.error or "")
        assert pool.stats["errors"] == 1
        pool.close()


def test_state_dict_resumes_counters_budget_and_teacher() -> None:
    config = JudgeConfig(max_queries=5)  # vlm-like teacher: noisy, so its random state matters
    queries = [progress_query(i / 10, (9 - i) / 10) for i in range(7)]

    straight = build_judge_pool(config, run_dir=None, seed=3)
    for q in queries:
        straight.submit(q)
    expected = [answer.verdict for _, _, answer in straight.poll()]

    first = build_judge_pool(config, run_dir=None, seed=3)
    for q in queries[:3]:
        first.submit(q)
    resumed_verdicts = [answer.verdict for _, _, answer in first.poll()]
    state = json.loads(json.dumps(first.state_dict()))  # survives a JSON checkpoint
    second = build_judge_pool(config, run_dir=None, seed=3)
    second.load_state_dict(state)
    for q in queries[3:]:
        second.submit(q)
    later = second.poll()
    resumed_verdicts += [answer.verdict for _, _, answer in later]
    assert resumed_verdicts == expected
    assert [a.error for _, _, a in later][-2:] == ["budget exhausted"] * 2
    assert second.stats["queries"] == 5 and second.stats["budget_exhausted"] == 1
    assert second.budget_exhausted


def test_close_cuts_retry_waits_short(server) -> None:
    server.post(Reply(503, openai_error("busy"), headers={"retry-after": "30"}))
    config = openai_config(server, max_concurrency=1, retry_max_delay_s=30.0)
    pool = build_judge_pool(config, run_dir=None, seed=0)
    pool.submit(colour_query(1))
    time.sleep(0.3)
    start = time.monotonic()
    pool.close()
    assert time.monotonic() - start < 3.0
    assert len(server.posts) == 1


def test_swap_debias_needs_both_orders_to_agree(server) -> None:
    server.post(Reply(200, openai_text('{"reasoning": "always two", "answer": 2}')))
    pool = build_judge_pool(openai_config(server, swap_debias=True), run_dir=None, seed=0)
    pool.submit(colour_query(5))
    [(_, _, answer)] = pool.wait_all(timeout=10)
    assert answer.verdict == Verdict.NO_DECISION and answer.error is None
    assert answer.extra["orders"] == ["SECOND", "FIRST"] and not answer.extra["swap_agree"]
    assert len(server.posts) == 2 and pool.stats["queries"] == 2
    pool.close()
    assert isinstance(pool.judge, SwapDebiasJudge)
    assert swapped(Verdict.FIRST) == Verdict.SECOND
    assert swapped(Verdict.NO_DECISION) == Verdict.NO_DECISION


def test_query_log_records_every_ordered_pair(server, tmp_path) -> None:
    server.post(Reply(200, openai_text(OK)))
    config = openai_config(server, cache=True, swap_debias=True, max_concurrency=0)
    pool = build_judge_pool(config, run_dir=tmp_path / "run", seed=0, cache_dir=tmp_path)
    query = colour_query(9)
    pool.submit(query)
    pool.submit(query)  # asked again in the run: fresh answers, not the cached ones
    pool.close()
    again = build_judge_pool(config, run_dir=tmp_path / "run", seed=0, cache_dir=tmp_path)
    again.submit(query)  # the same sequence in a rerun: from the cache
    again.close()
    rows = [
        json.loads(line) for line in (tmp_path / "run" / QUERY_LOG_NAME).read_text().splitlines()
    ]
    assert len(rows) == 6 and [r["cached"] for r in rows] == [False] * 4 + [True] * 2
    first = rows[0]
    assert (first["provider"], first["model"]) == ("openai", "gpt-4.1-mini")
    assert first["first"] == query.first.content_hash() and first["verdict"] == "FIRST"
    assert rows[1]["first"] == query.second.content_hash()  # the swapped order
    assert first["raw"] == OK and first["input_tokens"] == 1000 and first["cost_usd"] > 0
    assert {"time", "latency_s", "output_tokens", "error", "attempts"} <= set(first)


def test_backoff_grows_with_jitter_and_caps() -> None:
    rng = random.Random(0)
    for attempt in range(8):
        delay = backoff_delay_s(attempt, 1.0, 10.0, rng)
        nominal = min(10.0, 2.0**attempt)
        assert nominal / 2 <= delay <= nominal


def test_retry_after_seconds_and_http_date() -> None:
    assert parse_retry_after("2.5") == 2.5
    assert parse_retry_after(None) is None and parse_retry_after("soon") is None
    now = time.time()
    assert parse_retry_after(formatdate(now + 30, usegmt=True), now=now) == pytest.approx(30, abs=1)
    assert parse_retry_after(formatdate(now - 30, usegmt=True), now=now) == 0.0


@pytest.mark.parametrize(
    "field", [{"timeout_s": 0}, {"max_concurrency": -1}, {"requests_per_minute": 0.0}]
)
def test_bad_judge_config_is_a_setup_error(field: dict[str, float]) -> None:
    from goalladder.judges import JudgeSetupError

    with pytest.raises(JudgeSetupError, match="judge config"):
        JudgeConfig(**field)


def test_a_checkpoint_keeps_answers_in_flight_untaken_and_uncounted(server, tmp_path) -> None:
    """A checkpoint written between a session's queries and the next session takes nothing:
    the resumed pool hands over the same answers, counted then, as the uninterrupted one."""
    from goalladder.runs import load_checkpoint, save_checkpoint

    server.post(Reply(200, openai_text(OK), delay_s=0.2))
    config = openai_config(server, max_concurrency=4)
    pool = build_judge_pool(config, run_dir=None, seed=0)
    for value in range(3):
        pool.submit(colour_query(value), tag=(value, "ranking", 7, 8))
    before = pool.stats
    save_checkpoint(tmp_path, {"step": 0, "pool": pool.state_dict()})  # waits for the answers
    assert pool.stats == {**before, "pending": 3.0}  # none taken, none counted
    resumed = build_judge_pool(config, run_dir=None, seed=0)
    checkpoint = load_checkpoint(tmp_path)  # as a run loads it: weights_only
    assert checkpoint is not None
    resumed.load_state_dict(checkpoint["pool"])
    assert resumed.stats == pool.stats
    original, restored = pool.poll(), resumed.poll()
    assert [tag for tag, _, _ in restored] == [tag for tag, _, _ in original]
    for (_, query, answer), (_, query_back, answer_back) in zip(original, restored, strict=True):
        assert np.array_equal(query.first.frame, query_back.first.frame)
        assert (answer_back.verdict, answer_back.raw) == (answer.verdict, answer.raw)
    assert resumed.stats == pool.stats and pool.stats["queries"] == 3
    assert pool.stats["pending"] == 0
    # At a run's end its totals include the answers it will not use, counted once.
    pool.submit(colour_query(9), tag=(3, "ranking", 7, 8))
    pool.count_arrived()
    assert pool.stats["queries"] == 4 and pool.stats["pending"] == 1
    assert len(pool.poll()) == 1 and pool.stats["queries"] == 4
    pool.close()
    resumed.close()
