"""benchmarks/learning_table.py: the table over tasks from learning.py's rows, and its copy in
a README between markers."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

SCRIPT = Path(__file__).resolve().parents[1] / "benchmarks" / "learning_table.py"


def row(seed: int, curve: list[float], first: int | None) -> dict:
    return {
        "method": "goalladder", "seed": seed, "steps": 5000 * len(curve), "learning_from": 0,
        "eval_curve": [[5000 * (i + 1), s] for i, s in enumerate(curve)],
        "first_step_after_pretraining_ge_threshold": first,
        "queries_at_first": None if first is None else first // 50,
        "wall_s_at_first": None if first is None else 100.0, "wall_time_s": 400.0,
        "config": {"seed": seed}, "commit": "0" * 40,
    }  # fmt: skip


def run(out: Path, *extra: str) -> subprocess.CompletedProcess:
    command = [sys.executable, str(SCRIPT), "--envs", "drawer-close", "--methods", "goalladder",
               "--out", str(out), *extra]  # fmt: skip
    return subprocess.run(command, capture_output=True, text=True, timeout=120)


def test_the_table_and_its_copy_in_a_readme(tmp_path):
    rows = [row(0, [0.0, 0.4, 1.0, 0.8], 15000), row(1, [0.0, 0.2, 0.0, 0.2], None)]
    rows.append(row(2, [], None))  # stopped before its first evaluation: not counted yet
    legacy = row(3, [1.0, 1.0, 1.0, 1.0], 5000)  # an old row that cannot be rerun exactly
    del legacy["config"], legacy["commit"]
    rows.append(legacy)
    (tmp_path / "learning_drawer-close.json").write_text(json.dumps(rows))
    readme = tmp_path / "README.md"
    readme.write_text("before\n<!-- learning_table -->\nold\n<!-- /learning_table -->\nafter\n")

    result = run(tmp_path, "--readme", str(readme))
    assert result.returncode == 0, result.stderr
    table = (tmp_path / "learning_table.md").read_text()
    # final: the seeds' means of their last three (0.73, 0.13); max: 1.0, 0.2; one reached 0.9.
    assert "| drawer-close | goalladder | 2 | 20,000 | 0.43 ± 0.30 | 0.60 ± 0.40 | 1/2 " in table
    assert "| 15,000 | 300 | 100 s | 400 s |" in table
    assert "Left out, as rows without their config and commit: drawer-close/goalladder: 1." in table
    assert readme.read_text() == (
        "before\n<!-- learning_table -->\n" + table + "<!-- /learning_table -->\nafter\n"
    )
    assert (tmp_path / "learning_tasks.png").stat().st_size > 0

    readme.write_text("no markers\n")
    result = run(tmp_path, "--readme", str(readme))
    assert result.returncode == 1 and "needs one <!-- learning_table --> line" in result.stderr
    assert readme.read_text() == "no markers\n"
