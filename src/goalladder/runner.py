"""Turn a configuration into a trainer with its parts and run it (checked first by
``goalladder.preflight``)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import torch

from goalladder.config import TrainConfig
from goalladder.envs import ENV_SPECS, make_env
from goalladder.envs.wrappers import ContinuePastTerminal
from goalladder.errors import ConfigError
from goalladder.methods import method_spec
from goalladder.monitor import MetricsLogger, WandbSettings
from goalladder.preflight import check_device, prepare
from goalladder.reward_source import Parts, RewardSource
from goalladder.rl.replay import ReplayBuffer
from goalladder.rl.sac import SAC
from goalladder.runs import (
    RunDirError,
    clear_run,
    load_checkpoint,
    to_jsonable,
    unlock_run_dir,
    write_run_metadata,
)
from goalladder.trainer import Trainer


def resolve_device(name: str) -> torch.device:
    check_device(name)
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    return torch.device(name)


def instruction_of(cfg: TrainConfig) -> str:
    return cfg.instruction if cfg.instruction is not None else ENV_SPECS[cfg.env.name].instruction


def build_reward_source(cfg: TrainConfig, run_dir: Path, device: torch.device) -> RewardSource:
    parts = Parts(
        cfg=cfg,
        run_dir=run_dir,
        device=device,
        instruction=instruction_of(cfg),
        env=ENV_SPECS[cfg.env.name],
    )
    return method_spec(cfg.method).build(parts)


def make_env_of(cfg: TrainConfig, frame_size: int | None = None) -> gym.Env:
    e = cfg.env
    return make_env(
        e.name,
        seed=cfg.seed,
        frame_size=frame_size or e.frame_size,
        camera=e.camera,
        randomize_layout=e.randomize_layout,
        start_noise=e.start_noise,
        fast_render=e.fast_render,
        progress=e.progress,
    )


def space_dim(space: gym.Space) -> int:
    assert space.shape is not None
    return int(np.prod(space.shape))


def build_agent(cfg: TrainConfig, env: gym.Env, device: torch.device) -> SAC:
    return SAC(space_dim(env.observation_space), space_dim(env.action_space), cfg.sac, device)


def build_trainer(cfg: TrainConfig, run_dir: Path) -> Trainer:
    if cfg.torch_threads:
        torch.set_num_threads(cfg.torch_threads)
    torch.manual_seed(cfg.seed)
    np.random.seed(cfg.seed)
    device = resolve_device(cfg.device)
    env = make_env_of(cfg)
    eval_env = make_env_of(cfg)
    reward_source = build_reward_source(cfg, run_dir, device)
    agent = build_agent(cfg, env, device)
    if reward_source.learned and ENV_SPECS[cfg.env.name].terminates:
        if cfg.reward.terminal_rule == "fixed-length":
            env = ContinuePastTerminal(env)
        else:
            agent.absorbing_terminals = True
    capacity = cfg.replay_capacity or (
        min(cfg.steps, cfg.reward.frame_capacity) if reward_source.needs_frames else cfg.steps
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
    success_rule = ENV_SPECS[cfg.env.name].success_rule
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
    try:
        return _train(cfg, run_dir)
    finally:
        unlock_run_dir(run_dir)


def _train(cfg: TrainConfig, run_dir: Path) -> dict[str, Any]:
    if cfg.fresh:
        clear_run(run_dir)
    checkpoint = load_checkpoint(run_dir)
    try:
        trainer = build_trainer(cfg, run_dir)
    except OSError as error:  # the frames file: reserved in full before any compute
        raise RunDirError(
            f"run directory {run_dir} has no room: {error.strerror or error}"
        ) from None
    try:
        if checkpoint is not None:
            try:
                trainer.load_state_dict(checkpoint)
            except ValueError as error:  # e.g. a replay capacity the stored ring cannot take
                raise ConfigError(f"cannot resume {run_dir}: {error}") from None
        write_run_metadata(run_dir, cfg)
        wandb = (
            WandbSettings(
                cfg.wandb_project,
                f"{cfg.env.name}/{cfg.method}/seed{cfg.seed}",
                to_jsonable(cfg),
            )
            if cfg.wandb
            else None
        )
        logger = MetricsLogger(run_dir, resume_step=trainer.step, wandb=wandb)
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
