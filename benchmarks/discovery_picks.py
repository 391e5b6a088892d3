"""Does discovery ask about the frames where the agent got nearest the task's goal?

Discovery compares M frames of the latest episode with the top goal (method/discovery_picks.py:
``uniform``, the paper's draw, or ``diverse``). A frame it never asks about can never become a
candidate goal, however good. This reads finished runs' replays (checkpoint and frames.u8) and
replays each rule on every stored episode after the first two: among the episodes that moved
the task's object toward its goal (by more than 1% of the task's progress scale; and, apart,
by more than 25%), how often the rule asks about a frame past half the episode's gain.
Uniform is the mean over 20 draws. Ground truth (progress) is read here for analysis only.

    python benchmarks/discovery_picks.py runs/bench/window-open/goalladder-pixels-k5-g5/seed0 ...
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any, get_args

import numpy as np
import torch

from goalladder.api import load_run
from goalladder.envs import ENV_SPECS
from goalladder.errors import ConfigError
from goalladder.method.discovery_picks import DiscoveryPicks, pick_frames
from goalladder.rl.replay import whole_episodes
from goalladder.runs import git_commit, write_json_atomic

RESULTS = Path(__file__).resolve().parent / "results" / "discovery_picks.json"
DRAWS = 20  # uniform draws per episode
GAINS = {"moved": 0.01, "moved far": 0.25}  # shares of the task's progress scale


def run_figures(run_dir: Path, queries: int) -> dict[str, Any]:
    try:
        cfg, state = load_run(run_dir, progress="distance")  # shaped progress pays the reach
    except ConfigError as error:
        sys.exit(str(error))
    replay, side = state["replay"], cfg.env.frame_size
    frames = np.memmap(run_dir / "frames.u8", dtype=np.uint8, mode="r").reshape(-1, side, side, 3)
    progress = np.asarray(replay["progress"], dtype=np.float64)
    scale = ENV_SPECS[cfg.env.name].progress_scale
    counts = {kind: 0 for kind in GAINS}
    hits = {(rule, kind): 0.0 for rule in get_args(DiscoveryPicks) for kind in GAINS}
    for rows in whole_episodes(replay)[2:]:
        p = progress[rows]
        gain = p.max() - p[0]
        kinds = [kind for kind, share in GAINS.items() if gain > share * scale]
        if not kinds:
            continue
        episode = np.asarray(frames[rows])
        rng = np.random.default_rng(int(rows[0]))
        for rule in get_args(DiscoveryPicks):
            draws = DRAWS if rule == "uniform" else 1  # diverse is the same every time
            asked = np.mean(
                [
                    p[pick_frames(rule, episode, queries, rng)].max() >= p[0] + gain / 2
                    for _ in range(draws)
                ]
            )
            for kind in kinds:
                hits[rule, kind] += float(asked)
        for kind in kinds:
            counts[kind] += 1
    row: dict[str, Any] = {"run": str(run_dir), "task": cfg.env.name, "step": int(state["step"])}
    for kind in GAINS:
        row[f"episodes {kind}"] = counts[kind]
        for rule in get_args(DiscoveryPicks):
            row[f"{rule}: {kind}"] = (
                hits[rule, kind] / counts[kind] if counts[kind] else float("nan")
            )
    return row


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("runs", nargs="+", type=Path)
    parser.add_argument("--queries", type=int, default=5, help="M, frames asked per episode")
    parser.add_argument("--out", type=Path, default=RESULTS)
    args = parser.parse_args()
    torch.set_num_threads(1)
    rows = [run_figures(run_dir, args.queries) for run_dir in args.runs]
    rules = get_args(DiscoveryPicks)
    lines = [
        "| run | steps | episodes moving the object (> 1% / > 25%) | "
        + " | ".join(f"`{r}` asks past half its gain" for r in rules)
        + " |",
        "|" + "---|" * (3 + len(rules)),
    ]
    for r in rows:
        cells = [f"{r[f'{rule}: moved']:.0%} / {r[f'{rule}: moved far']:.0%}" for rule in rules]
        lines.append(
            f"| `{r['run']}` | {r['step']:,} | {r['episodes moved']} / {r['episodes moved far']} | "
            + " | ".join(cells)
            + " |"
        )
    print("\n".join(lines))
    write_json_atomic(args.out, {"commit": git_commit(), "command": sys.argv, "rows": rows})
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
