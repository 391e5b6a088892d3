"""How far does exploration move the task's object, before and after the pre-training ends?

GoalLadder can only rate a state the agent has produced: if no episode moves the object toward
its goal, discovery has nothing to find. This reads runs' replays (checkpoint and config) and,
for the random seed steps, the state-entropy pre-training and the steps after it, counts the
whole episodes that moved the object toward its goal by more than 1% and more than 25% of the task's
progress scale, and the largest such gain. Ground truth (progress) is read for analysis only.

    python benchmarks/exploration_reach.py runs/bench/window-open/goalladder-perdim/seed0 ...

With ``--pretrain TASK...`` it first produces the runs it reads: the pre-training phase alone
(the oracle, whose pre-training is the method's: the state-entropy reward, no other), once per
``--entropy-scale`` and seed, ``--workers`` at a time, under runs/exploration (finished ones
are kept):

    python benchmarks/exploration_reach.py --pretrain drawer-open window-open --seeds 0 1

``--pretrain-steps N`` sets the state-entropy steps (the preset's 9,000 otherwise), and
``--seed-steps N`` the uniformly random steps before them (the preset's 1,000); such runs go
under a folder named for the scale and the steps, e.g. ``raw-29000`` or ``raw-0-random10000``.
"""

from __future__ import annotations

import argparse
import subprocess
import sys
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Any

import numpy as np

from goalladder.api import load_run
from goalladder.config import preset_config
from goalladder.envs import ENV_SPECS
from goalladder.errors import ConfigError
from goalladder.rl.replay import whole_episodes
from goalladder.runs import git_commit, write_json_atomic

RESULTS = Path(__file__).resolve().parent / "results" / "exploration_reach.json"
GAINS = {"moved": 0.01, "moved far": 0.25}  # shares of the task's progress scale
SCALES = ("raw", "per-dimension")
PHASES = ("random", "pre-training", "after")  # an episode's phase: the one it ends in


def run_figures(run_dir: Path) -> dict[str, Any]:
    try:
        cfg, state = load_run(run_dir, progress="distance")  # shaped progress pays the reach
    except ConfigError as error:
        sys.exit(str(error))
    replay = state["replay"]
    progress = np.asarray(replay["progress"], dtype=np.float64)
    scale = ENV_SPECS[cfg.env.name].progress_scale
    pretrain_end = cfg.reward_starts
    row: dict[str, Any] = {
        "run": str(run_dir),
        "task": cfg.env.name,
        "entropy scale": cfg.entropy_scale,
        "step": int(state["step"]),
        "pre-training steps": pretrain_end,
    }
    episodes, shares = whole_episodes(replay), progress / scale
    phases = gains_by_phase(shares, episodes, cfg.seed_steps, pretrain_end)
    if cfg.exploration_bonus_until:  # the episodes after the pre-training, split at the decay's end
        bonus_end = cfg.exploration_bonus_until
        row["bonus until"] = bonus_end
        late = gains_by_phase(shares, episodes, pretrain_end, bonus_end)
        phases |= {"with the bonus": late["pre-training"], "after the bonus": late["after"]}
    for phase, gains in phases.items():
        row[f"{phase}: episodes"] = len(gains)
        for kind, share in GAINS.items():
            row[f"{phase}: {kind}"] = sum(g > share for g in gains)
        row[f"{phase}: best gain"] = max(gains, default=float("nan"))
    return row


def gains_by_phase(
    progress: np.ndarray, episodes: list[np.ndarray], seed_end: int, pretrain_end: int
) -> dict[str, list[float]]:
    """Each whole episode's largest gain of progress over its first step, under the phase
    (of PHASES) its last step falls in: before `seed_end`, before `pretrain_end`, or after."""
    phases: dict[str, list[float]] = {name: [] for name in PHASES}
    for rows in episodes:
        p = progress[rows]
        ends = 0 if rows[-1] < seed_end else 1 if rows[-1] < pretrain_end else 2
        phases[PHASES[ends]].append(float(p.max() - p[0]))
    return phases


def pretrain_jobs(
    tasks: list[str],
    seeds: list[int],
    scales: list[str],
    root: Path,
    pretrain_steps: int | None,
    seed_steps: int | None = None,
) -> list[tuple[Path, list[str]]]:
    """The run directory and command line of the pre-training phase of each task, entropy
    scale and seed."""
    jobs: list[tuple[Path, list[str]]] = []
    for task in tasks:
        preset = preset_config(task, "oracle", "cpu")
        entropy_steps = preset.pretrain_steps if pretrain_steps is None else pretrain_steps
        random_steps = preset.seed_steps if seed_steps is None else seed_steps
        steps = str(random_steps + entropy_steps)  # the pre-training, no more
        for entropy_scale in scales:
            folder = entropy_scale  # the preset's steps; other counts get their own folder
            if pretrain_steps is not None or seed_steps is not None:
                folder = f"{entropy_scale}-{entropy_steps}"
            if seed_steps is not None:
                folder += f"-random{seed_steps}"
            for seed in seeds:
                run_dir = root / task / folder / f"seed{seed}"
                argv = [
                    sys.executable, "-m", "goalladder.cli", "train", "--env", task,
                    "--method", "oracle", "--preset", "cpu", "--seed", str(seed),
                    "--entropy-scale", entropy_scale, "--run-dir", str(run_dir),
                    "--seed-steps", str(random_steps), "--pretrain-steps", str(entropy_steps),
                    "--torch-threads", "1", "--no-progress-bar", "--no-eval-video",
                    "--steps", steps, "--eval-every", steps, "--eval-episodes", "1",
                ]  # fmt: skip
                jobs.append((run_dir, argv))
    return jobs


def pretrain_runs(jobs: list[tuple[Path, list[str]]], workers: int) -> list[Path]:
    """Train each pre-training job (a finished run is kept, as a rerun resumes it)."""

    def run(job: tuple[Path, list[str]]) -> Path:
        run_dir, argv = job
        subprocess.run(argv, check=True, stdout=subprocess.DEVNULL)
        return run_dir

    with ThreadPoolExecutor(max_workers=workers) as pool:
        return list(pool.map(run, jobs))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("runs", nargs="*", type=Path)
    parser.add_argument("--pretrain", nargs="+", default=[], metavar="TASK")
    parser.add_argument("--seeds", nargs="+", type=int, default=[0])
    parser.add_argument(
        "--pretrain-steps", type=int, default=None, help="state-entropy steps (preset's: 9,000)"
    )
    parser.add_argument(
        "--seed-steps", type=int, default=None, help="uniformly random steps (preset's: 1,000)"
    )
    parser.add_argument("--scales", nargs="+", choices=SCALES, default=list(SCALES))
    parser.add_argument("--root", type=Path, default=Path("runs/exploration"))
    parser.add_argument("--workers", type=int, default=2, help="runs side by side")
    parser.add_argument("--out", type=Path, default=RESULTS)
    args = parser.parse_args()
    unknown = [t for t in args.pretrain if ENV_SPECS.get(t) is None or ENV_SPECS[t].suite == "gym"]
    if unknown:
        parser.error(f"not a Metaworld task: {', '.join(unknown)}")
    if args.pretrain_steps is not None and args.pretrain_steps < 0:
        parser.error(f"--pretrain-steps must be >= 0, got {args.pretrain_steps}")
    if args.seed_steps is not None and args.seed_steps < 1:
        parser.error(f"--seed-steps must be >= 1, got {args.seed_steps}")
    jobs = pretrain_jobs(
        args.pretrain, args.seeds, args.scales, args.root, args.pretrain_steps, args.seed_steps
    )
    produced = pretrain_runs(jobs, args.workers)
    runs = [*args.runs, *produced]
    if not runs:
        parser.error("give run directories, or tasks to --pretrain")
    rows = [run_figures(run_dir) for run_dir in runs]
    lines = [
        "| run | entropy scale | steps | "
        + " | ".join(f"{p}: episodes, moved > 1% / > 25%, best gain" for p in PHASES)
        + " |",
        "|---|---|---|---|---|---|",
    ]
    for r in rows:
        cells = [
            f"{r[f'{p}: episodes']}, {r[f'{p}: moved']} / {r[f'{p}: moved far']}, "
            f"{r[f'{p}: best gain']:.0%}"
            for p in PHASES
        ]
        lines.append(
            f"| `{r['run']}` | {r['entropy scale']} | {r['step']:,} | " + " | ".join(cells) + " |"
        )
    for r in rows:
        if "bonus until" in r:  # a decayed exploration bonus: the 'after' episodes, split
            split = [
                f"{p} ({'to' if p == 'with the bonus' else 'from'} {r['bonus until']:,}): "
                f"{r[f'{p}: episodes']}, {r[f'{p}: moved']} / {r[f'{p}: moved far']}, "
                f"{r[f'{p}: best gain']:.0%}"
                for p in ("with the bonus", "after the bonus")
            ]
            lines.append(f"\n`{r['run']}`: " + "; ".join(split))
    print("\n".join(lines))
    write_json_atomic(args.out, {"commit": git_commit(), "command": sys.argv, "rows": rows})
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
