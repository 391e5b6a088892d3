"""The command line as a user runs it: bad input, determinism, crash and resume."""

import datetime
import json
import os
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch

from goalladder.cli import main, train_config_from_argv
from goalladder.preflight import prepare
from goalladder.runner import run_training

CLI = [sys.executable, "-m", "goalladder.cli"]
DEBUG = ["--preset", "debug", "--no-progress-bar"]


def run_cli(*args: str, timeout: float = 120) -> subprocess.CompletedProcess:
    env = {**os.environ, "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl")}
    return subprocess.run([*CLI, *args], capture_output=True, text=True, timeout=timeout, env=env)


def test_bad_input_is_one_line_and_exit_2_writing_nothing(tmp_path):
    """benchmarks/bad_inputs.py: every case of its table across train, eval, calibrate, sweep
    and report ends with exit 2 and one line naming the problem, and writes nothing."""
    out = tmp_path / "bad_inputs.md"
    script = Path(__file__).resolve().parents[1] / "benchmarks" / "bad_inputs.py"
    result = subprocess.run([sys.executable, str(script), "--out", str(out)],
                            capture_output=True, text=True, timeout=600)  # fmt: skip
    assert result.returncode == 0, result.stdout[-4000:] + result.stderr[-2000:]
    rows = [line for line in out.read_text().splitlines() if line.startswith("| ")][1:]
    assert len(rows) >= 20 and all(row.endswith("| yes |") for row in rows)


@pytest.mark.parametrize(
    "args",
    [
        ["train", "--env", "nope"],
        ["train", "--env", "drawer-open", "--steps", "0"],
        ["train", "--env", "cartpole", "--judge", "gemini"],
        ["train", "--env", "cartpole", "--method", "rl-vlm-f", "--rl-vlm-f.ensemble", "0"],
        ["train", "--env", "cartpole", "--env.progress", "shaped"],
        ["train", "--env", "cartpole", "--goalladder.pixel-cells", "16"],
        ["eval", "/no/such/run"],
        ["eval", ".", "--episodes", "0"],
        ["calibrate", "--env", "nope"],
        ["calibrate", "--env", "mountaincar", "--progress", "shaped"],
    ],
)
def test_bad_input_is_answered_before_torch_or_an_environment_loads(args, monkeypatch):
    """The checks (config, method registry, preflight, eval's and calibrate's own) import
    neither torch nor mujoco, so a bad option costs a second, not the seconds torch takes."""
    monkeypatch.delenv("GEMINI_API_KEY", raising=False)
    monkeypatch.delenv("GOOGLE_API_KEY", raising=False)
    probe = (
        "import sys\nfrom goalladder.cli import main\n"
        "try:\n    main(sys.argv[1:])\nexcept SystemExit as stop:\n"
        "    loaded = sorted({'torch', 'mujoco', 'metaworld'} & set(sys.modules))\n"
        "    print(stop.code, loaded)\n"
    )
    result = subprocess.run([sys.executable, "-c", probe, *args],
                            capture_output=True, text=True, timeout=60)  # fmt: skip
    assert result.stdout.strip() == "2 []", result.stdout + result.stderr
    assert len(result.stderr.strip().splitlines()) == 1


def test_envs_lists_the_seven_tasks(capsys):
    assert main(["envs"]) == 0
    out = capsys.readouterr().out
    for task in (
        "cartpole",
        "mountaincar",
        "drawer-open",
        "drawer-close",
        "sweep-into",
        "window-open",
        "button-press-topdown",
    ):
        assert task in out
    assert "is pole balanced upright" in out


def train_oracle_debug(run_dir: Path, steps: int, *extra: str) -> dict:
    cfg = train_config_from_argv(
        [
            "--env",
            "cartpole",
            "--method",
            "oracle",
            *DEBUG,
            "--steps",
            str(steps),
            "--run-dir",
            str(run_dir),
            *extra,
        ]
    )
    return run_training(cfg, prepare(cfg))


def strip_times(rows):
    return [{k: v for k, v in row.items() if not k.startswith("time/")} for row in rows]


def read_rows(run_dir: Path):
    return [json.loads(line) for line in (run_dir / "metrics.jsonl").read_text().splitlines()]


def test_same_seed_same_metrics(tmp_path):
    rows = []
    for name in ("a", "b"):
        train_oracle_debug(tmp_path / name, 300)
        rows.append(strip_times(read_rows(tmp_path / name)))
    assert rows[0] == rows[1]
    assert len(rows[0]) == 3 and "train/critic_loss" in rows[0][-1]
    summary = json.loads((tmp_path / "a" / "summary.json").read_text())
    assert set(summary) >= {"final_eval_success", "best_eval_success", "steps", "wall_time_s"}
    assert summary["steps"] == 300


def test_rerun_of_a_finished_run_does_no_more_steps_and_fresh_starts_over(tmp_path):
    train_oracle_debug(tmp_path, 200)
    first = read_rows(tmp_path)
    assert train_oracle_debug(tmp_path, 200)["steps"] == 200
    assert read_rows(tmp_path) == first
    train_oracle_debug(tmp_path, 200, "--fresh")
    assert strip_times(read_rows(tmp_path)) == strip_times(first)


def test_a_resume_compares_only_the_settings_its_method_reads(tmp_path):
    """An oracle run reads no GoalLadder or judge setting: a rerun that changes one (as a
    preset's new GoalLadder default does) resumes it; a change to its own SAC is refused."""
    from goalladder.errors import ConfigError

    train_oracle_debug(tmp_path, 200)
    other_method = ("--goalladder.buffer-capacity", "25", "--judge.teacher.mistake-rate", "0.5")
    assert train_oracle_debug(tmp_path, 300, *other_method)["steps"] == 300
    with pytest.raises(ConfigError, match=r"other settings \(sac.batch_size: 64 -> 32\)"):
        train_oracle_debug(tmp_path, 400, "--sac.batch-size", "32")


def test_eval_writes_a_video(tmp_path):
    train_oracle_debug(tmp_path, 200)
    result = run_cli("eval", str(tmp_path), "--episodes", "2")
    assert result.returncode == 0, result.stderr
    out = json.loads(result.stdout.strip().splitlines()[-1])
    assert 0.0 <= out["success"] <= 1.0 and len(out["successes"]) == 2
    assert (tmp_path / "eval.gif").stat().st_size > 1000


def test_rerun_with_more_steps_keeps_the_stored_frames(tmp_path):
    """The replay's ring is sized by the steps asked for; a longer rerun grows it and keeps
    every stored frame (the relabel re-encodes them all)."""
    import numpy as np

    def train(steps: int) -> dict:
        argv = ["--env", "cartpole", *DEBUG, "--steps", str(steps), "--run-dir", str(tmp_path)]
        cfg = train_config_from_argv(argv)
        return run_training(cfg, prepare(cfg))

    train(200)
    frames_path = tmp_path / "frames.u8"
    before = np.fromfile(frames_path, dtype=np.uint8).reshape(-1, 32, 32, 3)
    assert len(before) == 200 and all(before[i].any() for i in range(200))
    assert train(400)["steps"] == 400
    after = np.fromfile(frames_path, dtype=np.uint8).reshape(-1, 32, 32, 3)
    assert len(after) == 400
    assert np.array_equal(after[:200], before)
    assert all(after[i].any() for i in range(400))


def test_foreign_or_damaged_run_directories_are_one_line(tmp_path):
    foreign = tmp_path / "foreign"
    foreign.mkdir()
    (foreign / "config.json").write_text('{"foo": 1}')
    (foreign / "checkpoint.pt").write_bytes(b"garbage")
    result = run_cli("eval", str(foreign), timeout=60)
    assert result.returncode == 2 and "not a GoalLadder run's config" in result.stderr
    assert result.stderr.count("\n") == 1

    run_dir = tmp_path / "run"
    train_oracle_debug(run_dir, 200)
    checkpoint, previous = run_dir / "checkpoint.pt", run_dir / "checkpoint.prev.pt"
    assert torch.load(previous, weights_only=False)["step"] == 200  # kept beside the latest
    # A damaged latest checkpoint: the previous one is resumed from, with one warning line.
    checkpoint.write_bytes(checkpoint.read_bytes()[:5000])  # truncated
    result = run_cli("eval", str(run_dir), "--episodes", "1", timeout=60)
    assert result.returncode == 0, result.stderr[-2000:]
    assert "using the previous one, checkpoint.prev.pt (step 200)" in result.stderr
    # Both damaged: refused with one line, never a traceback.
    previous.write_bytes(previous.read_bytes()[:5000])
    for args in (("eval", str(run_dir)), ("train", "--env", "cartpole", "--method", "oracle",
                 *DEBUG, "--steps", "400", "--run-dir", str(run_dir))):  # fmt: skip
        result = run_cli(*args, timeout=60)
        assert result.returncode == 2, result.stderr[-2000:]
        assert result.stderr.count("\n") == 1 and "cannot read" in result.stderr
    previous.unlink()
    # A checkpoint holding an object of any other type is refused, not unpickled.
    torch.save({"step": 1, "agent": datetime.datetime.now()}, checkpoint)
    result = run_cli("eval", str(run_dir), timeout=60)
    assert result.returncode == 2 and "cannot read" in result.stderr


def test_a_second_trainer_on_the_same_run_directory_is_refused(tmp_path):
    run_dir = tmp_path / "run"
    args = ["train", "--env", "cartpole", "--method", "oracle", *DEBUG, "--steps", "20000",
            "--run-dir", str(run_dir)]  # fmt: skip
    first = subprocess.Popen([*CLI, *args], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        deadline = time.time() + 60
        while time.time() < deadline and not (run_dir / "checkpoint.pt").exists():
            time.sleep(0.1)
        second = run_cli(*args, timeout=60)
        assert second.returncode == 2 and second.stderr.count("\n") == 1
        assert "another trainer is running" in second.stderr
    finally:
        first.kill()
        first.wait(timeout=30)
    # The lock dies with its holder, even by kill -9: a rerun goes ahead.
    rerun = run_cli(*args[:-4], "--steps", "300", "--replay-capacity", "20000",
                    "--run-dir", str(run_dir))  # fmt: skip
    assert rerun.returncode == 0, rerun.stderr[-2000:]


def test_tensorboard_gets_the_eval_rollout_and_the_goal_pictures(tmp_path):
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    run_dir = tmp_path / "run"
    result = run_cli("train", "--env", "cartpole", *DEBUG, "--steps", "600",
                     "--run-dir", str(run_dir))  # fmt: skip
    assert result.returncode == 0, result.stderr[-2000:]
    events = EventAccumulator(str(run_dir / "tb"), size_guidance={"images": 0})
    events.Reload()
    images = set(events.Tags()["images"])
    assert {"eval/rollout", "goals/targets", "goals/ratings"} <= images
    rollout = events.Images("eval/rollout")[0]
    assert rollout.encoded_image_string[:3] == b"GIF" and rollout.width == 32


def test_wandb_offline_mirrors_the_log_and_resumes_the_same_run(tmp_path):
    pytest.importorskip("wandb")
    run_dir = tmp_path / "run"
    env = {**os.environ, "WANDB_MODE": "offline", "WANDB_SILENT": "true"}
    args = ["train", "--env", "cartpole", "--method", "oracle", *DEBUG, "--wandb",
            "--run-dir", str(run_dir)]  # fmt: skip
    first = subprocess.run([*CLI, *args, "--steps", "200"], capture_output=True, text=True,
                           timeout=180, env=env)  # fmt: skip
    assert first.returncode == 0, first.stderr[-2000:]
    run_id = (run_dir / "wandb_id").read_text()
    runs = list((run_dir / "wandb").glob(f"offline-run-*-{run_id}"))
    assert runs and any(p.suffix == ".wandb" for p in runs[0].iterdir())
    second = subprocess.run([*CLI, *args, "--steps", "400"], capture_output=True, text=True,
                            timeout=180, env=env)  # fmt: skip
    assert second.returncode == 0, second.stderr[-2000:]
    assert (run_dir / "wandb_id").read_text() == run_id  # the resumed run continues it
