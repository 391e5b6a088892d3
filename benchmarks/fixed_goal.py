"""Can SAC learn a Metaworld task from a goal frame alone? RL with the goal held fixed.

GoalLadder's agent chases the top-rated goal through a VAE that trains online, and the goal
and the encoder both change every L steps. This script takes both moving parts away to see
what the reward itself allows: the goal is the state the task's scripted expert reaches
after ``--goal-step`` steps (the task done), and the reward of a transition is

- ``hand``: exp(-|hand - goal hand| / 0.1), the arm's pose only (what a reward blind to the
  task's object teaches);
- ``latent``: GoalLadder's closeness in the latent space of a VAE trained beforehand on
  frames of episodes the expert begins and random actions end (`reward_probe.py`'s data),
  min-max normalised over those frames and raised to ``--gamma``.

SAC runs with the `cpu` preset's settings; every ``--eval-every`` steps the deterministic
policy is scored on the task's own success, and the distance of its final hand position to
the goal's is recorded.

    python benchmarks/fixed_goal.py --env drawer-close --reward latent --gamma 5

Results go to benchmarks/results/fixed_goal_<env>.json (merged across runs, keyed by tag).
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np
import torch
from reward_probe import collect

from goalladder.config import preset_config, suite_of
from goalladder.envs import expert_policy, make_env
from goalladder.method.latent_reward import LatentReward, latent_distances
from goalladder.method.vae import ConvVAE, VAETrainer, encode_mean
from goalladder.rl.replay import ReplayBuffer
from goalladder.rl.sac import SAC
from goalladder.runner import space_dim
from goalladder.trainer import evaluate, render_frame

RESULTS = Path(__file__).parent / "results"
HAND_SCALE_M = 0.1


def goal_state(env_name: str, frame_size: int, goal_step: int) -> tuple[np.ndarray, np.ndarray]:
    """The hand position and frame after the expert acted ``goal_step`` steps."""
    env = make_env(env_name, seed=0, frame_size=frame_size)
    expert = expert_policy(env)
    obs, info = env.reset(seed=0)
    for _ in range(goal_step):
        obs, _, _, _, info = env.step(expert(obs))
    if not info["success"]:
        raise SystemExit(f"the expert has not succeeded after {goal_step} steps: raise it")
    frame = render_frame(env)
    env.close()
    return obs[:3].copy(), frame


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--env", default="drawer-close")
    parser.add_argument("--reward", choices=("hand", "latent"), default="latent")
    parser.add_argument("--gamma", type=float, default=20.0, help="exponent of the closeness")
    parser.add_argument("--steps", type=int, default=20_000)
    parser.add_argument("--seed-steps", type=int, default=1000)
    parser.add_argument("--eval-every", type=int, default=2500)
    parser.add_argument("--eval-episodes", type=int, default=5)
    parser.add_argument("--goal-step", type=int, default=100)
    parser.add_argument("--vae-steps", type=int, default=4000, help="batch-32 steps, before RL")
    parser.add_argument("--episodes", type=int, default=16, help="episodes of VAE frames")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--torch-threads", type=int, default=1)
    parser.add_argument("--tag", default=None)
    args = parser.parse_args()
    if suite_of(args.env) != "metaworld":
        parser.error("--env must be a Metaworld task (the hand reward reads the hand's position)")
    torch.set_num_threads(args.torch_threads)
    torch.manual_seed(args.seed)
    tag = args.tag or (f"latent-gamma{args.gamma:g}" if args.reward == "latent" else "hand")
    cfg = preset_config(args.env, "goalladder", "cpu")
    size = cfg.env.frame_size
    start = time.perf_counter()

    goal_hand, goal_frame = goal_state(args.env, size, args.goal_step)
    if args.reward == "latent":
        frames, *_ = collect(args.env, size, None, args.episodes, 500, args.seed)
        vae = VAETrainer(ConvVAE(size, cfg.goalladder.latent_dim), lr=cfg.goalladder.vae_lr)
        rng = np.random.default_rng(args.seed)
        for _ in range(args.vae_steps):
            vae.train_step(frames[np.sort(rng.integers(0, len(frames), 32))])
        encoder = vae.make_frozen_copy()
        goal_latent = encode_mean(encoder, goal_frame[None])[0]
        closeness = LatentReward(args.gamma)
        closeness.fit(latent_distances(encode_mean(encoder, frames), goal_latent))
    ready_s = time.perf_counter() - start
    print(f"{tag}: goal hand {np.round(goal_hand, 3)}, ready in {ready_s:.0f} s")

    def reward_of(next_obs: np.ndarray, frame: np.ndarray | None) -> float:
        if args.reward == "hand":
            return float(np.exp(-np.linalg.norm(next_obs[:3] - goal_hand) / HAND_SCALE_M))
        assert frame is not None
        distance = latent_distances(encode_mean(encoder, frame[None]), goal_latent)
        return float(closeness(distance)[0])

    env = make_env(args.env, seed=args.seed, frame_size=size)
    eval_env = make_env(args.env, seed=args.seed, frame_size=size)
    obs_dim, act_dim = space_dim(env.observation_space), space_dim(env.action_space)
    agent = SAC(obs_dim, act_dim, cfg.sac)
    replay = ReplayBuffer(args.steps, obs_dim, act_dim)
    rng = np.random.default_rng(args.seed)
    obs, _ = env.reset(seed=args.seed)
    episode, curve, rl_start = 0, [], time.perf_counter()
    for step in range(1, args.steps + 1):
        if step <= args.seed_steps:
            action = rng.uniform(-1, 1, act_dim).astype(np.float32)
        else:
            action = agent.act(torch.as_tensor(obs)[None], sample=True)[0].numpy()
        next_obs, _, terminated, truncated, _ = env.step(action)
        frame = render_frame(env) if args.reward == "latent" else None
        if step > args.seed_steps:
            agent.update(replay.sample(cfg.sac.batch_size))
        replay.add(obs, action, reward_of(next_obs, frame), next_obs, False)
        obs = next_obs
        if terminated or truncated:
            episode += 1
            obs, _ = env.reset(seed=args.seed + episode)
        if step % args.eval_every == 0:
            evaluation = evaluate(
                agent,
                eval_env,
                args.eval_episodes,
                seed=1_000_000 + step,
                success_rule="max",
                device=torch.device("cpu"),
            )
            hand_errors = [np.linalg.norm(o[:3] - goal_hand) for o in evaluation.final_observations]
            row = {
                "step": step,
                "eval_success": evaluation.success,
                "final_hand_to_goal_m": float(np.mean(hand_errors)),
                "replay_reward_mean": float(replay.reward[:step].mean()),
                "steps_per_s": step / (time.perf_counter() - rl_start),
            }
            curve.append(row)
            print(json.dumps(row), flush=True)
    env.close()
    eval_env.close()

    successes = [row["eval_success"] for row in curve]
    result = {
        "reward": args.reward,
        "gamma": args.gamma if args.reward == "latent" else None,
        "steps": args.steps,
        "seed": args.seed,
        "evals_with_success_at_least_0.9": int(sum(s >= 0.9 for s in successes)),
        "evals": len(successes),
        "final_eval_success": successes[-1] if successes else None,
        "curve": curve,
        "wall_s": time.perf_counter() - start,
    }
    print(
        f"{tag}: success >= 0.9 at {result['evals_with_success_at_least_0.9']} of "
        f"{len(successes)} evaluations, final {result['final_eval_success']}, "
        f"{result['wall_s']:.0f} s"
    )
    RESULTS.mkdir(exist_ok=True)
    path = RESULTS / f"fixed_goal_{args.env}.json"
    results = json.loads(path.read_text()) if path.exists() else {}
    path.write_text(json.dumps({**results, f"{tag}-seed{args.seed}": result}, indent=1))


if __name__ == "__main__":
    main()
