"""Turn a configuration into a trainer with its parts, check it first, and run it."""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import torch

from goalladder.baselines.oracle import OracleReward
from goalladder.config import TrainConfig, suite_of
from goalladder.envs import ENV_SPECS, make_env
from goalladder.monitor import MetricsLogger
from goalladder.reward_source import RewardSource
from goalladder.rl.replay import ReplayBuffer
from goalladder.rl.sac import SAC
from goalladder.runs import (
    clear_run,
    load_checkpoint,
    prepare_run_dir,
    to_jsonable,
    write_run_metadata,
)
from goalladder.trainer import Trainer


class ConfigError(ValueError):
    """A configuration that cannot run (one-line message)."""


class ContinuePastTerminal(gym.Wrapper):
    """Fixed-length episodes for learned rewards: a true terminal is reported as a plain step
    and the episode runs on to its time limit (the env's physics keep going)."""

    def step(self, action: Any) -> Any:
        obs, reward, terminated, truncated, info = self.env.step(action)
        info["env_terminated"] = terminated
        return obs, reward, False, truncated, info


def success_rule_of(env_name: str) -> str:
    """How an episode's success is scored: the max over its steps for Metaworld (as the peers
    report it) and MountainCar (the flag ends it), the last state for CartPole, whose start
    state is already upright."""
    return "max" if suite_of(env_name) == "metaworld" or env_name == "mountaincar" else "last"


def resolve_device(name: str) -> torch.device:
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    if name == "cuda" and not torch.cuda.is_available():
        raise ConfigError("--device cuda was asked for but no CUDA device is visible")
    return torch.device(name)


def instruction_of(cfg: TrainConfig) -> str:
    return cfg.instruction if cfg.instruction is not None else ENV_SPECS[cfg.env.name].instruction


def validate(cfg: TrainConfig) -> None:
    """Every check that needs no compute: bad input fails here, with one line."""
    if cfg.env.name not in ENV_SPECS:
        raise ConfigError(f"unknown env {cfg.env.name!r}; choose one of: {', '.join(ENV_SPECS)}")
    if cfg.instruction is not None and not cfg.instruction.strip():
        raise ConfigError("the instruction is empty")
    size = cfg.env.frame_size
    if cfg.uses_frames and (size < 32 or size > 256 or size & (size - 1)):
        raise ConfigError(f"--env.frame-size must be a power of two in [32, 256], got {size}")
    if not 0.0 <= cfg.env.start_noise <= 0.2:
        noise = cfg.env.start_noise
        raise ConfigError(f"--env.start-noise must be in [0, 0.2] metres, got {noise}")
    positive = {
        "steps": cfg.steps,
        "eval-every": cfg.eval_every,
        "eval-episodes": cfg.eval_episodes,
        "checkpoint-every": cfg.checkpoint_every,
        "log-every": cfg.log_every,
        "sac.batch-size": cfg.sac.batch_size,
        "sac.hidden-dim": cfg.sac.hidden_dim,
        "sac.hidden-depth": cfg.sac.hidden_depth,
    }
    if cfg.uses_frames:
        g = cfg.goalladder
        positive |= {
            "goalladder.feedback-every": g.feedback_every,
            "goalladder.queries-per-feedback": g.queries_per_feedback,
            "goalladder.target-update-every": g.target_update_every,
            "goalladder.buffer-capacity": g.buffer_capacity,
            "goalladder.vae-batch-size": g.vae_batch_size,
            "goalladder.vae-update-every": g.vae_update_every,
            "goalladder.frame-capacity": g.frame_capacity,
            "goalladder.target-goals": g.target_goals,
        }
        if g.encoder_frozen_after is not None:
            positive["goalladder.encoder-frozen-after"] = g.encoder_frozen_after
    for name, value in positive.items():
        if value <= 0:
            raise ConfigError(f"--{name} must be positive, got {value}")
    if cfg.uses_frames and cfg.goalladder.target_goals > cfg.goalladder.buffer_capacity:
        raise ConfigError("--goalladder.target-goals cannot exceed --goalladder.buffer-capacity")
    if not 0.0 <= cfg.exploration_bonus < float("inf"):
        raise ConfigError(f"--exploration-bonus must be >= 0, got {cfg.exploration_bonus}")
    if cfg.seed_steps < 0 or cfg.pretrain_steps < 0:
        raise ConfigError("--seed-steps and --pretrain-steps must be >= 0")
    if cfg.replay_capacity is not None and cfg.replay_capacity <= cfg.sac.batch_size:
        raise ConfigError("--replay-capacity must exceed --sac.batch-size")
    if not 0.0 < cfg.sac.discount < 1.0:
        raise ConfigError(f"--sac.discount must be in (0, 1), got {cfg.sac.discount}")
    resolve_device(cfg.device)


def run_dir_of(cfg: TrainConfig) -> Path:
    return cfg.run_dir if cfg.run_dir is not None else cfg.default_run_dir()


def check_resumable(run_dir: Path, cfg: TrainConfig) -> None:
    """A checkpoint of a different run in the same directory is refused, not overwritten."""
    stored = run_dir / "config.json"
    if cfg.fresh or not (run_dir / "checkpoint.pt").exists() or not stored.exists():
        return
    old = json.loads(stored.read_text())
    new = to_jsonable(cfg)
    for key in ("method", "seed"):
        if old.get(key) != new.get(key):
            raise ConfigError(
                f"{run_dir} holds a run with {key}={old.get(key)!r}; "
                "use --fresh or another --run-dir"
            )
    if old["env"]["name"] != cfg.env.name:
        raise ConfigError(
            f"{run_dir} holds a run of {old['env']['name']!r}; use --fresh or another --run-dir"
        )


def prepare(cfg: TrainConfig) -> Path:
    """Validate, probe the judge and the run directory: all before any compute."""
    validate(cfg)
    if cfg.uses_frames:
        from goalladder.judges.factory import probe_judge

        probe_judge(cfg.judge)
    run_dir = prepare_run_dir(run_dir_of(cfg))
    check_resumable(run_dir, cfg)
    return run_dir


def build_reward_source(cfg: TrainConfig, run_dir: Path, device: torch.device) -> RewardSource:
    if cfg.method == "oracle":
        return OracleReward()
    from goalladder.judges.factory import build_judge_pool
    from goalladder.method.goalladder import GoalLadderReward

    method_cfg = replace(cfg.goalladder, greedy=cfg.goalladder.greedy or cfg.method == "greedy")
    if cfg.judge.teacher.progress_scale is None:
        cfg.judge.teacher.progress_scale = ENV_SPECS[cfg.env.name].progress_scale
    pool = build_judge_pool(cfg.judge, run_dir=run_dir, seed=cfg.seed)
    return GoalLadderReward(
        method_cfg,
        frame_size=cfg.env.frame_size,
        instruction=instruction_of(cfg),
        pool=pool,
        device=device,
        seed=cfg.seed,
        picture_dir=run_dir / "goals",
    )


def make_env_of(cfg: TrainConfig) -> gym.Env:
    e = cfg.env
    return make_env(
        e.name,
        seed=cfg.seed,
        frame_size=e.frame_size,
        camera=e.camera,
        randomize_layout=e.randomize_layout,
        start_noise=e.start_noise,
        fast_render=e.fast_render,
    )


def space_dim(space: gym.Space) -> int:
    assert space.shape is not None
    return int(np.prod(space.shape))


def build_trainer(cfg: TrainConfig, run_dir: Path) -> Trainer:
    if cfg.torch_threads:
        torch.set_num_threads(cfg.torch_threads)
    torch.manual_seed(cfg.seed)
    np.random.seed(cfg.seed)
    device = resolve_device(cfg.device)
    env = make_env_of(cfg)
    eval_env = make_env_of(cfg)
    reward_source = build_reward_source(cfg, run_dir, device)
    agent = SAC(
        space_dim(env.observation_space),
        space_dim(env.action_space),
        cfg.sac,
        device,
    )
    if reward_source.learned and ENV_SPECS[cfg.env.name].terminates:
        if cfg.goalladder.terminal_rule == "fixed-length":
            env = ContinuePastTerminal(env)
        else:
            agent.absorbing_terminals = True
    capacity = cfg.replay_capacity or (
        min(cfg.steps, cfg.goalladder.frame_capacity) if reward_source.needs_frames else cfg.steps
    )
    size = cfg.env.frame_size
    replay = ReplayBuffer(
        capacity,
        space_dim(env.observation_space),
        space_dim(env.action_space),
        device=device,
        frame_shape=(size, size, 3) if reward_source.needs_frames else None,
        frame_path=run_dir / "frames.u8" if reward_source.needs_frames else None,
        latent_dim=reward_source.latent_dim,
    )
    success_rule = success_rule_of(cfg.env.name)
    return Trainer(
        cfg,
        env=env,
        eval_env=eval_env,
        agent=agent,
        replay=replay,
        reward_source=reward_source,
        run_dir=run_dir,
        device=device,
        success_rule=success_rule,
    )


def run_training(cfg: TrainConfig, run_dir: Path | None = None) -> dict[str, Any]:
    """Train (or resume) the run ``cfg`` describes; returns its summary."""
    run_dir = run_dir if run_dir is not None else prepare(cfg)
    if cfg.fresh:
        clear_run(run_dir)
    checkpoint = load_checkpoint(run_dir)
    trainer = build_trainer(cfg, run_dir)
    try:
        if checkpoint is not None:
            try:
                trainer.load_state_dict(checkpoint)
            except ValueError as error:  # e.g. a replay capacity the stored ring cannot take
                raise ConfigError(f"cannot resume {run_dir}: {error}") from None
        write_run_metadata(run_dir, cfg)
        logger = MetricsLogger(run_dir, resume_step=trainer.step)
        try:
            summary = trainer.train(logger)
            trainer.write_summary()
        finally:
            logger.close()
    finally:
        trainer.reward.close()
        trainer.env.close()
        trainer.eval_env.close()
    return summary
