"""The chaos harness as a user runs it (benchmarks/chaos.py): a debug-preset GoalLadder run
killed with kill -9 in a checkpoint write, a metrics line, a judge answer, a relabel, an
evaluation and at a random time, rerun after each kill, ends exactly where the uninterrupted
run ends: same summary, same metrics lines, same goal buffer, each query counted once, none
paid again but those in flight at a kill (inline simulated teacher, and a threaded pool
against a loopback OpenAI-format server). A graceful stop (SIGTERM) among them ends at an
episode's end and resumes exactly too.
"""

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

SCRIPT = Path(__file__).resolve().parents[1] / "benchmarks" / "chaos.py"


@pytest.mark.parametrize(
    ("judge", "plans"),
    [
        # The timed kill comes first, before the first checkpoint on any machine, so the others
        # fall at the same steps everywhere (a late one can find a fast run already finished).
        ("inline", ["kill:time:3", "kill:checkpoint:2", "term:log:2", "kill:log:3",
                    "kill:judge:4", "kill:relabel:1", "kill:eval:1"]),
        ("openai", ["kill:judge:5", "term:log:2", "kill:checkpoint:1", "kill:log:2"]),
    ],
)  # fmt: skip
def test_kills_and_reruns_end_where_the_uninterrupted_run_ends(judge, plans, tmp_path):
    out = tmp_path / "chaos.json"
    command = [sys.executable, str(SCRIPT), "--steps", "1000", "--judge", judge, "--seed", "1",
               "--out", str(out), "--plans", *plans]  # fmt: skip
    env = {**os.environ, "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl")}
    result = subprocess.run(command, capture_output=True, text=True, timeout=600, env=env)
    figures = json.loads(out.read_text())
    assert result.returncode == 0, result.stdout + result.stderr[-3000:]
    assert figures["kills_delivered"] == len(plans) and not figures["failures"]
    assert all(figures["checks"].values()), figures["checks"]
    assert figures["survived_with_nothing_lost"] == len(plans)
    assert figures["graceful_stops_delivered"] == sum(p.startswith("term") for p in plans)
    if judge == "openai":  # only requests in flight at a kill are paid again
        requests = figures["requests"]
        assert requests["uninterrupted"] > 0 and 0 <= requests["repaid"] <= 4 * len(plans)


def test_a_first_signal_stops_at_the_episode_end_and_a_second_at_once() -> None:
    import signal
    import time

    from goalladder.stopping import StopRequest

    before = signal.getsignal(signal.SIGTERM)  # the default, or what an earlier test left
    stop = StopRequest(same_request_s=0.3)
    stop.install()
    try:
        os.kill(os.getpid(), signal.SIGTERM)
        assert stop.at_episode_end and not stop.now
        os.kill(os.getpid(), signal.SIGINT)  # a copy of the first (a sweep passing it on)
        assert not stop.now
        time.sleep(0.35)
        os.kill(os.getpid(), signal.SIGINT)
        assert stop.now
    finally:
        stop.restore()
    assert signal.getsignal(signal.SIGTERM) is before
