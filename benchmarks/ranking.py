"""Ranking benchmark: does the goal buffer hold on to the best state under noisy feedback?

    python benchmarks/ranking.py [--seeds 20] [--queries 2500] [--out benchmarks/results]
    python benchmarks/ranking.py --feedback-every 500    # the paper's Metaworld rate
    python benchmarks/ranking.py --scenario plateau-peak --feedback-every 500 --queries 1000

No RL and no images: a simulated agent improves over time (a "ladder"), each of its episodes
climbing to a reach that drifts upward with noise. The paper's schedule runs on top of it:
every K steps, M observations of the latest episode are compared with the top goal
(discovery), then M candidate pairs are compared (ranking); every L steps the buffer is pruned
to its capacity and its top goal becomes the RL target. The simulated teacher answers from the
ground-truth progress, flipping answers at a given mistake rate (and one VLM-like column).

``--scenario plateau-peak`` is what a Metaworld run's exploration produces instead: episodes
stay on a plateau (reach 0.2 +- 0.05) but one, at 15% of training, reaches 0.6 (read from a
drawer-open run: a half-open drawer once at 7.5k of 50k steps, a shut one otherwise). The
question is whether that frame, once admitted, becomes the target.

Score: progress of the target (the top goal at each L boundary) divided by the best progress
the agent has reached so far, in [0, 1]. Methods:

- ``elo-uniform``: the paper (ELO, uniformly sampled ranking pairs);
- ``elo-top-rivals``: ELO, ranking pairs spent on the top goal against its rivals;
- ``...-top-entry``: either, a discovery winner entering at the top goal's rating rather than
  the mean (``--goalladder.entry-rating top``);
- ``greedy``: the paper's "no ELO" ablation (a discovery win replaces the target), M queries
  a session, so half the queries of the ELO methods;
- ``greedy-same-budget``: greedy with 2M discovery queries a session, the ELO methods' budget.
"""

from __future__ import annotations

import argparse
import json
import math
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from goalladder.judges.base import Observation
from goalladder.judges.pool import JudgePool
from goalladder.judges.simulated import SimulatedTeacher, TeacherConfig
from goalladder.method.feedback import FeedbackSession
from goalladder.method.goal_buffer import GoalBuffer
from goalladder.runs import git_commit

METHODS = (
    "elo-uniform",
    "elo-top-rivals",
    "elo-uniform-top-entry",
    "elo-top-rivals-top-entry",
    "greedy",
    "greedy-same-budget",
)
TEACHERS: dict[str, TeacherConfig] = {
    "mistake 0": TeacherConfig(preset="mistake", mistake_rate=0.0),
    "mistake 0.1": TeacherConfig(preset="mistake", mistake_rate=0.1),
    "mistake 0.25": TeacherConfig(preset="mistake", mistake_rate=0.25),
    "mistake 0.4": TeacherConfig(preset="mistake", mistake_rate=0.4),
    "vlm-like": TeacherConfig(preset="vlm-like"),
}
INSTRUCTION = "reach the goal"
FRAME = np.zeros((1, 1, 3), dtype=np.uint8)  # the teacher reads progress, never pixels


@dataclass(frozen=True)
class Schedule:
    feedback_every: int = 2000  # K (the paper's Gym setting)
    queries_per_feedback: int = 5  # M
    reward_every: int = 5000  # L
    capacity: int = 10
    initial_goals: int = 5  # random observations the buffer starts with
    skill_noise: float = 0.1  # spread of an episode's reach around the agent's skill


@dataclass(frozen=True)
class Ladder:
    """What a simulated improving agent produced: the observations offered to discovery and the
    best progress reached so far, per feedback session."""

    initial: np.ndarray  # (initial_goals,) progress of the random starting observations
    offers: np.ndarray  # (sessions, 2M) progress of observations sampled from the last episode
    best_reached: np.ndarray  # (sessions,) running maximum of the episodes' reach


def make_ladder(seed: int, sessions: int, schedule: Schedule) -> Ladder:
    rng = np.random.default_rng([seed, 12345])
    total_steps = sessions * schedule.feedback_every
    steps = np.arange(sessions + 1) * schedule.feedback_every  # session 0 = the random episode
    skill = 0.1 + 0.8 * (1.0 - np.exp(-steps / (0.35 * total_steps)))
    reach = np.clip(skill + schedule.skill_noise * rng.standard_normal(sessions + 1), 0.01, 1.0)

    def observations(episode_reach: np.ndarray, count: int) -> np.ndarray:
        # an episode climbs to its reach by two thirds of its length and stays there
        time_in_episode = rng.uniform(0.0, 1.0, size=(len(episode_reach), count))
        return episode_reach[:, None] * np.minimum(1.0, 1.5 * time_in_episode)

    return Ladder(
        initial=observations(reach[:1], schedule.initial_goals)[0],
        offers=observations(reach[1:], 2 * schedule.queries_per_feedback),
        best_reached=np.maximum.accumulate(reach)[1:],
    )


def make_plateau_peak(seed: int, sessions: int, schedule: Schedule) -> Ladder:
    rng = np.random.default_rng([seed, 54321])
    reach = np.clip(0.2 + 0.05 * rng.standard_normal(sessions + 1), 0.01, 1.0)
    peak = 1 + int(0.15 * sessions)
    reach[peak] = 0.6
    count = 2 * schedule.queries_per_feedback
    offers = reach[1:, None] * np.minimum(1.0, 1.5 * rng.uniform(0.0, 1.0, (sessions, count)))
    # the peak episode's frames: discovery sees the peak itself among them, as in the run
    offers[peak - 1, 0] = reach[peak]
    initial = reach[0] * np.minimum(1.0, 1.5 * rng.uniform(0.0, 1.0, schedule.initial_goals))
    return Ladder(initial=initial, offers=offers, best_reached=np.maximum.accumulate(reach)[1:])


SCENARIOS = {"ladder": make_ladder, "plateau-peak": make_plateau_peak}


def run_method(
    method: str, teacher_config: TeacherConfig, ladder: Ladder, schedule: Schedule, seed: int
) -> tuple[np.ndarray, int]:
    """Target score at every L boundary, and the number of queries made."""
    greedy = method.startswith("greedy")
    buffer = GoalBuffer(
        capacity=schedule.capacity,
        greedy=greedy,
        pair_selection="top-rivals" if method.startswith("elo-top-rivals") else "uniform",
        entry_rating="top" if method.endswith("top-entry") else "mean",
        seed=seed,
    )
    m = schedule.queries_per_feedback
    pool = JudgePool(SimulatedTeacher(teacher_config, seed=seed), max_concurrency=0)
    feedback = FeedbackSession(buffer, pool, INSTRUCTION, ranking_pairs=m)
    buffer.seed_with([FRAME] * len(ladder.initial), ladder.initial.tolist(), step=0)
    discovery_per_session = 2 * m if method == "greedy-same-budget" else m
    tick = math.gcd(schedule.feedback_every, schedule.reward_every)
    last_step = len(ladder.offers) * schedule.feedback_every
    scores, session = [], -1
    for step in range(tick, last_step + 1, tick):
        if step % schedule.feedback_every == 0:
            session += 1
            offered = ladder.offers[session, :discovery_per_session]
            observations = [Observation(FRAME, float(p)) for p in offered]
            feedback.run(observations, step)  # the code training runs, with an inline judge
        if step % schedule.reward_every == 0 and session >= 0:
            buffer.prune(step=step)
            scores.append(buffer.top.progress / ladder.best_reached[session])
    return np.array(scores), int(pool.stats["answers"])


def summarise(curves: np.ndarray) -> dict[str, float]:
    """Final score and the mean score over the second half of training, across seeds."""
    final = curves[:, -1]
    held = curves[:, curves.shape[1] // 2 :].mean(axis=1)
    return {
        "final_mean": float(final.mean()),
        "final_std": float(final.std()),
        "second_half_mean": float(held.mean()),
        "second_half_std": float(held.std()),
    }


def save_plot(results: dict, steps: np.ndarray, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, len(TEACHERS), figsize=(4 * len(TEACHERS), 3.4), sharey=True)
    for ax, teacher in zip(axes, TEACHERS, strict=True):
        for method in METHODS:
            mean = np.array(results[teacher][method]["curve_mean"])
            std = np.array(results[teacher][method]["curve_std"])
            ax.plot(steps / 1000, mean, label=method, linewidth=1.2)
            ax.fill_between(steps / 1000, mean - std, mean + std, alpha=0.08)
        ax.set_title(f"teacher: {teacher}")
        ax.set_xlabel("environment steps (k)")
        ax.set_ylim(0, 1.05)
        ax.grid(alpha=0.3)
    axes[0].set_ylabel("target progress / best reached")
    axes[-1].legend(fontsize=8, loc="lower right")
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--seeds", type=int, default=20, help="number of seeds")
    parser.add_argument(
        "--queries", type=int, default=2500, help="queries an ELO method spends (2M a session)"
    )
    parser.add_argument(
        "--feedback-every", type=int, default=2000, help="K: 2000 (paper, Gym), 500 (Metaworld)"
    )
    parser.add_argument("--scenario", choices=SCENARIOS, default="ladder")
    parser.add_argument("--out", type=Path, default=Path("benchmarks/results"))
    args = parser.parse_args(argv)
    schedule = Schedule(feedback_every=args.feedback_every)
    sessions = max(1, args.queries // (2 * schedule.queries_per_feedback))
    started = time.perf_counter()

    ladders = [SCENARIOS[args.scenario](seed, sessions, schedule) for seed in range(args.seeds)]
    results: dict[str, dict[str, dict]] = {}
    for teacher_name, teacher_config in TEACHERS.items():
        results[teacher_name] = {}
        for method in METHODS:
            runs = [
                run_method(method, teacher_config, ladder, schedule, seed)
                for seed, ladder in enumerate(ladders)
            ]
            curves = np.stack([scores for scores, _ in runs])
            results[teacher_name][method] = {
                **summarise(curves),
                "queries": int(np.mean([queries for _, queries in runs])),
                "final_per_seed": np.round(curves[:, -1], 4).tolist(),
                "curve_mean": np.round(curves.mean(axis=0), 4).tolist(),
                "curve_std": np.round(curves.std(axis=0), 4).tolist(),
            }
    elapsed = time.perf_counter() - started
    boundaries = len(results["mistake 0"]["elo-uniform"]["curve_mean"])
    steps = np.arange(1, boundaries + 1) * schedule.reward_every

    print(
        f"target progress / best reached after {sessions * schedule.feedback_every:,} steps "
        f"({args.scenario}, {args.seeds} seeds, {elapsed:.0f} s); final (second-half mean)"
    )
    print(f"{'method':<20} {'queries':>7} " + " ".join(f"{t:>20}" for t in TEACHERS))
    for method in METHODS:
        cells = []
        for teacher in TEACHERS:
            r = results[teacher][method]
            cells.append(
                f"{r['final_mean']:.2f}±{r['final_std']:.2f} ({r['second_half_mean']:.2f})"
            )
        queries = results["mistake 0"][method]["queries"]
        print(f"{method:<20} {queries:>7} " + " ".join(f"{c:>20}" for c in cells))

    args.out.mkdir(parents=True, exist_ok=True)
    name = "ranking" if args.scenario == "ladder" else f"ranking_{args.scenario}"
    save_plot(results, steps, args.out / f"{name}.png")
    report = {
        "commit": git_commit(),
        "scenario": args.scenario,
        "schedule": asdict(schedule),
        "seeds": args.seeds,
        "sessions": sessions,
        "steps": steps.tolist(),
        "teachers": {  # JSON has no infinity: a perfectly rational teacher is "inf"
            name: {k: v if math.isfinite(v) else str(v) for k, v in config.resolved().items()}
            for name, config in TEACHERS.items()
        },
        "elapsed_s": elapsed,
        "results": results,
    }
    (args.out / f"{name}.json").write_text(json.dumps(report, indent=1))
    print(f"wrote {args.out / name}.png and .json")
    return report


if __name__ == "__main__":
    main()
