"""Does the reward pay for going past the top goal? The ladder's rung, without RL.

GoalLadder climbs only when the agent, chasing the top goal, reaches a frame further on,
which the judge then ranks higher. Closeness to one frame is highest at that frame, so a
frame past it (the drawer opened more than in the top goal) is paid less than the top goal
itself. ``--goalladder.target-extrapolation s`` moves the target past the top goal, away
from the rung below it: c = g + s (g - g_below).

On the frame sets of benchmarks/reward_probe.py (cached under runs/probe) and its reward
model, for targets drawn at an intermediate stage of the task (normalised progress 0.25 to
0.6 of the set's range) with a rung below drawn 0.05 to 0.25 lower, each share is scored on:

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
import json
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
import torch
from reward_probe import METAWORLD, auc, collect, judged_pairs, reward_model

from goalladder.cli import train_config_from_argv
from goalladder.config import TrainConfig
from goalladder.envs import ENV_SPECS
from goalladder.judges.simulated import SimulatedTeacher
from goalladder.method.diagnostics import rank_correlation
from goalladder.method.goal_metric import GoalMetric
from goalladder.runs import git_commit, to_jsonable

RESULTS = Path(__file__).parent / "results"
STAGE = (0.25, 0.6)  # where targets are drawn, in normalised progress
BELOW = (0.05, 0.25)  # how far below the target its rung is drawn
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
        lower = np.flatnonzero((gap >= BELOW[0]) & (gap <= BELOW[1]))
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
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--envs", nargs="+", default=METAWORLD, choices=METAWORLD)
    parser.add_argument("--shares", nargs="+", type=float, default=[0.0, 0.5, 1.0])
    parser.add_argument("--preset", default="cpu")
    parser.add_argument("--env-steps", type=int, default=50_000, help="as reward_probe.py's")
    parser.add_argument("--episodes", type=int, default=40)
    parser.add_argument("--length", type=int, default=200)
    parser.add_argument("--goals", type=int, default=30, help="targets scored per task")
    parser.add_argument("--answers", type=int, default=500, help="judged pairs per target")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--torch-threads", type=int, default=1)
    parser.add_argument("--tag", default="preset")
    args, extra = parser.parse_known_args()
    extra = [a for a in extra if a != "--"]
    torch.set_num_threads(args.torch_threads)

    path = RESULTS / "past_target_probe.json"
    print(f"{'task':<22} " + "  ".join(f"share {s:<4g} past/at  corr" for s in args.shares))
    for env_name in args.envs:
        cfg = train_config_from_argv(["--env", env_name, "--preset", args.preset, *extra])
        row: dict[str, Any] = {"shares": probe_task(cfg, args)}
        row["config"] = {
            "env": to_jsonable(cfg.env),
            "goalladder": to_jsonable(cfg.goalladder),
            "teacher": to_jsonable(cfg.judge.teacher),
            "probe": {k: v for k, v in vars(args).items() if k not in ("envs", "tag")},
            "flags": extra,
        }
        row["commit"] = git_commit()
        cells = [row["shares"][str(s)] for s in args.shares]
        line = "  ".join(f"{c['past_over_at']:>14.2f}  {c['progress_corr']:+.2f}" for c in cells)
        print(f"{env_name:<22} {line}", flush=True)
        results = json.loads(path.read_text()) if path.exists() else {}
        results.setdefault(args.tag, {})[env_name] = row
        RESULTS.mkdir(exist_ok=True)
        path.write_text(json.dumps(results, indent=1) + "\n")


if __name__ == "__main__":
    main()
