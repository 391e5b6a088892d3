"""benchmarks/learning.py --redraw: nothing trains, and the task's picture draws the untagged
methods beside the variant named by --tag and those named by --with (not every variant of
the task)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

SCRIPT = Path(__file__).resolve().parents[1] / "benchmarks" / "learning.py"


def row(method: str, seed: int, curve: list[float]) -> dict:
    return {
        "env": "drawer-close", "method": method, "seed": seed, "steps": 5000 * len(curve),
        "final_eval_success": curve[-1], "best_eval_success": max(curve), "wall_time_s": 10.0,
        "first_step_success_ge_threshold": None, "vlm_queries": None, "steps_per_s": 500.0,
        "eval_curve": [[5000 * (i + 1), s] for i, s in enumerate(curve)], "learning_from": 0,
    }  # fmt: skip


def redraw(cwd: Path, *extra: str) -> subprocess.CompletedProcess:
    command = [sys.executable, str(SCRIPT), "--env", "drawer-close", "--redraw",
               "--out", "results", *extra]  # fmt: skip
    return subprocess.run(command, cwd=cwd, capture_output=True, text=True, timeout=120)


def test_redraw_draws_the_tagged_variant_beside_the_methods(tmp_path: Path) -> None:
    rows = [row("oracle", 0, [0.0, 1.0]), row("goalladder", 0, [0.0, 0.2])]
    rows += [row("goalladder-x", 0, [0.4, 1.0]), row("goalladder-y", 0, [0.0, 0.0])]
    (tmp_path / "results").mkdir()
    (tmp_path / "results" / "learning_drawer-close.json").write_text(json.dumps(rows))

    tagged = redraw(tmp_path, "--methods", "goalladder", "--tag", "x")
    assert tagged.returncode == 0, tagged.stderr
    assert "learning_drawer-close.png: oracle, goalladder, goalladder-x\n" in tagged.stdout
    untagged = redraw(tmp_path)
    assert untagged.returncode == 0, untagged.stderr
    assert "learning_drawer-close.png: oracle, goalladder\n" in untagged.stdout
    also = redraw(tmp_path, "--methods", "goalladder", "--tag", "x", "--with", "goalladder-y")
    assert also.returncode == 0, also.stderr
    assert "learning_drawer-close.png: oracle, goalladder, goalladder-x, goalladder-y\n" in (
        also.stdout
    )
    # Every row stays, and nothing ran.
    kept = json.loads((tmp_path / "results" / "learning_drawer-close.json").read_text())
    assert sorted(r["method"] for r in kept) == sorted(r["method"] for r in rows)
    assert not (tmp_path / "runs").exists()
    assert (tmp_path / "results" / "learning_drawer-close_runs.png").stat().st_size > 0
