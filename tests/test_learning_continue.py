"""benchmarks/learning.py --continue-from: a finished variant goes on to more steps under a
tag of its own, from a copy of its run; the source run and its row stay as they were, and a
source that is not there is a usage error before anything trains."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

SCRIPT = Path(__file__).resolve().parents[1] / "benchmarks" / "learning.py"
ENV = {**os.environ, "OMP_NUM_THREADS": "1"}


def learning(cwd: Path, *extra: str) -> subprocess.CompletedProcess:
    command = [sys.executable, str(SCRIPT), "--env", "cartpole", "--methods", "oracle",
               "--preset", "debug", "--out", "results", *extra]  # fmt: skip
    return subprocess.run(command, cwd=cwd, capture_output=True, text=True, timeout=300, env=ENV)


def metrics(run_dir: Path) -> list[dict]:
    return [json.loads(line) for line in (run_dir / "metrics.jsonl").read_text().splitlines()]


def test_a_finished_variant_continues_under_a_new_tag(tmp_path: Path) -> None:
    short = learning(tmp_path, "--tag", "short", "--steps", "400")
    assert short.returncode == 0, short.stderr[-2000:]
    runs = tmp_path / "runs" / "bench" / "cartpole"
    source = runs / "oracle-short" / "seed0"
    before = metrics(source)

    longer = learning(tmp_path, "--tag", "longer", "--steps", "800", "--continue-from", "short")
    assert longer.returncode == 0, longer.stderr[-2000:]
    continued = runs / "oracle-longer" / "seed0"
    assert json.loads((continued / "summary.json").read_text())["steps"] == 800
    # It resumed the copy: the source's log is its beginning, and the source is untouched.
    after = metrics(continued)
    assert after[: len(before)] == before and after[-1]["step"] == 800
    assert metrics(source) == before
    assert json.loads((source / "summary.json").read_text())["steps"] == 400
    assert not (runs / "oracle-longer" / "seed0.copying").exists()

    rows = {r["method"]: r for r in json.loads((tmp_path / "results" / "learning_cartpole.json")
                                               .read_text())}  # fmt: skip
    assert rows["oracle-short"]["steps"] == 400 and rows["oracle-short"]["continued_from"] is None
    assert rows["oracle-longer"]["continued_from"] == {"run_dir": str(source.relative_to(
        tmp_path)), "steps": 400}  # fmt: skip
    assert rows["oracle-longer"]["eval_curve"][-1][0] == 800

    # A run already begun is resumed, not copied over again.
    rerun = learning(tmp_path, "--tag", "longer", "--steps", "800", "--continue-from", "short")
    assert rerun.returncode == 0, rerun.stderr[-2000:]
    assert metrics(continued) == after


def test_a_missing_source_or_its_own_tag_is_a_usage_error(tmp_path: Path) -> None:
    missing = learning(tmp_path, "--tag", "b", "--steps", "800", "--continue-from", "nothing")
    assert missing.returncode == 2
    assert "--continue-from 'nothing': no run to copy at" in missing.stderr.splitlines()[-1]
    same = learning(tmp_path, "--tag", "b", "--continue-from", "b")
    assert same.returncode == 2
    assert same.stderr.splitlines()[-1].endswith("--continue-from names the runs' own tag")
    assert not (tmp_path / "runs").exists()
