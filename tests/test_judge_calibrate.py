"""Calibration recovers a simulated teacher's configured noise, and the pixel-rule server
answers cartpole pairs right through the real OpenAI judge path."""

from __future__ import annotations

import json
import math
import subprocess
import sys
import time
from collections.abc import Iterator

import numpy as np
import pytest

from goalladder.judges import (
    JudgeConfig,
    Observation,
    Query,
    TeacherConfig,
    Verdict,
    build_judge_pool,
    probe_judge,
    run_calibration,
)
from goalladder.judges.calibrate import collect_observations
from goalladder.judges.pixel_rule_server import PixelRuleServer, pole_tilt

INSTRUCTION = "is pole balanced upright"


def calibrate_teacher(teacher: TeacherConfig, pairs: int = 400, **kwargs):
    pool = build_judge_pool(JudgeConfig(teacher=teacher), run_dir=None, seed=1)
    try:
        return run_calibration("cartpole", pool, INSTRUCTION, pairs=pairs, frame_size=32, **kwargs)
    finally:
        pool.close()


def test_calibration_recovers_mistake_and_no_decision_rates(tmp_path) -> None:
    teacher = TeacherConfig(preset="mistake", mistake_rate=0.2, no_decision_rate=0.1)
    report = calibrate_teacher(teacher, out_dir=tmp_path)
    n = report.clear_answers
    assert n >= 700 and report.answers == 800 and report.pairs == 400
    # within four binomial standard deviations of the configured noise
    assert abs(report.teacher["mistake_rate"] - 0.2) < 4 * math.sqrt(0.2 * 0.8 / (0.9 * n))
    assert abs(report.teacher["no_decision_rate"] - 0.1) < 4 * math.sqrt(0.1 * 0.9 / n)
    assert abs(report.teacher["position_bias"]) < 0.25
    assert abs(report.accuracy - 0.8) < 0.06 and abs(report.position_bias) < 0.06
    assert report.errors == 0 and report.cost_usd_total == 0
    saved = json.loads((tmp_path / "calibration.json").read_text())
    assert saved["teacher"] == report.teacher
    assert len((tmp_path / "calibration_answers.jsonl").read_text().splitlines()) == 800
    table = report.table()
    assert "accuracy (clear pairs)" in table and "--judge.teacher.mistake-rate" in table


def test_calibration_recovers_position_bias() -> None:
    teacher = TeacherConfig(preset="oracle", no_decision_rate=0.4, position_bias=-0.5)
    report = calibrate_teacher(teacher)
    assert report.position_bias == pytest.approx(-0.2, abs=0.06)  # q * b
    assert report.no_decision_rate == pytest.approx(0.2, abs=0.06)  # q (1 - |b|)
    assert report.teacher["no_decision_rate"] == pytest.approx(0.4, abs=0.07)
    assert report.teacher["position_bias"] == pytest.approx(-0.5, abs=0.12)
    assert report.teacher["mistake_rate"] == pytest.approx(0.0, abs=0.05)
    # a teacher leaning to the second image is right more often when the better one is second
    assert report.accuracy_better_second > report.accuracy_better_first
    # and the matched teacher reproduces the measurement
    matched = TeacherConfig(preset="oracle", **report.teacher)
    again = calibrate_teacher(matched)
    assert again.position_bias == pytest.approx(report.position_bias, abs=0.07)
    assert again.no_decision_rate == pytest.approx(report.no_decision_rate, abs=0.07)


def test_calibration_frames_span_the_progress_range() -> None:
    observations = collect_observations("cartpole", seed=0, frame_size=32)
    progress = np.array([o.progress for o in observations])
    assert observations[0].frame.shape == (32, 32, 3)
    assert progress.max() > -2.0 and progress.min() < -20.0  # upright and fallen poles


def test_calibration_frames_can_be_ordered_by_shaped_progress() -> None:
    """--progress shaped: the pairs are ordered by Metaworld's dense reward (in [0, 10]),
    which rises as the expert's gripper nears the handle while the drawer has not moved."""
    kwargs = {"seed": 0, "frame_size": 32, "per_episode": 8, "max_steps": 24}
    shaped = collect_observations("drawer-open", progress="shaped", **kwargs)
    distance = collect_observations("drawer-open", **kwargs)
    expert_shaped = np.array([o.progress for o in shaped[:8]])
    expert_distance = np.array([o.progress for o in distance[:8]])
    assert expert_shaped.min() >= 0.0 and expert_shaped.max() <= 10.0
    assert expert_shaped[-1] > expert_shaped[0] + 0.2
    assert np.ptp(expert_distance) < 0.01  # the drawer has not moved yet


@pytest.fixture
def pixel_server() -> Iterator[PixelRuleServer]:
    server = PixelRuleServer("cartpole").start()
    yield server
    server.close()


def test_pixel_rule_server_judges_cartpole_through_the_openai_judge(
    pixel_server, tmp_path, monkeypatch
) -> None:
    monkeypatch.delenv("OPENAI_API_KEY", raising=False)
    config = JudgeConfig(kind="openai", base_url=pixel_server.url, cache_dir=tmp_path)
    probe_judge(config)  # the default model name is listed, no key needed on loopback
    pool = build_judge_pool(config, run_dir=tmp_path, seed=0)
    report = run_calibration("cartpole", pool, INSTRUCTION, pairs=30, frame_size=32)
    pool.close()
    assert report.accuracy == 1.0 and report.errors == 0
    assert report.order_agreement == 1.0 and report.input_tokens_per_query > 500
    assert pixel_server.requests == 60


def test_pixel_rule_server_with_swap_debias_keeps_consistent_verdicts(pixel_server, tmp_path):
    frames = [o for o in collect_observations("cartpole", seed=0, frame_size=32)]
    upright = max(frames, key=lambda o: o.progress)
    fallen = min(frames, key=lambda o: o.progress)
    assert pole_tilt(upright.frame) < pole_tilt(fallen.frame)
    config = JudgeConfig(
        kind="openai", base_url=pixel_server.url, swap_debias=True, cache=False, api_key_env=None
    )
    pool = build_judge_pool(config, run_dir=None, seed=0)
    pool.submit(Query(Observation(fallen.frame), Observation(upright.frame), INSTRUCTION))
    [(_, _, answer)] = pool.wait_all(timeout=10)
    pool.close()
    assert answer.verdict == Verdict.SECOND and answer.extra["swap_agree"]


def test_pixel_rule_server_runs_as_a_module() -> None:
    port = 18765 + int(time.time()) % 1000
    process = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "goalladder.judges.pixel_rule_server",
            "--port",
            str(port),
            "--rule",
            "second",
        ],
        stdout=subprocess.PIPE,
        text=True,
    )
    try:
        assert process.stdout is not None
        line = process.stdout.readline()
        assert f"127.0.0.1:{port}/v1" in line
        config = JudgeConfig(kind="openai", base_url=f"http://127.0.0.1:{port}/v1", cache=False)
        pool = build_judge_pool(config, run_dir=None, seed=0)
        frame = np.zeros((32, 32, 3), np.uint8)
        pool.submit(Query(Observation(frame), Observation(frame), INSTRUCTION))
        [(_, _, answer)] = pool.wait_all(timeout=10)
        pool.close()
        assert answer.verdict == Verdict.SECOND
    finally:
        process.terminate()
        process.wait(timeout=5)


def test_pixel_rule_server_rejects_a_request_without_two_images(pixel_server) -> None:
    import openai

    client = openai.OpenAI(api_key="x", base_url=pixel_server.url, max_retries=0)
    with pytest.raises(openai.BadRequestError, match="expected 2 images"):
        client.chat.completions.create(
            model="pixel-rule", messages=[{"role": "user", "content": "hello"}]
        )
    client.close()
