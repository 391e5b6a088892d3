"""The method registry, and every method as a user runs it: trains in the debug preset,
survives a kill -9 and resumes by rerunning. Pretrained models are tiny random ones saved in
their real formats (tests/tiny_models.py)."""

from __future__ import annotations

import itertools
import json
import os
import signal
import subprocess
import sys
import time
from dataclasses import fields, replace
from pathlib import Path

import pytest
import torch
from tiny_models import save_tiny_clip, save_tiny_dinov2, save_tiny_s3d

from goalladder.config import TrainConfig
from goalladder.errors import ConfigError
from goalladder.methods import METHODS, default_config

CLI = [sys.executable, "-m", "goalladder.cli"]
DEBUG = ["--preset", "debug", "--no-progress-bar", "--torch-threads", "1"]


@pytest.fixture(scope="module")
def weights(tmp_path_factory) -> dict[str, Path]:
    root = tmp_path_factory.mktemp("weights")
    return {
        "clip": save_tiny_clip(root / "clip"),
        "dinov2": save_tiny_dinov2(root / "dinov2"),
        "s3d": save_tiny_s3d(root / "s3d"),
    }


def method_args(name: str, weights: dict[str, Path]) -> list[str]:
    """What a user adds on the command line for a method (weights, a prompt for Gym)."""
    if name == "vlm-rm":
        return ["--vlm-rm.weights", str(weights["clip"])]
    if name == "roboclip":
        return ["--roboclip.weights", str(weights["s3d"]), "--roboclip.prompt", "pole upright"]
    return []


def test_every_method_has_its_settings_and_a_default_config():
    names = {f.name for f in fields(TrainConfig)}
    for settings in ("goalladder", "rl_vlm_f", "vlm_rm", "roboclip", "fixed_goal"):
        assert settings in names
    for name in METHODS:
        cfg = default_config("cartpole", name, "debug")
        assert cfg.method == name
    assert default_config("cartpole", "goalladder-buffer25", "cpu").goalladder.buffer_capacity == 25
    assert default_config("cartpole", "goalladder", "cpu").goalladder.buffer_capacity == 10


def test_the_cpu_presets_metaworld_reward_passes_each_methods_checks():
    """The cpu preset weighs the pixel cells by the judge's answers on Metaworld: fixed-goal,
    which asks no judge, goes without them; the VAE needs the cells unset, and says so."""
    from goalladder.method.checks import check_goalladder

    for name in ("goalladder", "greedy", "goalladder-buffer25", "fixed-goal"):
        check = METHODS[name].check
        assert check is not None
        check(default_config("drawer-close", name, "cpu"))
    assert not default_config("drawer-close", "fixed-goal", "cpu").goalladder.metric_from_answers
    cpu = default_config("drawer-close", "goalladder", "cpu").goalladder
    vae = replace(cpu, reward_encoder="vae")
    with pytest.raises(ConfigError, match=r"add --goalladder\.pixel-cells None"):
        check_goalladder(vae)
    check_goalladder(replace(vae, pixel_cells=None))


def test_method_list_and_unknown_method():
    listed = subprocess.run(
        [*CLI, "train", "--method", "list"], capture_output=True, text=True, timeout=60
    )
    assert listed.returncode == 0
    assert all(name in listed.stdout for name in METHODS)
    bad = subprocess.run(
        [*CLI, "train", "--method", "rlvlmf"], capture_output=True, text=True, timeout=60
    )
    assert bad.returncode == 2
    assert bad.stderr.count("\n") == 1 and "rl-vlm-f" in bad.stderr


@pytest.mark.parametrize(
    ("extra", "message"),
    [
        (["--method", "vlm-rm"], "GOALLADDER_CLIP_WEIGHTS"),
        (["--method", "roboclip", "--roboclip.prompt", "x"], "GOALLADDER_S3D_WEIGHTS"),
        (["--method", "roboclip"], "prompt"),
        (["--goalladder.reward-encoder", "dinov2"], "GOALLADDER_DINOV2_WEIGHTS"),
        (["--method", "rl-vlm-f", "--rl-vlm-f.ensemble", "0"], "rl-vlm-f.ensemble"),
        (["--goalladder.reward-gamma", "nan"], "reward-gamma"),
        (["--goalladder.target-rung", "beaten"], "target-extrapolation"),
        (["--method", "fixed-goal", "--fixed-goal.goals", "11"], "fixed-goal.goals"),
    ],
)
def test_missing_weights_and_bad_settings_are_one_line(extra, message, tmp_path):
    env = {k: v for k, v in os.environ.items() if not k.startswith("GOALLADDER_")}
    result = subprocess.run(
        [*CLI, "train", "--env", "cartpole", *DEBUG, "--run-dir", str(tmp_path), *extra],
        capture_output=True,
        text=True,
        timeout=60,
        env=env,
    )
    assert result.returncode == 2, result.stderr[-2000:]
    assert result.stderr.count("\n") == 1 and message in result.stderr
    assert not (tmp_path / "checkpoint.pt").exists()


def test_fixed_goal_takes_done_frames_with_the_arm_elsewhere(tmp_path):
    """--fixed-goal.goals 3: three done frames, the first the expert's own, the others from
    other starts and moved on by random actions, so they differ (mostly in the arm)."""
    from goalladder.baselines.fixed_goal import expert_goals
    from goalladder.envs import ENV_SPECS
    from goalladder.reward_source import Parts

    cfg = default_config("drawer-close", "fixed-goal", "debug")
    parts = Parts(cfg=cfg, run_dir=tmp_path, device=torch.device("cpu"), instruction="close",
                  env=ENV_SPECS["drawer-close"])  # fmt: skip
    (alone,) = expert_goals(parts, cfg.fixed_goal)
    cfg.fixed_goal.goals = 3
    goals = expert_goals(parts, cfg.fixed_goal)
    assert len(goals) == 3 and (goals[0].frame == alone.frame).all()
    assert all(abs(g.progress) < 0.06 for g in goals)  # drawer-close: done within 0.06
    changed = [(a.frame != b.frame).any(axis=-1).mean() for a, b in itertools.pairwise(goals)]
    assert min(changed) > 0.01, changed


RUNS = [
    *[(name, []) for name in METHODS if not name.startswith("goalladder-buffer")],
    ("goalladder-buffer5", []),
    ("goalladder", ["--goalladder.reward-encoder", "clip"]),
]


@pytest.mark.parametrize(("name", "extra"), RUNS, ids=[f"{n}{'+' if e else ''}" for n, e in RUNS])
def test_method_trains_and_resumes_after_a_kill(name, extra, weights, tmp_path):
    run_dir = tmp_path / "run"
    if extra[-1:] == ["clip"]:
        extra = [*extra, "--goalladder.encoder-weights", str(weights["clip"])]
    args = [
        "train",
        "--env",
        "cartpole",
        "--method",
        name,
        *DEBUG,
        "--steps",
        "500",
        "--checkpoint-every",
        "100",
        "--run-dir",
        str(run_dir),
        *method_args(name, weights),
        *extra,
    ]
    env = {**os.environ, "MUJOCO_GL": "egl"}
    process = subprocess.Popen(
        [*CLI, *args], stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, env=env
    )
    checkpoint = run_dir / "checkpoint.pt"
    deadline, killed = time.time() + 120, False
    while time.time() < deadline and process.poll() is None:
        if checkpoint.exists() and torch.load(checkpoint, weights_only=False)["step"] >= 200:
            process.send_signal(signal.SIGKILL)
            killed = True
            break
        time.sleep(0.1)
    _, stderr = process.communicate(timeout=30)
    assert killed, stderr.decode()[-2000:]
    saved = torch.load(checkpoint, weights_only=False)
    assert 200 <= saved["step"] < 500

    result = subprocess.run([*CLI, *args], capture_output=True, text=True, timeout=180, env=env)
    assert result.returncode == 0, result.stderr[-2000:]
    summary = json.loads((run_dir / "summary.json").read_text())
    assert summary["steps"] == 500
    rows = [json.loads(line) for line in (run_dir / "metrics.jsonl").read_text().splitlines()]
    steps = [row["step"] for row in rows]
    assert steps == sorted(set(steps)) and steps[-1] == 500
    config = json.loads((run_dir / "config.json").read_text())
    assert config["method"] == name
