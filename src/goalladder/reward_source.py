"""What every method supplies to the trainer: the reward of the transitions it stores.

Methods differ only here. The oracle passes the environment's reward through; GoalLadder
rewards closeness to its top-rated goal and relabels the replay when the target changes.
The trainer calls these hooks at fixed points of its loop and knows nothing else of them.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from pathlib import Path
from typing import TYPE_CHECKING, Any, Protocol

import numpy as np
import torch

from goalladder.rl.replay import ReplayBuffer

if TYPE_CHECKING:
    from goalladder.config import TrainConfig
    from goalladder.envs.registry import EnvSpec
    from goalladder.judges.pool import JudgePool


class RewardSource(Protocol):
    needs_frames: bool
    """Whether the trainer must render and store a frame per transition."""
    latent_dim: int
    """Width of the per-transition latent the replay keeps (0: none)."""
    learned: bool
    """True for rewards that are not the environment's (the terminal rule applies)."""

    def reward_of_new(
        self, env_reward: float, frame: np.ndarray | None
    ) -> tuple[float, np.ndarray | None]:
        """Reward to store for the transition just taken, and its latent (or None)."""
        ...

    def on_episode_end(self, replay: ReplayBuffer, indices: np.ndarray) -> None:
        """An episode finished; ``indices`` are its transitions in the replay."""
        ...

    def after_step(self, step: int, replay: ReplayBuffer) -> dict[str, float]:
        """Periodic work after env step ``step`` (1-based): feedback, reward updates.
        Returns timings in seconds by phase (e.g. ``{"vae": 0.01}``)."""
        ...

    def metrics(self) -> dict[str, float]:
        """Values for the log line."""
        ...

    def finish(self) -> None:
        """The run reached its last step (before its final checkpoint and summary): count
        what the judge answered that the run will not use, so its totals are complete."""
        ...

    def state_dict(self) -> dict[str, Any]: ...

    def load_state_dict(self, state: dict[str, Any]) -> None: ...

    def close(self) -> None: ...


@dataclass(frozen=True)
class Parts:
    """What a method's builder is handed to make its reward source (see methods.py)."""

    cfg: TrainConfig
    """The run's whole configuration; the method's own settings are one field of it."""
    run_dir: Path
    device: torch.device
    instruction: str
    """The run's language instruction (the task's default when none was given)."""
    env: EnvSpec

    @property
    def frame_size(self) -> int:
        return self.cfg.env.frame_size

    @property
    def seed(self) -> int:
        return self.cfg.seed

    def judge_pool(self) -> JudgePool:
        """The judge stack of ``cfg.judge`` (cache, limits, budget) behind a pool."""
        from goalladder.judges.factory import build_judge_pool

        judge = self.cfg.judge
        if judge.teacher.progress_scale is None:
            # A copy: the run's config keeps None ("the task's scale"), the same for all tasks.
            scale = self.env.progress_scale_of(self.cfg.env.progress)
            teacher = replace(judge.teacher, progress_scale=scale)
            judge = replace(judge, teacher=teacher)
        return build_judge_pool(judge, run_dir=self.run_dir, seed=self.cfg.seed)
