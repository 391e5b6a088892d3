"""Chaos harness: a `debug`-preset GoalLadder run killed with kill -9 at random moments (in a
checkpoint write, a metrics line, a judge answer, a relabel, an evaluation, or at a random
time) and rerun after each kill must end exactly where an uninterrupted run with the same
seed ends, having counted each query once and paid again only for requests in flight at a
kill (a provider cannot be un-asked). ``--stops N`` adds N graceful stops (SIGTERM, as Ctrl-C
or a scheduler's preemption sends): the run ends its episode, checkpoints and exits 0, and
nothing is paid again.

    python benchmarks/chaos.py --kills 20                  # inline simulated teacher
    python benchmarks/chaos.py --kills 20 --judge openai   # threaded pool, loopback server
    python benchmarks/chaos.py --kills 0 --stops 10 --judge openai

Compared: summary.json and every line of metrics.jsonl (timings aside), the final goal buffer
(frames, ratings, games), the query counters, and with ``--judge openai`` the requests the
loopback server (OpenAI wire format, pixel rule) answered for each run. The kills come from
`goalladder.faults`. Writes benchmarks/results/chaos_<judge>.json.
"""

from __future__ import annotations

import argparse
import json
import os
import random
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

from goalladder.faults import WHERE, Plan
from goalladder.judges.pixel_rule_server import PixelRuleServer
from goalladder.runs import git_commit, last_checkpoint_step, load_checkpoint, write_json_atomic

RESULTS = Path(__file__).resolve().parent / "results"
KEY_ENV = "GOALLADDER_CHAOS_KEY"
# Timings and cache hits differ between a run and its resumed twin by nature, not by error.
NOT_COMPARED = ("time/", "vlm/latency", "vlm/cached", "reward/relabel_s", "reward/relabel_frames")
# The N-th moment of each kind a killed process can reach (debug preset: a checkpoint every
# 200 steps, a log line every 100, 3 queries per 100, a relabel per 200, an evaluation per 300).
MAX_IN_FLIGHT = 4  # the threaded pool's default concurrency
REACH = {"checkpoint": 3, "log": 4, "judge": 9, "relabel": 3, "eval": 2}


def train_args(run_dir: Path, steps: int, seed: int, judge: str, server_url: str | None,
               cache: Path, method: str = "goalladder") -> list[str]:  # fmt: skip
    args = ["train", "--env", "cartpole", "--method", method, "--preset", "debug",
            "--no-progress-bar", "--steps", str(steps), "--seed", str(seed),
            "--run-dir", str(run_dir)]  # fmt: skip
    if judge == "openai":
        args += ["--judge", "openai", "--base-url", str(server_url), "--model", "pixel-rule",
                 "--judge.api-key-env", KEY_ENV, "--judge.cache-dir", str(cache)]  # fmt: skip
    return args


def run(args: list[str], plan: Plan | None = None) -> subprocess.CompletedProcess[str]:
    prefix = ["-m", "goalladder.faults", str(plan), "--"] if plan else ["-m", "goalladder.cli"]
    env = {**os.environ, KEY_ENV: "sk-chaos-not-a-real-key", "MUJOCO_GL": "egl"}
    return subprocess.run(
        [sys.executable, *prefix, *args], capture_output=True, text=True, env=env, timeout=900
    )


def random_plans(count: int, rng: random.Random) -> list[Plan]:
    """Every kind of moment in turn (in a shuffled order), then at random."""
    kinds = list(WHERE)
    rng.shuffle(kinds)
    plans = []
    for i in range(count):
        where = kinds[i] if i < len(kinds) else rng.choice(WHERE)
        at = rng.uniform(3.0, 10.0) if where == "time" else rng.randint(1, REACH[where])
        plans.append(Plan("kill", where, at))
    return plans


def random_stops(count: int, rng: random.Random) -> list[Plan]:
    """SIGTERM after a metrics line or at a random time, in turn."""
    return [
        Plan("term", "log", rng.randint(1, REACH["log"]))
        if i % 2 == 0
        else Plan("term", "time", rng.uniform(3.0, 10.0))
        for i in range(count)
    ]


def comparable(values: dict[str, Any]) -> dict[str, Any]:
    return {k: v for k, v in values.items() if not k.startswith(NOT_COMPARED)}


def outcome(run_dir: Path) -> dict[str, Any]:
    summary = json.loads((run_dir / "summary.json").read_text())
    summary.pop("wall_time_s")
    summary["reward"] = comparable(summary["reward"])
    rows = [comparable(json.loads(line)) for line in (run_dir / "metrics.jsonl").open()]
    state = load_checkpoint(run_dir)
    assert state is not None
    goals = state["reward_source"].get("goals")  # GoalLadder's; other methods have none
    return {"summary": summary, "rows": rows, "goals": goals}


def same_goals(a: dict[str, Any] | None, b: dict[str, Any] | None) -> bool:
    if a is None or b is None:
        return a is b
    keys = ("frames", "ratings", "games", "uids", "steps_found", "history_rating")
    return all(np.array_equal(a[k], b[k]) for k in keys)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--kills", type=int, default=20)
    parser.add_argument("--stops", type=int, default=0, help="graceful stops (SIGTERM) too")
    parser.add_argument("--steps", type=int, default=4000)
    parser.add_argument("--seed", type=int, default=0, help="the run's seed and the kills'")
    parser.add_argument("--judge", choices=["inline", "openai"], default="inline")
    parser.add_argument("--method", default="goalladder", help="any method that asks a judge")
    parser.add_argument("--plans", nargs="*", help="fault plans instead of random ones")
    parser.add_argument("--out", type=Path, default=None)
    args = parser.parse_args()
    suffix = "" if args.method == "goalladder" else f"_{args.method}"
    out = args.out or RESULTS / f"chaos_{args.judge}{suffix}.json"
    work = Path(tempfile.mkdtemp(prefix="chaos_"))
    server = PixelRuleServer("cartpole").start() if args.judge == "openai" else None
    url = server.url if server else None

    def requests() -> int:
        return server.requests if server else 0

    start = time.perf_counter()
    whole_args = train_args(work / "whole", args.steps, args.seed, args.judge, url, work / "c1",
                            args.method)  # fmt: skip
    whole = run(whole_args)
    assert whole.returncode == 0, whole.stderr[-3000:]
    whole_requests, whole_s = requests(), time.perf_counter() - start

    chaos_args = train_args(work / "chaos", args.steps, args.seed, args.judge, url, work / "c2",
                            args.method)  # fmt: skip
    rng = random.Random(args.seed)
    plans = [Plan.parse(p) for p in args.plans] if args.plans else random_plans(args.kills, rng)
    if not args.plans:
        for stop in random_stops(args.stops, rng):
            plans.insert(rng.randint(0, len(plans)), stop)
    kills: list[dict[str, Any]] = []
    failures: list[str] = []
    for plan in plans:
        result = run(chaos_args, plan)
        resumed_from = last_checkpoint_step(work / "chaos")
        stopped = plan.what == "term" and (resumed_from or 0) < args.steps
        if result.returncode == 0 and not stopped:
            kills.append({"plan": str(plan), "delivered": False, "resume_step": resumed_from})
            break  # the run finished before the moment came
        if result.returncode != (0 if plan.what == "term" else -9):
            failures.append(f"{plan}: exit {result.returncode}: {result.stderr[-500:]}")
            break
        kills.append({"plan": str(plan), "delivered": True, "resume_step": resumed_from})
    final = run(chaos_args)
    if final.returncode != 0:
        failures.append(f"final rerun: exit {final.returncode}: {final.stderr[-500:]}")
    chaos_requests = requests() - whole_requests
    if server:
        server.close()

    a, b = outcome(work / "whole"), outcome(work / "chaos") if not failures else None
    checks = {
        "summary_equal": b is not None and a["summary"] == b["summary"],
        "metrics_lines_equal": b is not None and a["rows"] == b["rows"],
        "goal_buffer_equal": b is not None and same_goals(a["goals"], b["goals"]),
        "queries_counted_once": b is not None
        and a["summary"]["reward"].get("vlm/queries") == b["summary"]["reward"].get("vlm/queries"),
    }
    delivered = sum(k["delivered"] for k in kills)
    stops = sum(k["delivered"] and k["plan"].startswith("term") for k in kills)
    bound = (delivered - stops) * MAX_IN_FLIGHT  # a graceful stop waits for its answers
    repaid = chaos_requests - whole_requests
    if server:
        # A kill cannot take back a request the provider is already answering: those in
        # flight at the kill (at most --judge.max-concurrency) are paid again by the rerun.
        checks["requests_repaid_within_bound"] = 0 <= repaid <= bound
    figures = {
        "judge": args.judge,
        "method": args.method,
        "steps": args.steps,
        "seed": args.seed,
        "kills_tried": len(plans),
        "kills_delivered": delivered,
        "graceful_stops_delivered": stops,
        "survived_with_nothing_lost": delivered if all(checks.values()) else 0,
        "checks": checks,
        "kills": kills,
        "failures": failures,
        "requests": {
            "uninterrupted": whole_requests,
            "killed_and_rerun": chaos_requests,
            "repaid": repaid if server else None,
            "repaid_bound": bound if server else None,
        },
        "final_eval_success": a["summary"]["final_eval_success"],
        "uninterrupted_s": round(whole_s, 1),
        "total_s": round(time.perf_counter() - start, 1),
        "commit": git_commit(),
        "command": sys.argv,
    }
    out.parent.mkdir(parents=True, exist_ok=True)
    write_json_atomic(out, figures)
    print(f"faults delivered {delivered}/{len(plans)} ({stops} graceful stops); survived "
          f"with nothing lost: {figures['survived_with_nothing_lost']}/{delivered}")  # fmt: skip
    for name, ok in checks.items():
        print(f"  {name:<26} {'yes' if ok else 'NO'}")
    if server:
        print(f"  requests: uninterrupted {whole_requests}, killed and rerun {chaos_requests} "
              f"({repaid} in flight at a kill, paid again; bound {bound})")  # fmt: skip
    for failure in failures:
        print(f"  failure: {failure}")
    print(f"  wrote {out}")
    raise SystemExit(0 if all(checks.values()) and not failures else 1)


if __name__ == "__main__":
    main()
