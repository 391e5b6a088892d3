"""benchmarks/learning.py stopped by a signal: the run cut short writes no row (its earlier
row stays as it was, and so do the task's pictures), the finished part is kept for the rerun,
and the exit names the run."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

SCRIPT = Path(__file__).resolve().parents[1] / "benchmarks" / "learning.py"
ENV = {**os.environ, "OMP_NUM_THREADS": "1"}
COMMAND = [sys.executable, str(SCRIPT), "--env", "cartpole", "--methods", "oracle",
           "--preset", "debug", "--out", "results"]  # fmt: skip


def test_a_stopped_run_keeps_its_earlier_row(tmp_path: Path) -> None:
    short = subprocess.run([*COMMAND, "--steps", "400"], cwd=tmp_path, capture_output=True,
                           text=True, timeout=300, env=ENV)  # fmt: skip
    assert short.returncode == 0, short.stderr[-2000:]
    table = tmp_path / "results" / "learning_cartpole.json"
    before = table.read_text()
    pictures = sorted((tmp_path / "results").glob("learning_cartpole*.png"))
    assert len(pictures) == 2  # the task's methods together, and every run apart
    drawn = [p.read_bytes() for p in pictures]
    assert [r["steps"] for r in json.loads(before)] == [400]

    # The same run asked for far more steps resumes it; stopped part-way, it must not
    # replace the 400-step row with the steps it had reached.
    process = subprocess.Popen(
        [*COMMAND, "--steps", "1000000", "--", "--log-every", "50"],
        cwd=tmp_path, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, env=ENV,
    )  # fmt: skip
    log = tmp_path / "runs" / "bench" / "cartpole" / "oracle" / "seed0" / "metrics.jsonl"
    logged, deadline = len(log.read_text().splitlines()), time.time() + 120
    while time.time() < deadline and len(log.read_text().splitlines()) < logged + 3:
        time.sleep(0.1)
    assert len(log.read_text().splitlines()) >= logged + 3, "the resumed run never logged"
    process.send_signal(signal.SIGTERM)
    out, _ = process.communicate(timeout=60)

    assert process.returncode == 1, out[-2000:]
    assert out.strip().splitlines()[-1] == (
        "stopped before their steps, no rows: cartpole/oracle/seed0 (rerun to resume)"
    )
    assert table.read_text() == before
    assert [p.read_bytes() for p in pictures] == drawn  # drawn from the rows, as they were
    summary = json.loads((log.parent / "summary.json").read_text())
    assert 400 < summary["steps"] < 1_000_000  # what it reached is kept for the rerun
