"""Judge faults mid-run: a `debug`-preset GoalLadder run against a loopback server in the
OpenAI wire format that fails a share of its requests the ways providers fail (429 storms with
retry-after, 500, 503, timeouts, slow answers, truncated and garbage bodies, dropped
connections; `goalladder.judges.pixel_rule_server --fault-rate`).

    python benchmarks/judge_faults.py --steps 4000 --fault-rate 0.3

Checks: the run finishes; a comparison whose retries all failed counts as no decision; the
query budget is never exceeded; the query log and the counters agree line by line; and how
long the loop waited on the judge in all. Writes benchmarks/results/judge_faults.json.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from collections import Counter
from pathlib import Path
from typing import Any

from goalladder.judges.pixel_rule_server import FAULTS, PixelRuleServer
from goalladder.runs import git_commit, write_json_atomic

RESULTS = Path(__file__).resolve().parent / "results"


def log_agrees(run_dir: Path, reward: dict[str, float]) -> dict[str, bool]:
    """The query log, line by line, against the run's counters."""
    lines = [json.loads(line) for line in (run_dir / "vlm_queries.jsonl").open()]
    verdicts = Counter(line["verdict"] for line in lines)
    budget = sum(line["error"] == "budget exhausted" for line in lines)
    errors = sum(line["error"] not in (None, "budget exhausted") for line in lines)
    # Sent to the provider: everything but cache hits and what the budget held back (a
    # comparison that failed after its retries was sent, and counts against the budget).
    sent = sum(not line["cached"] and line["error"] != "budget exhausted" for line in lines)
    return {
        "answers": len(lines) == reward["vlm/answers"],
        "first": verdicts["FIRST"] == reward["vlm/first"],
        "second": verdicts["SECOND"] == reward["vlm/second"],
        "no_decision": verdicts["NO_DECISION"] == reward["vlm/no_decision"],
        "budget_skipped": budget == reward["vlm/budget_skipped"],
        "errors": errors == reward["vlm/errors"],
        "queries": sent == reward["vlm/queries"],
    }


def run_with_faults(steps: int, fault_rate: float, max_queries: int, seed: int,
                    work: Path) -> dict[str, Any]:  # fmt: skip
    server = PixelRuleServer("cartpole", seed=seed, fault_rate=fault_rate).start()
    run_dir = work / "run"
    command = [sys.executable, "-m", "goalladder.cli", "train", "--env", "cartpole",
               "--preset", "debug", "--no-progress-bar", "--steps", str(steps),
               "--seed", str(seed), "--run-dir", str(run_dir), "--judge", "openai",
               "--base-url", server.url, "--model", "pixel-rule",
               "--judge.cache-dir", str(work / "cache"), "--judge.timeout-s", "2",
               "--judge.max-retries", "2", "--judge.retry-base-delay-s", "0.2",
               "--judge.retry-max-delay-s", "1",
               "--judge.max-queries", str(max_queries)]  # fmt: skip
    start = time.perf_counter()
    env = {**os.environ, "MUJOCO_GL": "egl"}
    result = subprocess.run(command, capture_output=True, text=True, env=env, timeout=1800)
    wall_s = time.perf_counter() - start
    server.close()
    out: dict[str, Any] = {
        "exit": result.returncode,
        "stderr_tail": result.stderr[-1500:] if result.returncode else "",
        "faults_injected": dict(server.faults_injected),
        "answers_judged_by_server": server.requests,
        "wall_s": round(wall_s, 1),
    }
    if result.returncode != 0:
        return out
    summary = json.loads((run_dir / "summary.json").read_text())
    reward = summary["reward"]
    rows = [json.loads(line) for line in (run_dir / "metrics.jsonl").open()]
    log_every = json.loads((run_dir / "config.json").read_text())["log_every"]
    judge_wait_s = sum(row.get("time/judge_ms", 0.0) for row in rows) * log_every / 1000
    out.update(
        {
            "steps": summary["steps"],
            "counters": {k: reward[k] for k in sorted(reward) if k.startswith("vlm/")},
            "budget_kept": reward["vlm/queries"] <= max_queries,
            "log_agrees": log_agrees(run_dir, reward),
            "judge_wait_s": round(judge_wait_s, 1),
            "final_eval_success": summary["final_eval_success"],
        }
    )
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--steps", type=int, default=4000)
    parser.add_argument("--fault-rate", type=float, default=0.3)
    parser.add_argument("--max-queries", type=int, default=150)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", type=Path, default=RESULTS / "judge_faults.json")
    args = parser.parse_args()
    work = Path(tempfile.mkdtemp(prefix="judge_faults_"))
    figures = run_with_faults(args.steps, args.fault_rate, args.max_queries, args.seed, work)
    figures.update({"fault_rate": args.fault_rate, "max_queries": args.max_queries,
                    "commit": git_commit(), "command": sys.argv})  # fmt: skip
    args.out.parent.mkdir(parents=True, exist_ok=True)
    write_json_atomic(args.out, figures)
    injected = figures["faults_injected"]
    print(f"faults injected: {sum(injected.values())} "
          f"({', '.join(f'{k} {injected.get(k, 0)}' for k in FAULTS)})")  # fmt: skip
    ok = figures["exit"] == 0
    print(f"run finished: {'yes' if ok else 'NO'} (exit {figures['exit']}, {figures['wall_s']} s)")
    if ok:
        c = figures["counters"]
        print(f"  answers {c['vlm/answers']:.0f}: {c['vlm/first']:.0f} first, "
              f"{c['vlm/second']:.0f} second, {c['vlm/no_decision']:.0f} no decision "
              f"({c['vlm/errors']:.0f} failed after retries, "
              f"{c['vlm/budget_skipped']:.0f} past the budget)")  # fmt: skip
        print(f"  queries paid {c['vlm/queries']:.0f} <= budget {args.max_queries}: "
              f"{'yes' if figures['budget_kept'] else 'NO'}")  # fmt: skip
        agree = figures["log_agrees"]
        print(f"  query log agrees with the counters: {'yes' if all(agree.values()) else agree}")
        print(f"  time the loop waited on the judge: {figures['judge_wait_s']} s")
        ok = ok and figures["budget_kept"] and all(agree.values())
    else:
        print(figures["stderr_tail"])
    print(f"  wrote {args.out}")
    raise SystemExit(0 if ok else 1)


if __name__ == "__main__":
    main()
