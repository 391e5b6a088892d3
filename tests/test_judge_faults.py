"""Judge faults mid-run, as benchmarks/judge_faults.py measures them: a debug-preset run
against a loopback OpenAI-format server failing 30% of its requests (429 storms, 5xx,
timeouts, slow, truncated and garbage bodies, dropped connections) finishes, keeps its
query budget, and its query log agrees with its counters."""

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from goalladder.judges.pixel_rule_server import PixelRuleServer

SCRIPT = Path(__file__).resolve().parents[1] / "benchmarks" / "judge_faults.py"


def test_a_run_survives_a_misbehaving_provider(tmp_path):
    out = tmp_path / "faults.json"
    command = [sys.executable, str(SCRIPT), "--steps", "1200", "--fault-rate", "0.3",
               "--max-queries", "50", "--out", str(out)]  # fmt: skip
    env = {**os.environ, "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl")}
    result = subprocess.run(command, capture_output=True, text=True, timeout=600, env=env)
    figures = json.loads(out.read_text())
    assert result.returncode == 0, result.stdout + result.stderr[-3000:]
    assert figures["steps"] == 1200 and sum(figures["faults_injected"].values()) >= 10
    assert figures["budget_kept"] and all(figures["log_agrees"].values())
    assert figures["counters"]["vlm/queries"] == 50  # the budget was reached, not passed


def test_the_pixel_rule_server_binds_loopback_only():
    with pytest.raises(ValueError, match="loopback only"):
        PixelRuleServer("cartpole", host="0.0.0.0")
    result = subprocess.run(
        [sys.executable, "-m", "goalladder.judges.pixel_rule_server", "--host", "0.0.0.0"],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert result.returncode == 2 and "loopback only" in result.stderr


def test_every_test_server_binds_loopback():
    """Servers the tests start listen on 127.0.0.1 only (a source audit: a new server with
    another address fails here)."""
    import re

    tests = Path(__file__).resolve().parent
    source = Path(__file__).resolve().parents[1] / "src"
    binds = []
    for path in [*tests.glob("*.py"), *source.rglob("*.py")]:
        for match in re.finditer(r"HTTPServer\(\s*\(([^,]+),", path.read_text()):
            binds.append((path.name, match.group(1).strip()))
    assert binds, "no server found: the audit's pattern is out of date"
    for name, host in binds:
        assert host in ('"127.0.0.1"', "host"), (name, host)  # host: checked loopback
