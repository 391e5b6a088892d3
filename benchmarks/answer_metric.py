"""What do the judge's own answers say about the reward's metric? Read back from finished runs.

A run with ``--goalladder.metric-from-answers`` keeps, in its checkpoint, the frames of the
judge's decided comparisons, winner and loser. Those not involving the target (at distance 0
under any weights, they say nothing) are split in half at random; feature weights are fitted
on one half (method/answer_metric.py) at each ``--priors`` value, for three feature sets: the
run's reward encoder (the VAE latent), and the frames' pixels averaged over 8x8 and 16x16
cells. For each, with equal weights and with the learned ones:

- ``held_out``: the share of the other half's comparisons whose winner is nearer the target
  (how much of the judge's answers the metric explains);
- ``progress_corr``: Spearman's correlation of closeness to the target with the task's true
  progress over 6,000 stored frames (ground truth read for analysis only).

    python benchmarks/answer_metric.py runs/bench/window-open/goalladder-rank-answers/seed2

Writes a table and rows (with each run's config and the commit) to ``--out``.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import torch

from goalladder.api import load_run
from goalladder.errors import ConfigError
from goalladder.method.answer_metric import fit_answer_weights, without_target
from goalladder.method.diagnostics import rank_correlation
from goalladder.method.goal_metric import GoalMetric, PixelFeatures
from goalladder.method.vae import ConvVAE, encode_mean
from goalladder.runs import git_commit, to_jsonable, write_json_atomic

RESULTS = Path(__file__).resolve().parent / "results" / "answer_metric"
Features = Callable[[np.ndarray], torch.Tensor]


def answer_figures(
    winners: np.ndarray,
    losers: np.ndarray,
    target: np.ndarray,
    seen: np.ndarray,
    progress: np.ndarray,
    features: Features,
    priors: list[float],
    seed: int = 0,
) -> list[dict[str, Any]]:
    """Rows (one for equal weights, one per prior) of held-out agreement and progress
    correlation for one feature set (see the module)."""
    winners, losers = without_target(winners, losers, target)
    order = np.random.default_rng(seed).permutation(len(winners))
    fit, held = order[: len(order) // 2], order[len(order) // 2 :]
    fw, fl, center = features(winners), features(losers), features(target[None])[0]
    fs, truth = features(seen), torch.from_numpy(np.asarray(progress, dtype=np.float64))
    rows = []
    for prior in [None, *priors]:
        metric = GoalMetric(1)
        metric.fit(center[None], None)
        if prior is not None:
            metric.weights = fit_answer_weights(fw[fit], fl[fit], center, prior=prior)
        weights = torch.ones_like(center) if metric.weights is None else metric.weights
        nearer = metric.distances(fl[held]) > metric.distances(fw[held])
        closeness = -metric.distances(fs).double()
        rows.append(
            {
                "weights": "equal" if prior is None else f"prior {prior:g}",
                "pairs": len(winners),
                "held_out": float(nearer.float().mean()),
                "progress_corr": rank_correlation(closeness, truth),
                "weight_max": float(weights.max()),
            }
        )
    return rows


def run_rows(run_dir: Path, priors: list[float], frames_seen: int) -> list[dict[str, Any]]:
    cfg, state = load_run(run_dir)
    source, replay = state["reward_source"], state["replay"]
    answers = source.get("answers")
    if answers is None or answers["winners"] is None:
        raise ConfigError(f"{run_dir}: no answers kept (run with --goalladder.metric-from-answers)")
    side = cfg.env.frame_size
    n = min(int(replay["total_added"]), int(replay["capacity"]))
    stored = np.memmap(run_dir / "frames.u8", dtype=np.uint8, mode="r").reshape(-1, side, side, 3)
    rows_seen = np.sort(np.random.default_rng(0).choice(n, min(n, frames_seen), replace=False))
    seen = np.asarray(stored[rows_seen])
    progress = np.asarray(replay["progress"][:n], dtype=np.float64).ravel()[rows_seen]
    feature_sets: dict[str, Features] = {"pixels 8x8": PixelFeatures(cells=8)}
    feature_sets["pixels 16x16"] = PixelFeatures(cells=16)
    if source.get("encoder") is not None:
        g = cfg.goalladder
        encoder = ConvVAE(frame_size=side, latent_dim=g.latent_dim)
        encoder.load_state_dict(source["encoder"])
        feature_sets = {"vae latent": lambda x: encode_mean(encoder, x), **feature_sets}
    target = source["target"]
    out = []
    for name, features in feature_sets.items():
        for row in answer_figures(
            answers["winners"], answers["losers"], target["frame"], seen, progress, features, priors
        ):
            out.append(
                {"run": str(run_dir), "step": int(state["step"]), "features": name, **row}
                | {"target_progress": float(target["progress"]), "config": to_jsonable(cfg)}
            )
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("runs", nargs="+", type=Path)
    parser.add_argument("--priors", nargs="+", type=float, default=[0.01, 0.1])
    parser.add_argument("--frames", type=int, default=6000, help="stored frames to correlate")
    parser.add_argument("--out", type=Path, default=RESULTS)
    args = parser.parse_args()
    torch.set_num_threads(1)
    rows = []
    for run_dir in args.runs:
        try:
            rows += run_rows(run_dir, args.priors, args.frames)
        except ConfigError as error:
            sys.exit(str(error))
    lines = [
        "| run | step | features | weights | pairs | held-out agreement | progress corr |",
        "|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        lines.append(
            f"| `{r['run']}` | {r['step']:,} | {r['features']} | {r['weights']} | {r['pairs']} "
            f"| {r['held_out']:.3f} | {r['progress_corr']:+.3f} |"
        )
    table = "\n".join(lines)
    print(table)
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "table.md").write_text(table + "\n")
    write_json_atomic(
        args.out / "rows.json", {"commit": git_commit(), "command": sys.argv, "rows": rows}
    )
    print(json.dumps({"wrote": str(args.out)}))


if __name__ == "__main__":
    main()
