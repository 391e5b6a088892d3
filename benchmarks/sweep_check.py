"""The sweep as a user runs it: the smoke grid (2 tasks x 2 methods x 2 seeds, `debug`
preset) on a backend, a kill -9 of the sweep mid-way, a rerun, then `goalladder report`.

    python benchmarks/sweep_check.py --backend local --workers 2
    python benchmarks/sweep_check.py --backend ray

Prints how many runs were done at the kill, whether the rerun redid any of them (their
summary.json untouched), whether every run finished, the wall times, and the files the
report wrote. Results go to benchmarks/results/sweep_check_<backend>.json.
"""

from __future__ import annotations

import argparse
import json
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from goalladder.experiment import load_experiment, run_status
from goalladder.runs import git_commit

ROOT = Path(__file__).resolve().parents[1]
CLI = [sys.executable, "-m", "goalladder.cli"]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--backend", choices=["local", "ray"], default="local")
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--kill-after", type=int, default=3, help="runs done before the kill")
    args = parser.parse_args()

    work = Path(tempfile.mkdtemp(prefix="sweep_check_"))
    grid = work / "smoke.toml"
    text = (ROOT / "experiments" / "smoke.toml").read_text()
    grid.write_text(text.replace('runs_root = "runs/sweeps/smoke"', f'runs_root = "{work}/runs"'))
    runs = load_experiment(grid).runs()
    command = [*CLI, "sweep", str(grid), "--backend", args.backend, "--no-progress-bar"]
    command += ["--workers", str(args.workers)]

    start = time.perf_counter()
    sweep = subprocess.Popen(command, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    while sum(run_status(r) == "done" for r in runs) < args.kill_after and sweep.poll() is None:
        time.sleep(0.5)
    sweep.send_signal(signal.SIGKILL)
    sweep.wait()
    killed_at = time.perf_counter() - start
    time.sleep(2)  # a trainer outliving its sweep would still write now
    done = {r.label: (r.run_dir / "summary.json").stat().st_mtime_ns for r in runs
            if run_status(r) == "done"}  # fmt: skip
    states = {r.label: run_status(r) for r in runs}

    start = time.perf_counter()
    rerun = subprocess.run(command, capture_output=True, text=True)
    rerun_s = time.perf_counter() - start
    by_label = {r.label: r for r in runs}
    redone = [
        label
        for label, mtime in done.items()
        if (by_label[label].run_dir / "summary.json").stat().st_mtime_ns != mtime
    ]
    finished = sum(run_status(r) == "done" for r in runs)

    report = work / "report"
    made = subprocess.run([*CLI, "report", str(work / "runs"), "--out", str(report)],
                          capture_output=True, text=True)  # fmt: skip
    files = sorted(str(p.relative_to(report)) for p in report.rglob("*") if p.is_file())
    result = {
        "backend": args.backend,
        "commit": git_commit(),
        "experiment": text,
        "workers": args.workers,
        "runs": len(runs),
        "done_at_kill": len(done),
        "states_at_kill": states,
        "killed_after_s": round(killed_at, 1),
        "rerun_exit": rerun.returncode,
        "rerun_said": rerun.stdout.strip().splitlines()[-1:] or rerun.stderr[-300:],
        "rerun_s": round(rerun_s, 1),
        "redone": redone,
        "finished": finished,
        "report_exit": made.returncode,
        "report_files": files,
        "work_dir": str(work),
    }
    print(json.dumps(result, indent=1))
    out = ROOT / "benchmarks" / "results" / f"sweep_check_{args.backend}.json"
    out.write_text(json.dumps(result, indent=1) + "\n")


if __name__ == "__main__":
    main()
