"""Does the reward pay for going past the top goal? The ladder's rung, without RL.

GoalLadder climbs only when the agent, chasing the top goal, reaches a frame further on,
which the judge then ranks higher. Closeness to one frame is highest at that frame, so a
frame past it (the drawer opened more than in the top goal) is paid less than the top goal
itself. ``--goalladder.target-extrapolation s`` moves the target past the top goal, away
from the rung below it: c = g + s (g - g_below).

On the frame sets of benchmarks/reward_probe.py (cached under runs/probe) and its reward
model, for targets drawn at an intermediate stage of the task (normalised progress 0.25 to
0.6 of the set's range) with a rung below drawn 0.05 to 0.25 lower (`--rung-gap`), each share
is scored on:

- ``past_over_at``: among frames whose hand is within 5 cm of the target's hand, the chance
  that a frame past the target (progress > 0.05 above it) is nearer the target than a frame
  at its stage (within 0.05): 0.5 pays nothing for going on; plain closeness reads < 0.5;
- ``progress_corr``: the probe's (a), Spearman's correlation of closeness with progress over
  the whole set, to see that the push does not cost the reward's order elsewhere.

With ``--goalladder.metric-from-answers`` the weights are learned per target from the same
judged pairs for every share. Rows merge into benchmarks/results/past_target_probe.json
under the tag, with the resolved config and the commit:

    python benchmarks/past_target_probe.py --shares 0 0.5 1   # the cpu preset's reward
"""

from __future__ import annotations

import argparse
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
import torch
from reward_probe import (
    auc,
    collect,
    judged_pairs,
    merge_row,
    parse_probe_args,
    probe_parser,
    provenance,
    reward_model,
    task_config,
)

from goalladder.config import TrainConfig
from goalladder.envs import ENV_SPECS
from goalladder.judges.simulated import SimulatedTeacher
from goalladder.method.diagnostics import rank_correlation
from goalladder.method.goal_metric import GoalMetric

RESULTS = Path(__file__).parent / "results"
STAGE = (0.25, 0.6)  # where targets are drawn, in normalised progress
RUNG_GAP = (0.05, 0.25)  # how far below the target its rung is drawn, by default
BAND = 0.05  # "at the target's stage" and "past it", in normalised progress


def probe_task(cfg: TrainConfig, args: argparse.Namespace) -> dict[str, Any]:
    torch.manual_seed(args.seed)
    data = collect(cfg, args.episodes, args.length, args.seed)
    progress = data["progress"]
    stage = (progress - progress.min()) / (progress.max() - progress.min())
    source = reward_model(cfg, data, args.env_steps, args.seed)
    with torch.inference_mode():
        features = source.features(data["frames"])
    rng = np.random.default_rng(args.seed + 3)
    teacher = None
    if cfg.goalladder.metric_from_answers:
        scale = cfg.judge.teacher.progress_scale or ENV_SPECS[cfg.env.name].progress_scale
        teacher = SimulatedTeacher(replace(cfg.judge.teacher, progress_scale=scale), args.seed)
    candidates = np.flatnonzero((stage >= STAGE[0]) & (stage <= STAGE[1]))
    scores: dict[float, list[tuple[float, float]]] = {share: [] for share in args.shares}
    for target in rng.choice(candidates, min(args.goals, len(candidates)), replace=False):
        gap = stage[target] - stage
        lower = np.flatnonzero((gap >= args.rung_gap[0]) & (gap <= args.rung_gap[1]) & (gap > 0))
        near = np.linalg.norm(data["hand"] - data["hand"][target], axis=1) < 0.05
        past = np.flatnonzero(near & (stage > stage[target] + BAND))
        level = np.flatnonzero(near & (np.abs(stage - stage[target]) <= BAND))
        if len(lower) == 0 or len(past) == 0 or len(level) == 0:
            continue  # nothing to compare at this target
        below = rng.choice(lower)
        pairs = None if teacher is None else judged_pairs(teacher, data, args.answers, target, rng)
        for share in args.shares:
            metric = GoalMetric(1)
            metric.fit(features[[target]], None)
            if share > 0:
                metric.push_past(features[below], share)
            if pairs is not None:
                metric.weigh_by_answers(features[pairs[0]], features[pairs[1]])
            closeness = -metric.distances(features).numpy()
            scores[share].append(
                (
                    auc(closeness[past], closeness[level], rng),
                    rank_correlation(torch.from_numpy(closeness), torch.from_numpy(progress)),
                )
            )
    return {
        str(share): {
            "past_over_at": float(np.nanmean([s[0] for s in rows])),
            "progress_corr": float(np.nanmean([s[1] for s in rows])),
            "targets": len(rows),
        }
        for share, rows in scores.items()
    }


def main() -> None:
    parser = probe_parser(__doc__.split("\n\n")[0], goals=30)
    parser.add_argument("--shares", nargs="+", type=float, default=[0.0, 0.5, 1.0])
    parser.add_argument(
        "--rung-gap",
        nargs=2,
        type=float,
        default=list(RUNG_GAP),
        metavar=("LO", "HI"),
        help="how far below the target (normalised progress) its rung is drawn; "
        "near 0 is a top goal that barely bettered the rung below",
    )
    args, extra = parse_probe_args(parser)
    print(f"{'task':<22} " + "  ".join(f"share {s:<4g} past/at  corr" for s in args.shares))
    for env_name in args.envs:
        cfg = task_config(env_name, args, extra)
        row: dict[str, Any] = {"shares": probe_task(cfg, args), **provenance(cfg, args, extra)}
        cells = [row["shares"][str(s)] for s in args.shares]
        line = "  ".join(f"{c['past_over_at']:>14.2f}  {c['progress_corr']:+.2f}" for c in cells)
        print(f"{env_name:<22} {line}", flush=True)
        merge_row(RESULTS / "past_target_probe.json", args.tag, env_name, row)


if __name__ == "__main__":
    main()
