"""What reward did a run's agent actually see? The learned reward of finished runs, read back.

For each run directory (any method with a learned reward; GoalLadder's above all):

- over training, from metrics.jsonl: the stored reward's mean over the replay at each relabel
  and its correlation with the task's true progress (the relabel diagnostics);
- at the checkpoint, over the replay: the reward's mean, the share of stored transitions paid
  more than 0.01, Spearman's correlation with progress, and the mean reward of the transitions
  in the top quarter of the stored progress's range against those in its bottom quarter, and
  in each fifth of that range (is there a slope from the object's start to the best state?);
- on the final policy's own episodes (deterministic, ``--episodes`` starts): success, and the
  reward the run's reward source pays on the steps where the task is done against the others.

- on the same replay (``--orderings``, runs with frames and a goal buffer): how well each
  reward orders the stored frames by progress, as the concordance over pairs of frames whose
  progress differs by more than a tenth of the task's scale (ties count half; 0.5 is blind),
  for the run's stored reward and for the pixel distance to the run's top goal or to the
  consensus of its 5 best goals, at 64 px and pooled to 8x8.

A reward whose mean over the replay sinks to ~0 while progress goes unrewarded gives SAC
nothing to learn from, whatever the goal buffer holds. Ground truth (progress, success) is read
here for analysis only. Writes a table and a plot to ``--out``:

    python benchmarks/reward_in_runs.py runs/bench/drawer-close/goalladder/seed0 ...
"""

from __future__ import annotations

import argparse
import itertools
import json
import sys
import tempfile
from pathlib import Path
from typing import Any

import numpy as np
import torch

from goalladder.api import load_run
from goalladder.config import TrainConfig
from goalladder.envs import ENV_SPECS
from goalladder.errors import ConfigError
from goalladder.evaluation import render_frame
from goalladder.method.diagnostics import progress_correlation, rank_correlation
from goalladder.method.goal_metric import GoalMetric
from goalladder.report.plots import pyplot, run_curve, thousands
from goalladder.runner import build_agent, build_reward_source, make_env_of
from goalladder.runs import git_commit, write_json_atomic

RESULTS = Path(__file__).resolve().parent / "results" / "reward_in_runs"


def replay_figures(replay: dict[str, Any]) -> dict[str, Any]:
    n = min(int(replay["total_added"]), int(replay["capacity"]))
    reward = np.asarray(replay["reward"][:n], dtype=np.float64).ravel()
    progress = np.asarray(replay["progress"][:n], dtype=np.float64).ravel()
    # Quarters of progress's range, not quantiles: on Metaworld most stored states tie at the
    # object's start, and a top decile by rank would be made of them.
    low, high = progress.min(), progress.max()
    most = progress >= high - (high - low) / 4
    least = progress <= low + (high - low) / 4
    # The reward along the way, from the object at its start to the best state stored: the
    # mean in each fifth of progress's range (a reward with no slope here gives SAC no path).
    edges = np.linspace(low, high, 6)
    fifths = np.clip(np.searchsorted(edges, progress, side="right") - 1, 0, 4)
    by_fifth = [
        [float(edges[i]), float(edges[i + 1]), int((fifths == i).sum()),
         float(reward[fifths == i].mean()) if (fifths == i).any() else float("nan")]
        for i in range(5)
    ]  # fmt: skip
    # The replay in the order it was filled (while it has not wrapped), scored with the last
    # relabel's reward: its correlation with progress over what was stored by the end of each
    # fifth of training (as reward/progress_corr logged then, but with the last reward) and
    # within each fifth. Is a falling logged correlation the reward changing, or new states?
    in_order = int(replay["total_added"]) <= int(replay["capacity"])
    bounds = np.linspace(0, n, 6).astype(int)
    return {
        "replay_pearson_stored_by_fifth": [
            progress_correlation(reward[:b], progress[:b]) if in_order else float("nan")
            for b in bounds[1:]
        ],
        "replay_pearson_within_fifth": [
            progress_correlation(reward[a:b], progress[a:b]) if in_order else float("nan")
            for a, b in itertools.pairwise(bounds)
        ],
        "replay_reward_by_progress_fifth": by_fifth,
        "replay_reward_mean": float(reward.mean()),
        "replay_share_paid": float((reward > 0.01).mean()),
        "replay_spearman": rank_correlation(torch.from_numpy(reward), torch.from_numpy(progress)),
        "replay_most_progressed": int(most.sum()),
        "replay_reward_most_progressed": float(reward[most].mean()),
        "replay_reward_least_progressed": float(reward[least].mean()),
    }


def concordance(score: np.ndarray, progress: np.ndarray, min_gap: float, rng: Any) -> float:
    """P(the more progressed of two frames scores higher), over pairs apart by > min_gap."""
    a, b = rng.integers(0, len(score), (2, 200_000))
    gap = progress[a] - progress[b]
    keep = np.abs(gap) > min_gap
    if not keep.any():
        return float("nan")
    agree = np.sign(gap[keep]) * np.sign(score[a][keep] - score[b][keep])
    return float((agree > 0).mean() + 0.5 * (agree == 0).mean())


def orderings(run_dir: Path, cfg: TrainConfig, state: dict[str, Any]) -> dict[str, float]:
    """Concordance with progress of the stored reward and of pixel rewards, on 8,000 stored
    frames (see the module)."""
    goals = state["reward_source"].get("goals")
    replay = state["replay"]
    if goals is None or not (run_dir / "frames.u8").exists():
        return {}
    rng = np.random.default_rng(0)
    n = min(int(replay["total_added"]), int(replay["capacity"]))
    side = cfg.env.frame_size
    frames = np.memmap(run_dir / "frames.u8", dtype=np.uint8, mode="r").reshape(-1, side, side, 3)
    rows = np.sort(rng.choice(n, min(n, 8000), replace=False))
    progress = np.asarray(replay["progress"][:n], dtype=np.float64)[rows]
    min_gap = 0.1 * ENV_SPECS[cfg.env.name].progress_scale
    stored = np.asarray(replay["reward"][:n], dtype=np.float64).ravel()[rows]
    out = {"order_stored_reward": concordance(stored, progress, min_gap, rng)}
    best = torch.from_numpy(goals["frames"][np.argsort(-goals["ratings"])]).float().div(255)
    seen = torch.from_numpy(np.asarray(frames[rows])).float().div(255)
    for pool in (1, side // 8):

        def features(x: torch.Tensor, pool: int = pool) -> torch.Tensor:
            pooled = torch.nn.functional.avg_pool2d(x.permute(0, 3, 1, 2), pool)
            return pooled.reshape(len(x), -1)

        for k in (1, 5):
            metric = GoalMetric(k)
            sample = features(seen[rng.choice(len(seen), 2000, replace=False)])
            metric.fit(features(best[:k]), sample)
            closeness = -metric.distances(features(seen)).numpy()
            name = f"order_pixels{'' if pool == 1 else '_8x8'}_k{k}"
            out[name] = concordance(closeness, progress, min_gap, rng)
    return out


def policy_figures(run_dir: Path, cfg: TrainConfig, state: dict[str, Any], episodes: int) -> dict:
    """The final policy's deterministic episodes, with the run's reward on every step."""
    device = torch.device("cpu")
    env = make_env_of(cfg)
    agent = build_agent(cfg, env, device)
    agent.load_state_dict(state["agent"])
    with tempfile.TemporaryDirectory() as scratch:  # the reward source's pictures go there
        source = build_reward_source(cfg, Path(scratch), device)
        source.load_state_dict(state["reward_source"])
        done_rewards: list[float] = []
        other_rewards: list[float] = []
        successes: list[bool] = []
        for episode in range(episodes):
            obs, _ = env.reset(seed=777_000 + episode)
            hit = False
            for _ in range(ENV_SPECS[cfg.env.name].max_episode_steps):
                obs_t = torch.as_tensor(obs, dtype=torch.float32).unsqueeze(0)
                action = agent.act(obs_t, sample=False)[0].numpy()
                obs, env_reward, terminated, truncated, info = env.step(action)
                frame = render_frame(env) if source.needs_frames else None
                reward, _ = source.reward_of_new(float(env_reward), frame)
                (done_rewards if info["success"] else other_rewards).append(reward)
                hit |= bool(info["success"])
                if terminated or truncated:
                    break
            successes.append(hit)
        source.close()
    env.close()
    return {
        "policy_success": float(np.mean(successes)),
        "policy_reward_when_done": float(np.mean(done_rewards)) if done_rewards else float("nan"),
        "policy_reward_otherwise": float(np.mean(other_rewards)) if other_rewards else float("nan"),
    }


def plot(rows: list[dict[str, Any]], path: Path) -> None:
    plt = pyplot()
    fig, axes = plt.subplots(1, 2, figsize=(10, 3.4), sharex=True)
    tasks = sorted({row["task"] for row in rows})
    colours = {task: f"C{i}" for i, task in enumerate(tasks)}
    for row in rows:
        for ax, key in zip(axes, ("reward/mean", "reward/progress_corr"), strict=True):
            points = row["curves"][key]
            if points:
                steps, values = zip(*points, strict=True)
                ax.plot(steps, values, color=colours[row["task"]], lw=1, alpha=0.8)
    axes[0].set_yscale("symlog", linthresh=1e-3)
    # From zero to above the highest mean, so a near-constant mean (rank) reads as flat.
    means = [v for row in rows for _, v in row["curves"]["reward/mean"]]
    axes[0].set_ylim(0.0, 2.0 * max(means, default=1e-3))
    axes[0].set_title("stored reward, mean over the replay", fontsize=9)
    axes[1].set_title("its correlation with true progress", fontsize=9)
    for ax in axes:
        ax.set_xlabel("environment step", fontsize=8)
        ax.xaxis.set_major_formatter(thousands())
        ax.grid(alpha=0.3)
    handles = [plt.Line2D([], [], color=colours[t], label=t) for t in tasks]
    fig.legend(handles=handles, loc="lower center", ncol=len(tasks), fontsize=8, frameon=False)
    fig.tight_layout(rect=(0, 0.08, 1, 1))
    fig.savefig(path, dpi=120)
    plt.close(fig)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("runs", nargs="+", type=Path)
    parser.add_argument("--episodes", type=int, default=3)
    parser.add_argument("--orderings", action="store_true", help="pixel rewards on the replay")
    parser.add_argument("--out", type=Path, default=RESULTS)
    args = parser.parse_args()
    torch.set_num_threads(1)
    rows = []
    for run_dir in args.runs:
        try:
            cfg, state = load_run(run_dir)
        except ConfigError as error:
            sys.exit(str(error))
        row: dict[str, Any] = {"run": str(run_dir), "task": cfg.env.name, "method": cfg.method}
        row |= {"step": int(state["step"]), **replay_figures(state["replay"])}
        row |= policy_figures(run_dir, cfg, state, args.episodes)
        if args.orderings:
            row |= orderings(run_dir, cfg, state)
        row["curves"] = run_curve(run_dir, ("reward/mean", "reward/progress_corr")).series
        rows.append(row)
        print(json.dumps({k: v for k, v in row.items() if k != "curves"}), flush=True)
    header = (
        "| run | step | replay: reward mean | paid > 0.01 | Spearman with progress | "
        "most / least progressed quarter (frames) | policy success | "
        "its reward when done / otherwise |"
    )
    lines = [header, "|" + "---|" * 8]
    for r in rows:
        lines.append(
            f"| `{r['run']}` | {r['step']:,} | {r['replay_reward_mean']:.4f} | "
            f"{r['replay_share_paid']:.1%} | {r['replay_spearman']:+.2f} | "
            f"{r['replay_reward_most_progressed']:.4f} / {r['replay_reward_least_progressed']:.4f} "
            f"({r['replay_most_progressed']:,}) | "
            f"{r['policy_success']:.2f} | {r['policy_reward_when_done']:.4f} / "
            f"{r['policy_reward_otherwise']:.4f} |"
        )
    lines += ["", "Mean stored reward by fifth of progress's range (stored transitions in it):", ""]
    lines += ["| run | " + " | ".join(f"fifth {i + 1}" for i in range(5)) + " |"]
    lines.append("|" + "---|" * 6)
    for r in rows:
        cells = [
            f"{lo:.3f} to {hi:.3f}: {mean:.4f} ({n:,})"
            for lo, hi, n, mean in r["replay_reward_by_progress_fifth"]
        ]
        lines.append(f"| `{r['run']}` | " + " | ".join(cells) + " |")
    lines += [
        "",
        "Pearson with progress of the last reward over the replay in the order it was "
        "filled: what was stored by the end of each fifth of training / within it:",
        "",
    ]
    lines += ["| run | " + " | ".join(f"fifth {i + 1}" for i in range(5)) + " |"]
    lines.append("|" + "---|" * 6)
    for r in rows:
        cells = [
            f"{by:+.2f} / {within:+.2f}"
            for by, within in zip(
                r["replay_pearson_stored_by_fifth"], r["replay_pearson_within_fifth"], strict=True
            )
        ]
        lines.append(f"| `{r['run']}` | " + " | ".join(cells) + " |")
    ordered = [r for r in rows if "order_stored_reward" in r]
    if ordered:
        names = [k for k in ordered[0] if k.startswith("order_")]
        lines += ["", "| run | " + " | ".join(n.removeprefix("order_") for n in names) + " |"]
        lines.append("|" + "---|" * (len(names) + 1))
        for r in ordered:
            lines.append(f"| `{r['run']}` | " + " | ".join(f"{r[n]:.2f}" for n in names) + " |")
    table = "\n".join(lines)
    print(table)
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "table.md").write_text(table + "\n")
    write_json_atomic(
        args.out / "rows.json", {"commit": git_commit(), "command": sys.argv, "rows": rows}
    )
    plot(rows, args.out / "reward_over_training.png")
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
