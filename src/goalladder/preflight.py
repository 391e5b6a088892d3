"""Every check of a run that needs no compute, and the run directory made ready for it.

Bad input must be answered with one line before anything is built: this module, like the
configuration and the method registry it reads, loads neither torch nor an environment, so
`goalladder train` with a bad option answers in about a second.
"""

from __future__ import annotations

import importlib.util
import json
from pathlib import Path

from goalladder.config import TrainConfig
from goalladder.envs.registry import ENV_SPECS
from goalladder.envs.wrappers import check_frame_size
from goalladder.errors import ConfigError
from goalladder.learned import changed_settings
from goalladder.methods import method_spec
from goalladder.runs import (
    has_checkpoint,
    lock_run_dir,
    prepare_run_dir,
    to_jsonable,
)


def check_device(name: str) -> None:
    """A CUDA device asked for must be visible (torch is loaded only to look)."""
    if name == "cuda":
        import torch

        if not torch.cuda.is_available():
            raise ConfigError("--device cuda was asked for but no CUDA device is visible")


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
    try:
        ENV_SPECS[cfg.env.name].check_progress(cfg.env.progress)
    except ValueError as error:
        raise ConfigError(f"--env.{error}") from None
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
    if cfg.exploration_bonus_scale != "novelty" and cfg.exploration_bonus == 0:
        raise ConfigError("--exploration-bonus-scale needs --exploration-bonus > 0")
    if cfg.exploration_bonus_until != 0:
        if cfg.exploration_bonus == 0:
            raise ConfigError("--exploration-bonus-until needs --exploration-bonus > 0")
        if cfg.exploration_bonus_until <= cfg.reward_starts:
            raise ConfigError(
                "--exploration-bonus-until must be after the pre-training"
                f" (step {cfg.reward_starts}), got {cfg.exploration_bonus_until}"
            )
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
    check_device(cfg.device)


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
