"""Does the latent reward follow the task? The VAE and the reward without RL.

GoalLadder's reward is the distance, in a VAE's latent space, from a frame to the target
goal's frame. Whether that distance measures the task's progress, or something else in the
picture (a robot arm's pose), decides whether the agent can learn. This script collects
frames of a task from episodes its scripted expert begins and random actions end, trains the
VAE on them for a given number of steps and batch size, and scores, for goals drawn from
the successful frames (as the VLM would pick them: the task done, the arm anywhere):

- rank correlation of the reward with the true progress over all frames;
- precision: the share of successful frames among the 5% of frames nearest the goal;
- at the goal's arm pose: among frames whose hand is within 5 cm of the goal frame's hand,
  the chance that a successful frame is nearer the goal than an unsuccessful one (AUC; 0.5
  is blind to the task, which is how an agent learns to copy the arm's pose instead);
- the same scores for the plain pixel distance, as a reference.

    python benchmarks/reward_probe.py --env drawer-close --frame-sizes 64 128 --vae-steps 4000

Results go to benchmarks/results/reward_probe_<env>.json (merged across runs).
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np
import torch

from goalladder.config import suite_of
from goalladder.envs import expert_policy, make_env
from goalladder.method.latent_reward import LatentReward, latent_distances
from goalladder.method.vae import ConvVAE, VAETrainer, encode_mean
from goalladder.trainer import render_frame

RESULTS = Path(__file__).parent / "results"
# Steps the expert acts before uniform random actions take over, one per episode in turn:
# the task left undone, half done and done, with the arm wandering afterwards, so that the
# task's state and the arm's pose vary apart.
EXPERT_STEPS = (0, 0, 20, 40, 60, 80, 120, 200)


def collect(
    env_name: str, frame_size: int, camera: str | None, episodes: int, length: int, seed: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Frames, progress and success of episodes begun by the expert and ended at random."""
    env = make_env(env_name, seed=seed, frame_size=frame_size, camera=camera)
    expert = expert_policy(env)
    rng = np.random.default_rng(seed)
    frames, progress, success, hand = [], [], [], []
    for episode in range(episodes):
        expert_steps = EXPERT_STEPS[episode % len(EXPERT_STEPS)]
        obs, info = env.reset(seed=seed + episode)
        for step in range(length):
            if step < expert_steps:
                action = expert(obs) + 0.1 * rng.standard_normal(env.action_space.shape)
            else:
                action = rng.uniform(-1, 1, env.action_space.shape)
            obs, _, terminated, truncated, info = env.step(
                np.clip(action, -1, 1).astype(np.float32)
            )
            frames.append(render_frame(env))
            progress.append(info["progress"])
            success.append(info["success"])
            hand.append(obs[:3].copy())  # Metaworld observations start with the hand
            if terminated or truncated:
                break
    env.close()
    return np.stack(frames), np.asarray(progress), np.asarray(success, dtype=bool), np.stack(hand)


def rank_correlation(a: np.ndarray, b: np.ndarray) -> float:
    ranks_a, ranks_b = np.argsort(np.argsort(a)), np.argsort(np.argsort(b))
    return float(np.corrcoef(ranks_a, ranks_b)[0, 1])


def auc(nearer_positive: np.ndarray, nearer_negative: np.ndarray) -> float:
    """P(a positive's score > a negative's), ties counted half."""
    if len(nearer_positive) == 0 or len(nearer_negative) == 0:
        return float("nan")
    diff = nearer_positive[:, None] - nearer_negative[None, :]
    return float((diff > 0).mean() + 0.5 * (diff == 0).mean())


def scores(
    distances: torch.Tensor, progress: np.ndarray, success: np.ndarray, same_pose: np.ndarray
) -> dict[str, float]:
    reward = LatentReward()
    reward.fit(distances)
    rewards = reward(distances).numpy()
    nearest = np.argsort(distances.numpy())[: max(1, len(progress) // 20)]
    closeness = -distances.numpy()
    return {
        "auc_success_at_goal_pose": auc(
            closeness[same_pose & success], closeness[same_pose & ~success]
        ),
        "rank_corr_reward_progress": rank_correlation(-distances.numpy(), progress),
        "success_share_of_nearest_5pct": float(success[nearest].mean()),
        "mean_reward_success": float(rewards[success].mean()),
        "mean_reward_failure": float(rewards[~success].mean()),
    }


def probe(args: argparse.Namespace, frame_size: int) -> dict[str, object]:
    torch.manual_seed(args.seed)
    start = time.perf_counter()
    frames, progress, success, hand = collect(
        args.env, frame_size, args.camera, args.episodes, args.length, args.seed
    )
    collected = time.perf_counter() - start
    if not success.any():
        raise SystemExit("no successful frame collected: raise --episodes or --length")
    trainer = VAETrainer(ConvVAE(frame_size), lr=args.lr)
    rng = np.random.default_rng(args.seed)
    pixels = torch.as_tensor(frames.reshape(len(frames), -1), dtype=torch.float32) / 255.0
    # Goals drawn apart from the training's draws: every setting is scored on the same goals.
    goals = np.random.default_rng(args.seed + 1).choice(
        np.flatnonzero(success), size=min(args.goals, int(success.sum())), replace=False
    )
    same_pose = [np.linalg.norm(hand - hand[goal], axis=1) < 0.05 for goal in goals]

    def mean_scores(features: torch.Tensor) -> dict[str, float]:
        rows = [
            scores(latent_distances(features, features[goal]), progress, success, pose)
            for goal, pose in zip(goals, same_pose, strict=True)
        ]
        return {key: float(np.nanmean([row[key] for row in rows])) for key in rows[0]}

    curve = []
    for step in range(1, args.vae_steps + 1):
        terms = trainer.train_step(frames[rng.integers(len(frames), size=args.batch)])
        if step % args.score_every == 0 or step == args.vae_steps:
            latent = mean_scores(encode_mean(trainer.vae.eval(), frames))
            curve.append({"vae_steps": step, "recon": float(terms["recon"]), **latent})
            print(
                f"  {step:>6} VAE steps: recon {float(terms['recon']):.0f}, "
                f"AUC at goal pose {latent['auc_success_at_goal_pose']:.2f}",
                flush=True,
            )
    return {
        "frame_size": frame_size,
        "camera": args.camera or "default",
        "vae_steps": args.vae_steps,
        "batch": args.batch,
        "frames": len(frames),
        "success_share": float(success.mean()),
        "goals": len(goals),
        "latent": curve[-1],
        "latent_curve": curve,
        "pixels": mean_scores(pixels),
        "collect_s": collected,
        "wall_s": time.perf_counter() - start,
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--env", default="drawer-close")
    parser.add_argument("--frame-sizes", type=int, nargs="+", default=[64])
    parser.add_argument("--camera", default=None)
    parser.add_argument("--episodes", type=int, default=40)
    parser.add_argument("--length", type=int, default=200)
    parser.add_argument("--vae-steps", type=int, default=4000)
    parser.add_argument("--batch", type=int, default=32)
    parser.add_argument("--lr", type=float, default=1e-4)
    parser.add_argument("--goals", type=int, default=30)
    parser.add_argument("--score-every", type=int, default=2000, help="VAE steps between scores")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--torch-threads", type=int, default=2)
    parser.add_argument("--tag", default="")
    args = parser.parse_args()
    if suite_of(args.env) != "metaworld":
        parser.error(
            "--env must be a Metaworld task (the arm-pose score reads the hand's position)"
        )
    torch.set_num_threads(args.torch_threads)

    path = RESULTS / f"reward_probe_{args.env}.json"
    for frame_size in args.frame_sizes:
        key = f"{frame_size}px-{args.camera or 'default'}-{args.vae_steps}x{args.batch}{args.tag}"
        row = probe(args, frame_size)
        described = [
            f"{kind} corr {row[kind]['rank_corr_reward_progress']:+.2f}, "  # type: ignore[index]
            f"nearest-5% success {row[kind]['success_share_of_nearest_5pct']:.2f}, "  # type: ignore[index]
            f"AUC at goal pose {row[kind]['auc_success_at_goal_pose']:.2f}"  # type: ignore[index]
            for kind in ("latent", "pixels")
        ]
        print(
            f"{key}: {' | '.join(described)} | frames {row['frames']} "
            f"(success {row['success_share']:.2f}), {row['wall_s']:.0f} s",
            flush=True,
        )
        RESULTS.mkdir(exist_ok=True)
        results = json.loads(path.read_text()) if path.exists() else {}  # other runs' rows
        path.write_text(json.dumps({**results, key: row}, indent=1))


if __name__ == "__main__":
    main()
