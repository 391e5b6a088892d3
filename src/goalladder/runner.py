"""Turn a configuration into a trainer with its parts, check it first, and run it."""

from __future__ import annotations

import importlib.util
import json
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import torch

from goalladder.config import TrainConfig
from goalladder.envs import ENV_SPECS, make_env
from goalladder.envs.wrappers import ContinuePastTerminal, check_frame_size
from goalladder.errors import ConfigError
from goalladder.learned import changed_settings
from goalladder.methods import method_spec
from goalladder.monitor import MetricsLogger, WandbSettings
from goalladder.reward_source import Parts, RewardSource
from goalladder.rl.replay import ReplayBuffer
from goalladder.rl.sac import SAC
from goalladder.runs import (
    RunDirError,
    clear_run,
    has_checkpoint,
    load_checkpoint,
    lock_run_dir,
    prepare_run_dir,
    to_jsonable,
    unlock_run_dir,
    write_run_metadata,
)
from goalladder.trainer import Trainer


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
    method = method_spec(cfg.method)
    if method.uses_frames:
        try:
            check_frame_size(cfg.env.frame_size)
        except ValueError as error:
            raise ConfigError(f"--env.{error}".replace("frame_size", "frame-size")) from None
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
    if method.uses_frames:
        positive["reward.frame-capacity"] = cfg.reward.frame_capacity
    for name, value in positive.items():
        if value <= 0:
            raise ConfigError(f"--{name} must be positive, got {value}")
    if method.check is not None:
        method.check(cfg)
    if not 0.0 <= cfg.exploration_bonus < float("inf"):
        raise ConfigError(f"--exploration-bonus must be >= 0, got {cfg.exploration_bonus}")
    if cfg.wandb and importlib.util.find_spec("wandb") is None:
        raise ConfigError("--wandb needs the wandb package: pip install wandb")
    if cfg.seed < 0:
        raise ConfigError(f"--seed must be >= 0, got {cfg.seed}")
    if cfg.seed_steps < 0 or cfg.pretrain_steps < 0:
        raise ConfigError("--seed-steps and --pretrain-steps must be >= 0")
    if cfg.replay_capacity is not None and cfg.replay_capacity <= cfg.sac.batch_size:
        raise ConfigError("--replay-capacity must exceed --sac.batch-size")
    if not 0.0 < cfg.sac.discount < 1.0:
        raise ConfigError(f"--sac.discount must be in (0, 1), got {cfg.sac.discount}")
    resolve_device(cfg.device)


def run_dir_of(cfg: TrainConfig) -> Path:
    return cfg.run_dir if cfg.run_dir is not None else cfg.default_run_dir()


# What a rerun may change in a run it resumes: its length, and with it the replay's capacity
# (which follows the length by default; the replay refuses a capacity its ring cannot take).
RESUMABLE_CHANGES = frozenset({"steps", "replay_capacity"})


def check_resumable(run_dir: Path, cfg: TrainConfig) -> None:
    """A checkpoint of a different run in the same directory is refused, not overwritten."""
    stored = run_dir / "config.json"
    if cfg.fresh or not has_checkpoint(run_dir) or not stored.exists():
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
    # Resuming with other settings would mix two configurations in one run; only its length
    # may change (extending a run). Settings are read as the report reads them (older
    # config.json files against today's schema; where it writes or how fast: not compared).
    changed = changed_settings(old, new, allowed=RESUMABLE_CHANGES)
    if changed:
        shown = ", ".join(f"{n}: {a!r} -> {b!r}" for n, a, b in changed[:3])
        more = f" and {len(changed) - 3} more" if len(changed) > 3 else ""
        raise ConfigError(
            f"{run_dir} holds a run with other settings ({shown}{more}); rerun it with its "
            "own settings, or use --fresh or another --run-dir"
        )


def prepare(cfg: TrainConfig) -> Path:
    """Validate, probe the judge and the run directory: all before any compute."""
    validate(cfg)
    if method_spec(cfg.method).uses_judge:
        from goalladder.judges.factory import probe_judge

        probe_judge(cfg.judge)
    run_dir = run_dir_of(cfg)
    check_resumable(run_dir, cfg)  # before the lock file: a refused directory gets nothing
    prepare_run_dir(run_dir)
    lock_run_dir(run_dir)
    return run_dir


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
