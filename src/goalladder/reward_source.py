"""What every method supplies to the trainer: the reward of the transitions it stores.

Methods differ only here. The oracle passes the environment's reward through; GoalLadder
rewards closeness to its top-rated goal and relabels the replay when the target changes.
The trainer calls these hooks at fixed points of its loop and knows nothing else of them.
"""

from __future__ import annotations

from typing import Any, Protocol

import numpy as np

from goalladder.rl.replay import ReplayBuffer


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

    def state_dict(self) -> dict[str, Any]: ...

    def load_state_dict(self, state: dict[str, Any]) -> None: ...

    def close(self) -> None: ...
