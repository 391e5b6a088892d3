"""Does GoalLadder's reward see the task? The reward model without RL, on the Metaworld tasks.

A fixed set of frames per task (episodes begun by the scripted expert and ended by random
actions, from fully random to fully expert, so that the object's state and the arm's pose
vary apart) is collected once and cached under runs/probe. The reward model is built by
GoalLadder's own reward source from the chosen flags and its VAE trained on the set as a run
of the preset trains it over ``--env-steps`` (the same batch, learning rate and schedule).
For targets drawn among the success frames (as the judge would rank them: the task done,
the arm anywhere; ``--goalladder.target-goals k`` draws k) it scores:

- (a) ``progress_corr``: Spearman's correlation of the reward with the task's true progress
  over the whole set (goal: >= 0.8);
- (b) ``object_sensitivity``: among frames whose hand is within 5 cm of the target's hand,
  pairs whose progress differs by more than a tenth of the task's span: the share where
  the one with the object nearer its goal gets more reward (0.5: blind to the object; goal
  >= 0.9);
- (c) ``done_at_object_over_idle``: the chance that a frame with the task done and the hand
  still at the object (within 8 cm) gets more reward than one with the task undone and the
  hand away (over 15 cm). An agent has to bring the hand to the object to do the task: a
  reward that pays less for that than for idling away from it (c < 0.5) teaches it to stay
  away, whatever (b) says;

and the same three, as references, for the plain pixel distance and for two distances read
from the simulator (for analysis only): in the true positions of the hand and the object
(``state_*``), and of the object alone (``object_only_*``). They say what a reward made of
closeness to one target frame would read if it saw those perfectly; any reward that grows
with closeness to the target's object orders frames as ``object_only_*`` does. With
``--goalladder.metric-from-answers`` the metric's weights are learned, per target, from
``--answers`` random pairs of the set's frames as the run's simulated teacher judges them.
One row per task, printed as a table, merged into benchmarks/results/reward_probe.json under
the tag with the resolved method config and the commit. Extra arguments after ``--`` are
`goalladder train` flags:

    python benchmarks/reward_probe.py                                  # the cpu preset
    python benchmarks/reward_probe.py --tag pixels-k5 -- \
        --goalladder.reward-encoder pixels --goalladder.target-goals 5
"""

from __future__ import annotations

import argparse
import time
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
import torch

from goalladder.cli import train_config_from_argv
from goalladder.config import TrainConfig
from goalladder.envs import ENV_SPECS, expert_policy, make_env
from goalladder.evaluation import render_frame
from goalladder.judges.base import Observation, Query, Verdict
from goalladder.judges.config import JudgeConfig
from goalladder.judges.factory import build_judge_pool
from goalladder.judges.simulated import SimulatedTeacher
from goalladder.method.diagnostics import rank_correlation
from goalladder.method.goal_metric import GoalMetric, PixelFeatures
from goalladder.method.goalladder import GoalLadderReward
from goalladder.method.latent_reward import latent_distances
from goalladder.runs import git_commit, to_jsonable, update_json

RESULTS = Path(__file__).parent / "results"
DATA = Path("runs/probe")
METAWORLD = [name for name, spec in ENV_SPECS.items() if spec.suite == "metaworld"]
# Steps the expert acts before uniform random actions take over, one per episode in turn.
EXPERT_STEPS = (0, 0, 20, 40, 60, 80, 120, 200)
DATA_VERSION = 2  # bump when the collection changes, so stale caches are not reused


def collect(cfg: TrainConfig, episodes: int, length: int, seed: int) -> dict[str, np.ndarray]:
    """Frames, progress, success, hand positions and episode ids; cached under runs/probe."""
    e = cfg.env
    path = DATA / (
        f"{e.name}-{e.frame_size}px-{e.camera or 'default'}-noise{e.start_noise}"
        f"-{episodes}x{length}-seed{seed}-v{DATA_VERSION}.npz"
    )
    if path.exists():
        return dict(np.load(path))
    env = make_env(
        e.name, seed=seed, frame_size=e.frame_size, camera=e.camera, start_noise=e.start_noise
    )
    expert = expert_policy(env)
    rng = np.random.default_rng(seed)
    keys = ("frames", "progress", "success", "hand", "object", "ep")
    out: dict[str, list[Any]] = {k: [] for k in keys}
    for episode in range(episodes):
        expert_steps = EXPERT_STEPS[episode % len(EXPERT_STEPS)]
        obs, _ = env.reset(seed=seed + episode)
        for step in range(length):
            if step < expert_steps:
                action = expert(obs) + 0.1 * rng.standard_normal(4)
            else:
                action = rng.uniform(-1, 1, 4)
            obs, _, _, _, info = env.step(np.clip(action, -1, 1).astype(np.float32))
            out["frames"].append(render_frame(env))
            out["progress"].append(info["progress"])
            out["success"].append(info["success"])
            out["hand"].append(obs[:3].copy())  # Metaworld observations start with the hand
            out["object"].append(obs[4:7].copy())  # then the gripper, then the object
            out["ep"].append(episode)
    env.close()
    data = {k: np.asarray(v) for k, v in out.items()}
    data["success"] = data["success"].astype(bool)
    path.parent.mkdir(parents=True, exist_ok=True)
    np.savez(path, **data)  # type: ignore[arg-type]  # numpy types savez's kwargs as allow_pickle
    return data


def concordance(closeness: np.ndarray, progress: np.ndarray, min_gap: float) -> float:
    """Share of pairs (progress apart by > min_gap) where the more progressed is closer."""
    gap = progress[:, None] - progress[None, :]
    more = closeness[:, None] - closeness[None, :]
    pairs = gap > min_gap
    if not pairs.any():
        return float("nan")
    return float(((more > 0) + 0.5 * (more == 0))[pairs].mean())


def score(
    distances: np.ndarray, data: dict[str, np.ndarray], goal: int, min_gap: float, rng: Any
) -> tuple[float, float, float]:
    """(a), (b) and (c) for one target (see the module)."""
    near = np.flatnonzero(np.linalg.norm(data["hand"] - data["hand"][goal], axis=1) < 0.05)
    if len(near) > 1500:
        near = rng.choice(near, 1500, replace=False)
    return (
        rank_correlation(torch.from_numpy(-distances), torch.from_numpy(data["progress"])),
        concordance(-distances[near], data["progress"][near], min_gap),
        auc(-distances[data["working"]], -distances[data["idle"]], rng),
    )


def add_reach_masks(data: dict[str, np.ndarray]) -> None:
    """The frames (c) compares, once per set: the same for every target."""
    reach = np.linalg.norm(data["hand"] - data["object"], axis=1)
    data["working"] = data["success"] & (reach < 0.08)  # done, the hand still at the object
    data["idle"] = ~data["success"] & (reach > 0.15)  # not done, the hand away from it


def auc(positive: np.ndarray, negative: np.ndarray, rng: Any, most: int = 2000) -> float:
    """P(a positive's score > a negative's), ties counted half; NaN if either is empty."""
    if len(positive) == 0 or len(negative) == 0:
        return float("nan")
    positive = rng.choice(positive, min(most, len(positive)), replace=False)
    negative = rng.choice(negative, min(most, len(negative)), replace=False)
    diff = positive[:, None] - negative[None, :]
    return float((diff > 0).mean() + 0.5 * (diff == 0).mean())


def judged_pairs(
    teacher: SimulatedTeacher, data: dict[str, np.ndarray], pairs: int, exclude: int, rng: Any
) -> tuple[np.ndarray, np.ndarray]:
    """Indices of the winners and losers of ``pairs`` random pairs of the set's frames, as the
    run's teacher decides them (undecided pairs dropped; none with the target ``exclude``)."""
    candidates = np.flatnonzero(np.arange(len(data["progress"])) != exclude)
    first, second = rng.choice(candidates, (2, pairs))
    winners, losers = [], []
    for i, j in zip(first, second, strict=True):
        query = Query(
            first=Observation(frame=data["frames"][i], progress=float(data["progress"][i])),
            second=Observation(frame=data["frames"][j], progress=float(data["progress"][j])),
            instruction="",
        )
        verdict = teacher.judge(query).verdict
        if verdict != Verdict.NO_DECISION:
            winners.append(i if verdict == Verdict.FIRST else j)
            losers.append(j if verdict == Verdict.FIRST else i)
    return np.asarray(winners, dtype=np.int64), np.asarray(losers, dtype=np.int64)


def reward_model(cfg: TrainConfig, data: dict[str, np.ndarray], env_steps: int, seed: int) -> Any:
    """GoalLadder's reward source of ``cfg``, its VAE (if any) trained on the set as a run
    trains it over ``env_steps`` (a batch every ``vae_update_every`` steps), then refreshed."""
    g = cfg.goalladder
    pool = build_judge_pool(JudgeConfig(), run_dir=None, seed=seed)  # never asked here
    source = GoalLadderReward(
        g,
        frame_size=cfg.env.frame_size,
        instruction=ENV_SPECS[cfg.env.name].instruction,
        pool=pool,
        device=torch.device("cpu"),
        seed=seed,
    )
    if source.vae is not None:
        rng = np.random.default_rng(seed)
        frames = data["frames"]
        for _ in range(env_steps // g.vae_update_every):
            source.vae.train_step(frames[np.sort(rng.integers(0, len(frames), g.vae_batch_size))])
        source.encoder = source.vae.make_frozen_copy()
    return source


def reference_distances(values: torch.Tensor | np.ndarray, goal: int) -> np.ndarray:
    """Euclidean distance of every frame's ``values`` (pixels or true positions) to the goal's."""
    if isinstance(values, torch.Tensor):
        return latent_distances(values, values[goal]).numpy()
    return np.linalg.norm(values - values[goal], axis=1)


def measures(prefix: str, scores: list[tuple[float, float, float]]) -> dict[str, float]:
    """(a), (b) and (c), each the mean over the targets, under the row's key names."""
    names = ("progress_corr", "object_sensitivity", "done_at_object_over_idle")
    return {
        f"{prefix}{name}": float(np.nanmean([s[i] for s in scores])) for i, name in enumerate(names)
    }


def probe_task(cfg: TrainConfig, args: argparse.Namespace) -> dict[str, Any]:
    start = time.perf_counter()
    torch.manual_seed(args.seed)
    data = collect(cfg, args.episodes, args.length, args.seed)
    collected = time.perf_counter() - start
    add_reach_masks(data)
    success, progress = data["success"], data["progress"]
    if success.sum() < cfg.goalladder.target_goals:
        raise SystemExit(f"{cfg.env.name}: too few successful frames collected")
    min_gap = 0.1 * ENV_SPECS[cfg.env.name].progress_scale
    source = reward_model(cfg, data, args.env_steps, args.seed)
    with torch.inference_mode():
        features = source.features(data["frames"])
        pixels = PixelFeatures()(data["frames"])
    # The targets, as the judge would rank them: the task done, the arm anywhere. The top
    # goals are drawn alike whatever the number of goals, so settings are scored on them all.
    done = np.flatnonzero(success)
    tops = np.random.default_rng(args.seed + 1).choice(done, args.goals, replace=False)
    rng = np.random.default_rng(args.seed + 2)
    teacher = None
    if cfg.goalladder.metric_from_answers:
        scale = cfg.judge.teacher.progress_scale or ENV_SPECS[cfg.env.name].progress_scale
        teacher = SimulatedTeacher(replace(cfg.judge.teacher, progress_scale=scale), args.seed)
    # The references: the pixels, and the true positions (hand and object, the object alone).
    state = np.concatenate([data["hand"], data["object"]], axis=1)
    references: dict[str, torch.Tensor | np.ndarray] = {
        "pixels": pixels,
        "state": state,
        "object_only": data["object"],
    }
    reward, pairs_decided = [], []
    by_reference: dict[str, list[tuple[float, float, float]]] = {name: [] for name in references}
    # The true positions draw from a generator of their own, so that the reward's and the
    # pixels' figures stay those of earlier rows of the same settings.
    truth_rng = np.random.default_rng(args.seed + 3)
    for top in tops:
        others = rng.choice(done[done != top], cfg.goalladder.target_goals - 1, replace=False)
        goals = np.concatenate([[top], others])
        metric = GoalMetric(cfg.goalladder.target_goals)
        metric.fit(features[goals], features[rng.choice(len(success), 2000, replace=False)])
        if teacher is not None:
            winners, losers = judged_pairs(teacher, data, args.answers, exclude=top, rng=rng)
            pairs_decided.append(len(winners))
            metric.weigh_by_answers(features[winners], features[losers])
        reward.append(score(metric.distances(features).numpy(), data, goals[0], min_gap, rng))
        for name, values in references.items():
            distances = reference_distances(values, goals[0])
            draws = rng if name == "pixels" else truth_rng
            by_reference[name].append(score(distances, data, goals[0], min_gap, draws))
    return {
        **measures("", reward),
        **{k: v for name, s in by_reference.items() for k, v in measures(f"{name}_", s).items()},
        "answers_decided": float(np.mean(pairs_decided)) if pairs_decided else None,
        "env_steps": args.env_steps,
        "vae_steps": 0 if source.vae is None else source.vae.steps,
        "frames": len(success),
        "success_share": float(success.mean()),
        "progress_range": [float(progress.min()), float(progress.max())],
        "goals": args.goals,
        "collect_s": collected,
        "wall_s": time.perf_counter() - start,
    }


def probe_parser(description: str, goals: int) -> argparse.ArgumentParser:
    """The frame set's and the reward model's options (shared with past_target_probe.py)."""
    parser = argparse.ArgumentParser(description=description)
    parser.add_argument("--envs", nargs="+", default=METAWORLD, choices=METAWORLD)
    parser.add_argument("--preset", default="cpu")
    parser.add_argument(
        "--env-steps", type=int, default=50_000, help="the run's length the VAE is trained for"
    )
    parser.add_argument("--episodes", type=int, default=40)
    parser.add_argument("--length", type=int, default=200)
    parser.add_argument("--goals", type=int, default=goals, help="targets scored per task")
    parser.add_argument(
        "--answers",
        type=int,
        default=500,
        help="pairs the teacher judges per target when the metric learns from answers",
    )
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--torch-threads", type=int, default=1)
    parser.add_argument("--tag", default="preset")
    return parser


def parse_probe_args(parser: argparse.ArgumentParser) -> tuple[argparse.Namespace, list[str]]:
    """The options, and the `goalladder train` flags after ``--``; torch's threads set."""
    args, extra = parser.parse_known_args()
    torch.set_num_threads(args.torch_threads)
    return args, [a for a in extra if a != "--"]


def task_config(env_name: str, args: argparse.Namespace, extra: list[str]) -> TrainConfig:
    return train_config_from_argv(["--env", env_name, "--preset", args.preset, *extra])


def provenance(cfg: TrainConfig, args: argparse.Namespace, extra: list[str]) -> dict[str, Any]:
    """What a row records to be rerun exactly: the resolved config, the probe's options, the
    commit."""
    probe = {k: v for k, v in vars(args).items() if k not in ("envs", "tag")}
    return {
        "config": {
            "env": to_jsonable(cfg.env),
            "goalladder": to_jsonable(cfg.goalladder),
            "teacher": to_jsonable(cfg.judge.teacher),
            "probe": probe,
            "flags": extra,
        },
        "commit": git_commit(),
    }


def merge_row(path: Path, tag: str, env_name: str, row: dict[str, Any]) -> None:
    """The row into the JSON file of rows by tag and task (probes of other tasks or tags may
    be writing to it at the same moment)."""

    def merged(results: dict[str, Any]) -> dict[str, Any]:
        results.setdefault(tag, {})[env_name] = row
        return results

    update_json(path, merged, {}, indent=1)


def main() -> None:
    args, extra = parse_probe_args(probe_parser(__doc__.split("\n\n")[0], goals=100))
    rows = {}
    for env_name in args.envs:
        cfg = task_config(env_name, args, extra)
        row = probe_task(cfg, args)
        row.update(provenance(cfg, args, extra))
        rows[env_name] = row
        print(
            f"{env_name:<22} (a) {row['progress_corr']:+.2f}  (b) {row['object_sensitivity']:.2f}"
            f"  (c) {row['done_at_object_over_idle']:.2f}"
            f"  | pixels {row['pixels_progress_corr']:+.2f} {row['pixels_object_sensitivity']:.2f}"
            f" {row['pixels_done_at_object_over_idle']:.2f}"
            f"  | object only {row['object_only_progress_corr']:+.2f}"
            f" {row['object_only_object_sensitivity']:.2f}"
            f"  ({row['wall_s']:.0f} s)",
            flush=True,
        )
        merge_row(RESULTS / "reward_probe.json", args.tag, env_name, row)
    print(f"\n{args.tag}: (a) progress corr >= 0.8, (b) object sensitivity >= 0.9")
    print(
        f"{'task':<22} {'(a)':>6} {'(b)':>6} {'(c)':>6}   pixels (a) (b) (c)"
        "   true hand+object (a) (b), object only (a) (b)"
    )
    for env_name, row in rows.items():
        print(
            f"{env_name:<22} {row['progress_corr']:>+6.2f} {row['object_sensitivity']:>6.2f}"
            f" {row['done_at_object_over_idle']:>6.2f}   {row['pixels_progress_corr']:>+6.2f}"
            f" {row['pixels_object_sensitivity']:.2f} {row['pixels_done_at_object_over_idle']:.2f}"
            f"   {row['state_progress_corr']:>+6.2f} {row['state_object_sensitivity']:.2f}"
            f"   {row['object_only_progress_corr']:>+6.2f}"
            f" {row['object_only_object_sensitivity']:.2f}"
        )


if __name__ == "__main__":
    main()
