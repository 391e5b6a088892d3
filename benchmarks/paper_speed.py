"""Speed of the paper preset: run for a few minutes, print steps/s and the time of 1M steps.

    python benchmarks/paper_speed.py --env drawer-open --seconds 240            # on a GPU
    python benchmarks/paper_speed.py --env drawer-open --seconds 60 --device cpu  # to try it

Runs ``goalladder train --preset paper`` (256 px frames, PEBBLE's networks, a VAE step of
batch 128 per env step, relabels every 5000 steps) in a subprocess, stops it with SIGTERM
after ``--seconds`` (the run checkpoints and exits cleanly), and reads its metrics: the
median env steps/s once learning has started, the per-phase time breakdown, and the
projected wall time of 1M steps. The paper reports ~45 h per run on a V100.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--env", default="drawer-open")
    parser.add_argument("--seconds", type=float, default=240)
    parser.add_argument("--device", default="auto")
    parser.add_argument("--out", type=Path, default=Path("benchmarks/results"))
    args, extra = parser.parse_known_args()
    extra = [a for a in extra if a != "--"]
    with tempfile.TemporaryDirectory() as tmp:
        command = [
            sys.executable,
            "-m",
            "goalladder.cli",
            "train",
            "--env",
            args.env,
            "--preset",
            "paper",
            "--steps",
            "1000000",
            "--run-dir",
            tmp,
            "--no-progress-bar",
            "--log-every",
            "250",
            "--eval-every",
            "1000000",
            "--checkpoint-every",
            "1000000",
            "--device",
            args.device,
            "--seed-steps",
            "1000",
            "--pretrain-steps",
            "0",
            *extra,
        ]
        env = {**os.environ, "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl")}
        process = subprocess.Popen(command, env=env)
        start = time.time()
        while process.poll() is None and time.time() - start < args.seconds:
            time.sleep(1)
        if process.poll() is None:
            process.send_signal(signal.SIGTERM)
            process.wait(timeout=600)
        if process.returncode not in (0, -signal.SIGTERM):
            raise SystemExit(f"the training run failed (exit {process.returncode})")
        lines = (Path(tmp) / "metrics.jsonl").read_text().splitlines()
        rows = [json.loads(line) for line in lines if line.strip()]
        meta = json.loads((Path(tmp) / "meta.json").read_text())
    learning = [r for r in rows if r["step"] > 1500]
    if not learning:
        raise SystemExit(f"too few steps in {args.seconds}s to measure: {rows[-1:]}")
    steps_per_s = statistics.median(r["time/steps_per_s"] for r in learning)
    keys = sorted({k for r in learning for k in r if k.startswith("time/") and k.endswith("_ms")})
    breakdown = {k[5:-3]: statistics.mean(r.get(k, 0.0) for r in learning) for k in keys}
    result = {
        "env": args.env,
        "device": meta.get("cuda") or "cpu",
        "steps_measured": rows[-1]["step"],
        "steps_per_s": steps_per_s,
        "hours_per_1M_steps": 1e6 / steps_per_s / 3600,
        "breakdown_ms": breakdown,
    }
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / f"paper_speed_{args.env}.json").write_text(json.dumps(result, indent=2) + "\n")
    print(json.dumps(result, indent=2))
    print(
        f"{args.env} paper preset on {result['device']}: {steps_per_s:.1f} steps/s, "
        f"1M steps in {result['hours_per_1M_steps']:.1f} h"
    )


if __name__ == "__main__":
    main()
