"""The Python API, for notebooks and scripts::

    import goalladder

    cfg = goalladder.default_config("cartpole", "goalladder", "debug")
    cfg.steps = 600
    result = goalladder.train(cfg)          # a run directory, resumed if it exists
    policy = goalladder.load_policy(result.run_dir)
    action = policy(observation)            # deterministic: the actor's mean action

`load_run(run_dir)` gives a run's config and latest checkpoint (replay, agent, goal buffer)
for analysis; the benchmarks read finished runs through it.

`load_policy` reads only ``policy.pt`` (the actor's weights, written beside every
checkpoint) with ``torch.load(weights_only=True)``: no replay, no reward source, no code
from the file is run.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch

from goalladder.config import TrainConfig, read_run_config
from goalladder.envs.registry import Progress
from goalladder.errors import ConfigError
from goalladder.rl.sac import Actor
from goalladder.runs import POLICY, CheckpointError, load_checkpoint


@dataclass
class RunResult:
    run_dir: Path
    summary: dict[str, Any]

    @property
    def final_success(self) -> float | None:
        return self.summary.get("final_eval_success")

    @property
    def best_success(self) -> float | None:
        return self.summary.get("best_eval_success")


def train(config: TrainConfig) -> RunResult:
    """Train (or resume) the run ``config`` describes. Bad input raises ConfigError (or the
    judge's JudgeSetupError) before any compute."""
    from goalladder.preflight import prepare
    from goalladder.runner import run_training

    run_dir = prepare(config)
    return RunResult(run_dir, run_training(config, run_dir))


class Policy:
    """A trained actor as a function of the state: obs (obs_dim,) or (B, obs_dim) -> action."""

    def __init__(self, actor: Actor, device: torch.device) -> None:
        self.actor = actor.eval()
        self.device = device

    @torch.inference_mode()
    def __call__(self, obs: np.ndarray) -> np.ndarray:
        x = torch.as_tensor(np.asarray(obs, dtype=np.float32), device=self.device)
        mean, _ = self.actor(x.unsqueeze(0) if x.dim() == 1 else x)
        action = torch.tanh(mean).cpu().numpy()
        return action[0] if x.dim() == 1 else action


def load_run(
    run_dir: Path | str, progress: Progress | None = None
) -> tuple[TrainConfig, dict[str, Any]]:
    """A run's resolved config and the checkpoint a rerun would resume from. What is not a
    run (no config.json or checkpoint, or a damaged one) raises ConfigError with one line, as
    does, given `progress`, a run whose replay stores progress of another kind (a diagnostic
    that reads the object's distance from it cannot read a shaped run's)."""
    run_dir = Path(run_dir)
    missing = ConfigError(f"{run_dir} holds no run (config.json and a checkpoint)")
    if not (run_dir / "config.json").exists():
        raise missing
    cfg = read_run_config(run_dir)[0]  # before the checkpoint, the larger read
    if progress is not None and cfg.env.progress != progress:
        raise ConfigError(
            f"{run_dir}: its replay stores {cfg.env.progress} progress (--env.progress); "
            f"this reads {progress} progress only"
        )
    try:
        state = load_checkpoint(run_dir, quiet=True)
    except CheckpointError as error:
        raise ConfigError(str(error)) from None
    if state is None:
        raise missing
    return cfg, state


def load_policy(run_dir: Path | str, device: str = "cpu") -> Policy:
    run_dir = Path(run_dir)
    path, config_path = run_dir / POLICY, run_dir / "config.json"
    if not path.exists() or not config_path.exists():
        raise ConfigError(f"{run_dir} holds no policy (config.json and {POLICY})")
    cfg = read_run_config(run_dir)[0]
    try:
        saved = torch.load(path, map_location=device, weights_only=True)
        actor = Actor(int(saved["obs_dim"]), int(saved["act_dim"]), cfg.sac)
        actor.load_state_dict(saved["actor"])
    except Exception as error:  # a foreign or damaged file: one line, no traceback
        raise ConfigError(f"cannot load {path}: {str(error).splitlines()[0]}") from None
    return Policy(actor.to(device), torch.device(device))
