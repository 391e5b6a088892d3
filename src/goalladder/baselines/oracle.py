"""The paper's "Oracle" baseline: train on the environment's ground-truth reward."""

from __future__ import annotations

from typing import Any

import numpy as np

from goalladder.rl.replay import ReplayBuffer


class OracleReward:
    needs_frames = False
    latent_dim = 0
    learned = False

    def reward_of_new(
        self, env_reward: float, frame: np.ndarray | None
    ) -> tuple[float, np.ndarray | None]:
        return env_reward, None

    def on_episode_end(self, replay: ReplayBuffer, indices: np.ndarray) -> None:
        pass

    def after_step(self, step: int, replay: ReplayBuffer) -> dict[str, float]:
        return {}

    def metrics(self) -> dict[str, float]:
        return {}

    def state_dict(self) -> dict[str, Any]:
        return {}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        pass

    def finish(self) -> None:
        pass  # no judge

    def close(self) -> None:
        pass
