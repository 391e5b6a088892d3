"""A run directory that fills up mid-run, or is too small to start, and an update that
diverges: one line (exit 1 mid-run, 2 before any compute), the last checkpoint intact, and a
rerun resumes once the cause is gone.
The full disk is a real one: a small tmpfs mounted for the test (skipped where mounting is
not allowed)."""

import os
import subprocess
import sys
import time
from pathlib import Path

import pytest

from goalladder.runs import load_checkpoint

TRAIN = [sys.executable, "-m", "goalladder.cli", "train", "--env", "cartpole", "--method",
         "goalladder", "--preset", "debug", "--no-progress-bar"]  # fmt: skip
ENV = {**os.environ, "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl")}


@pytest.fixture()
def small_disk(tmp_path):
    """mount(size): a tmpfs of that size, unmounted after the test."""
    mounts = []

    def mount(size: str) -> Path:
        folder = tmp_path / f"disk{len(mounts)}"
        folder.mkdir()
        done = subprocess.run(["mount", "-t", "tmpfs", "-o", f"size={size}", "tmpfs",
                               str(folder)], capture_output=True)  # fmt: skip
        if done.returncode != 0:
            pytest.skip("cannot mount a tmpfs here (needs root)")
        mounts.append(folder)
        return folder

    yield mount
    for folder in mounts:
        subprocess.run(["umount", "-l", str(folder)], check=False)


def start_and_wait_for_a_checkpoint(run_dir: Path, steps: int) -> subprocess.Popen:
    command = [*TRAIN, "--steps", str(steps), "--run-dir", str(run_dir)]
    process = subprocess.Popen(command, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                               text=True, env=ENV)  # fmt: skip
    deadline = time.time() + 180
    while time.time() < deadline and process.poll() is None:
        state = (
            load_checkpoint(run_dir, quiet=True) if (run_dir / "checkpoint.pt").exists() else None
        )
        if state is not None and state["step"] >= 400:
            return process
        time.sleep(0.2)
    process.kill()
    raise AssertionError("the run never reached a checkpoint at step >= 400")


def one_error_line(stderr: str) -> str:
    lines = [line for line in stderr.splitlines() if line.strip()]
    assert len(lines) == 1, stderr[-3000:]
    return lines[0]


def test_a_full_disk_mid_run_stops_with_one_line_and_keeps_the_last_checkpoint(small_disk):
    disk = small_disk("32m")
    run_dir = disk / "run"
    process = start_and_wait_for_a_checkpoint(run_dir, 3000)
    with open(disk / "filler", "wb") as filler:  # everything left, to the last block
        try:
            while True:
                filler.write(b"\0" * (1 << 20))
                filler.flush()
        except OSError:
            pass
    _, stderr = process.communicate(timeout=180)
    assert process.returncode == 1, stderr[-3000:]
    line = one_error_line(stderr)
    assert line.startswith("goalladder: error: cannot write"), line
    assert "No space left on device" in line, line
    state = load_checkpoint(run_dir, quiet=True)  # the last checkpoint, whole
    assert state is not None and f"the checkpoint at step {state['step']} is kept" in line
    assert not (run_dir / "checkpoint.pt.tmp").exists()

    # The disk freed, a rerun resumes from that checkpoint.
    (disk / "filler").unlink()
    steps = state["step"] + 200
    rerun = subprocess.run([*TRAIN, "--steps", str(steps), "--run-dir", str(run_dir)],
                           capture_output=True, text=True, env=ENV, timeout=300)  # fmt: skip
    assert rerun.returncode == 0, rerun.stderr[-3000:]
    assert load_checkpoint(run_dir, quiet=True)["step"] == steps


def test_a_run_directory_too_small_for_the_frames_is_refused_before_any_compute(small_disk):
    disk = small_disk("8m")  # the debug preset's 10k frames of 32 px are 31 MB
    result = subprocess.run([*TRAIN, "--steps", "20000", "--run-dir", str(disk / "run")],
                            capture_output=True, text=True, env=ENV, timeout=120)  # fmt: skip
    assert result.returncode == 2
    assert "has no room: No space left on device" in one_error_line(result.stderr)
    assert not (disk / "run" / "checkpoint.pt").exists()
    assert not (disk / "run" / "frames.u8").exists()


def test_a_diverged_update_stops_the_run_keeping_the_last_good_checkpoint(tmp_path):
    run_dir = tmp_path / "run"
    # The 500th SAC update (step 600 of the debug preset, whose updates start at step 100)
    # turns the critic to NaN: the next log line (step 600) finds it.
    command = [sys.executable, "-m", "goalladder.faults", "nan:update:500", "--", *TRAIN[3:],
               "--steps", "1000", "--run-dir", str(run_dir)]  # fmt: skip
    result = subprocess.run(command, capture_output=True, text=True, env=ENV, timeout=300)
    assert result.returncode == 1, result.stderr[-3000:]
    line = one_error_line(result.stderr)
    assert "training diverged at step 600 (non-finite" in line, line
    assert "the checkpoint at step 400 is kept" in line
    state = load_checkpoint(run_dir, quiet=True)
    assert state["step"] == 400
    import torch

    weights = state["agent"]["critic"]
    assert all(torch.isfinite(w).all() for w in weights.values())
