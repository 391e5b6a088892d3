"""GoalLadder end to end against an OpenAI-compatible VLM server on loopback.

The server (goalladder.judges.pixel_rule_server) answers from the frames' pixels: the image
whose pole is more vertical wins. The run must finish, fill the query log and the cache, pay
nothing for pairs it has seen, and never write the API key anywhere.
"""

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from goalladder.judges.pixel_rule_server import PixelRuleServer

SECRET = "sk-test-0123456789abcdef-do-not-log"


@pytest.fixture()
def server():
    server = PixelRuleServer("cartpole").start()
    yield server
    server.close()


def train(server, run_dir: Path, cache: Path, *extra: str) -> subprocess.CompletedProcess:
    command = [
        sys.executable,
        "-m",
        "goalladder.cli",
        "train",
        "--env",
        "cartpole",
        "--preset",
        "debug",
        "--no-progress-bar",
        "--steps",
        "400",
        "--judge",
        "openai",
        "--base-url",
        server.url,
        "--model",
        "pixel-rule",
        "--judge.api-key-env",
        "GOALLADDER_TEST_KEY",
        "--judge.cache-dir",
        str(cache),
        "--run-dir",
        str(run_dir),
        *extra,
    ]
    env = {**os.environ, "GOALLADDER_TEST_KEY": SECRET}
    return subprocess.run(command, capture_output=True, text=True, timeout=240, env=env)


def test_goalladder_with_an_openai_compatible_server(server, tmp_path):
    cache = tmp_path / "cache"
    # Inline queries (no worker threads) make the run, and so its pairs, reproducible.
    first = train(server, tmp_path / "run1", cache, "--judge.max-concurrency", "0")
    assert first.returncode == 0, first.stderr[-2000:]
    log = [
        json.loads(line)
        for line in (tmp_path / "run1" / "vlm_queries.jsonl").read_text().splitlines()
    ]
    assert len(log) >= 10
    assert all(entry["model"] == "pixel-rule" for entry in log)
    assert {entry["verdict"] for entry in log} & {"FIRST", "SECOND"}
    assert any(cache.iterdir())
    rows = [
        json.loads(line) for line in (tmp_path / "run1" / "metrics.jsonl").read_text().splitlines()
    ]
    assert rows[-1]["vlm/queries"] > 0 and rows[-1]["vlm/errors"] == 0
    requests_after_first = server.requests

    # The same run again in a new directory: every pair was seen, the server is not asked.
    second = train(server, tmp_path / "run2", cache, "--judge.max-concurrency", "0")
    assert second.returncode == 0, second.stderr[-2000:]
    rows = [
        json.loads(line) for line in (tmp_path / "run2" / "metrics.jsonl").read_text().splitlines()
    ]
    assert rows[-1]["vlm/cached"] > 0 and rows[-1]["vlm/queries"] == 0
    assert server.requests == requests_after_first

    # Concurrent queries (the default): each session's answers are applied at the next one.
    third = train(server, tmp_path / "run3", tmp_path / "cache3")
    assert third.returncode == 0, third.stderr[-2000:]
    rows = [
        json.loads(line) for line in (tmp_path / "run3" / "metrics.jsonl").read_text().splitlines()
    ]
    assert rows[-1]["vlm/queries"] > 0 and rows[-1]["vlm/errors"] == 0

    for folder in (tmp_path / "run1", tmp_path / "run2", tmp_path / "run3", cache):
        for path in folder.rglob("*"):
            if path.is_file():
                assert SECRET.encode() not in path.read_bytes(), path


def summary_of(run_dir: Path) -> dict:
    summary = json.loads((run_dir / "summary.json").read_text())
    summary.pop("wall_time_s")
    summary["reward"] = {
        k: v
        for k, v in summary["reward"].items()
        if not k.startswith(("vlm/latency", "reward/relabel"))
    }
    return summary


def test_threaded_judge_run_is_reproduced_by_a_rerun(server, tmp_path):
    """Answers applied at fixed steps: the same command again from scratch asks the same
    queries, all from the cache (kills and resumes: tests/test_chaos.py)."""
    extra = ("--steps", "1200", "--checkpoint-every", "200", "--seed", "3")
    whole = train(server, tmp_path / "whole", tmp_path / "cache_a", *extra)
    assert whole.returncode == 0, whole.stderr[-2000:]
    paid = server.requests
    again = train(server, tmp_path / "again", tmp_path / "cache_a", *extra)
    assert again.returncode == 0 and server.requests == paid  # nothing new asked
    assert summary_of(tmp_path / "again")["reward"]["vlm/cached"] > 0
    assert summary_of(tmp_path / "again")["reward"]["vlm/queries"] == 0  # another run paid
    assert (
        summary_of(tmp_path / "again")["final_eval_return"]
        == summary_of(tmp_path / "whole")["final_eval_return"]
    )


def cli_train(*args: str, env: dict | None = None) -> subprocess.CompletedProcess:
    command = [sys.executable, "-m", "goalladder.cli", "train", "--env", "cartpole", *args]
    return subprocess.run(command, capture_output=True, text=True, timeout=120, env=env)


def test_unreachable_endpoint_fails_at_start_up(tmp_path):
    result = cli_train(
        "--preset",
        "debug",
        "--judge",
        "openai",
        "--base-url",
        "http://127.0.0.1:9/v1",
        "--run-dir",
        str(tmp_path / "run"),
    )
    assert result.returncode == 2
    lines = [ln for ln in result.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and "goalladder: error:" in lines[0], result.stderr
    assert not (tmp_path / "run" / "checkpoint.pt").exists()


def test_missing_key_fails_at_start_up(tmp_path):
    env = {k: v for k, v in os.environ.items() if k not in ("GEMINI_API_KEY", "GOOGLE_API_KEY")}
    result = cli_train("--judge", "gemini", "--run-dir", str(tmp_path / "run"), env=env)
    assert result.returncode == 2
    assert "GEMINI_API_KEY" in result.stderr and len(result.stderr.strip().splitlines()) == 1
