"""`goalladder sweep`: a grid of ordinary runs on the local pool and on a local Ray instance;
a killed sweep reruns without redoing finished runs; a failing run does not stop the others."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from goalladder.errors import ConfigError
from goalladder.experiment import as_flags, load_experiment, run_status
from goalladder.sweep import run_sweep

CLI = [sys.executable, "-m", "goalladder.cli"]


def write_experiment(tmp_path: Path, body: str) -> Path:
    path = tmp_path / "grid.toml"
    path.write_text(f'runs_root = "{tmp_path / "runs"}"\npreset = "debug"\n' + body)
    return path


GRID = """
tasks = ["cartpole"]
methods = ["oracle", "goalladder"]
seeds = [0]
[overrides]
steps = 300
eval-every = 150
"""


def test_flags_and_the_grid(tmp_path):
    flags = {"sac.batch-size": 128, "fresh": True, "progress_bar": False,
             "goalladder.metric-from-answers": False}  # fmt: skip
    assert as_flags(flags) == [
        "--sac.batch-size", "128", "--fresh", "--no-progress-bar",
        "--goalladder.no-metric-from-answers",
    ]  # fmt: skip
    path = write_experiment(
        tmp_path,
        GRID.replace("seeds = [0]", 'seeds = [0, 1]\nskip = ["cartpole/oracle"]')
        + '[[variants]]\nname = "g5"\noverrides = { "goalladder.reward-gamma" = 5 }\n',
    )
    runs = load_experiment(path).runs()
    assert [run.label for run in runs] == [
        "cartpole/goalladder-g5/seed0",
        "cartpole/goalladder-g5/seed1",
    ]
    assert "--goalladder.reward-gamma" in runs[0].argv and run_status(runs[0]) == "new"


@pytest.mark.parametrize(
    ("body", "message"),
    [
        ("tasks = []\nmethods = ['oracle']\nseeds = [0]\n", "tasks must be a non-empty list"),
        ("workers = 3\n" + GRID, "unknown keys workers"),
        (GRID.replace("oracle", "orakel"), "unknown method 'orakel'"),
        (GRID.replace("steps = 300", "steps = -5"), "--steps must be positive"),
    ],
)
def test_bad_experiment_files_are_one_line(tmp_path, body, message):
    path = write_experiment(tmp_path, body)
    with pytest.raises(ConfigError, match=message):
        load_experiment(path)
    result = subprocess.run([*CLI, "sweep", str(path)], capture_output=True, text=True, timeout=60)
    assert result.returncode == 2 and result.stderr.count("\n") == 1, result.stderr


def test_killed_sweep_reruns_without_redoing_finished_runs(tmp_path):
    path = write_experiment(tmp_path, GRID)
    runs = load_experiment(path).runs()
    args = [*CLI, "sweep", str(path), "--workers", "1", "--no-progress-bar"]
    env = {**os.environ, "MUJOCO_GL": "egl"}
    process = subprocess.Popen(args, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, env=env)
    deadline = time.time() + 120
    while time.time() < deadline and run_status(runs[0]) != "done":
        time.sleep(0.2)
    assert run_status(runs[0]) == "done"
    process.send_signal(signal.SIGKILL)  # mid-way: the second run has started or is about to
    process.wait(timeout=30)
    finished = (runs[0].run_dir / "summary.json").stat().st_mtime_ns
    time.sleep(1)  # the child dies with its sweep: nothing may write to the run any more
    assert all(run_status(r) != "done" for r in runs[1:])

    result = subprocess.run(args, capture_output=True, text=True, timeout=180, env=env)
    assert result.returncode == 0, result.stdout[-2000:] + result.stderr[-2000:]
    assert "1 finished, 1 skipped, 0 failed" in result.stdout
    assert (runs[0].run_dir / "summary.json").stat().st_mtime_ns == finished
    assert all(run_status(r) == "done" for r in runs)
    dry = subprocess.run([*CLI, "sweep", str(path), "--dry-run"], capture_output=True, text=True)
    assert dry.stdout.count("done") == 2
    # Asked for more steps, a finished run is partial again: the rerun resumes it.
    longer = load_experiment(write_experiment(tmp_path, GRID.replace("300", "450"))).runs()
    assert [run_status(r) for r in longer] == ["partial", "partial"]


@pytest.mark.parametrize("to_group", [False, True], ids=["to-the-sweep", "ctrl-c-to-the-group"])
def test_a_stopped_sweep_stops_its_run_at_an_episode_end_and_the_rerun_resumes(tmp_path, to_group):
    import torch

    long_grid = GRID.replace('"oracle", "goalladder"', '"oracle"').replace(
        "seeds = [0]", "seeds = [0, 1]"
    )
    long_grid = long_grid.replace(
        "steps = 300", 'steps = 100000\n"checkpoint-every" = 100000\n"log-every" = 50'
    )
    path = write_experiment(tmp_path, long_grid)
    first, second = load_experiment(path).runs()
    args = [*CLI, "sweep", str(path), "--workers", "1", "--no-progress-bar"]
    env = {**os.environ, "MUJOCO_GL": "egl"}
    # A session of its own: a signal to its group reaches the sweep and its child, as a
    # Ctrl-C in a terminal does, and never this test.
    process = subprocess.Popen(
        args, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, env=env, start_new_session=True
    )
    log, deadline = first.run_dir / "metrics.jsonl", time.time() + 120
    while time.time() < deadline and not (log.exists() and log.read_text().count("\n") >= 3):
        time.sleep(0.1)
    assert log.exists(), "the first run never logged"
    if to_group:
        os.killpg(process.pid, signal.SIGINT)
    else:
        process.send_signal(signal.SIGTERM)  # the sweep alone, as a scheduler or `kill` does
    out, _ = process.communicate(timeout=60)
    text = out.decode()
    assert process.returncode == 1, text
    assert "0 finished, 0 skipped, 0 failed, 2 stopped (rerun to resume)" in text, text
    assert "stopped before it started: cartpole/oracle/seed1" in text
    # The child was not killed with its sweep: it wrote the checkpoint at an episode end (the
    # last stored transition is of the episode just counted), where no periodic one was due.
    state = torch.load(first.run_dir / "checkpoint.pt", weights_only=False)
    logged = json.loads(log.read_text().splitlines()[-1])["step"]
    assert state["step"] >= logged > 0
    assert int(state["replay"]["episode"][state["step"] - 1]) == state["episode"] - 1
    assert run_status(first) == "partial" and run_status(second) == "new"
    # The rerun resumes the first where it stopped and trains the second.
    resumed = write_experiment(tmp_path, long_grid.replace("100000", str(state["step"] + 100), 1))
    result = subprocess.run(
        [*CLI, "sweep", str(resumed), "--workers", "1", "--no-progress-bar"],
        capture_output=True, text=True, timeout=180, env=env,
    )  # fmt: skip
    assert result.returncode == 0 and "2 finished, 0 skipped, 0 failed in" in result.stdout
    assert json.loads((first.run_dir / "summary.json").read_text())["steps"] == state["step"] + 100


def test_a_failing_run_is_reported_and_the_others_finish(tmp_path):
    # The second run's judge is an unreachable server: its start-up probe fails (exit 2).
    path = write_experiment(
        tmp_path,
        GRID
        + '[method_overrides.goalladder]\n"judge.kind" = "openai"\n'
        + '"judge.base-url" = "http://127.0.0.1:9/v1"\n"judge.model" = "m"\n',
    )
    lines: list[str] = []
    result = run_sweep(load_experiment(path), workers=2, progress=False, echo=lines.append)
    assert [run.label for run in result.done] == ["cartpole/oracle/seed0"]
    assert list(result.failed) == ["cartpole/goalladder/seed0"]
    assert "exit 2" in result.failed["cartpole/goalladder/seed0"]
    assert any("failed cartpole/goalladder/seed0" in line for line in lines)


def test_ray_backend_runs_the_grid_on_a_local_instance(tmp_path):
    ray = pytest.importorskip("ray")
    path = write_experiment(tmp_path, GRID.replace('"oracle", "goalladder"', '"oracle"'))
    ray.init(num_cpus=1, include_dashboard=False, log_to_driver=False)
    try:
        result = run_sweep(load_experiment(path), backend="ray", progress=False, echo=print)
    finally:
        ray.shutdown()
    assert [run.label for run in result.done] == ["cartpole/oracle/seed0"] and not result.failed
    summary = json.loads((result.done[0].run_dir / "summary.json").read_text())
    assert summary["steps"] == 300
