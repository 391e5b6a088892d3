"""The one wrapper every task goes through: the contract the trainer relies on.

A task's core env (own CartPole, gymnasium's MountainCar, a Metaworld task) renders its
own frames and knows its ground truth through `measure()`; `TaskWrapper` turns that into
the uniform surface: float32 observations and `info["success"]`, `info["progress"]` after
every reset and step.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, SupportsFloat

import gymnasium as gym
import numpy as np
from gymnasium.spaces import Box

if TYPE_CHECKING:
    from goalladder.envs.registry import EnvSpec

MIN_FRAME_SIZE = 32
MAX_FRAME_SIZE = 512


def check_frame_size(frame_size: int) -> None:
    """The one rule for frame sizes (renderers, the VAE's stride-2 layers, the command line):
    square frames whose side is a power of two in [32, 512]."""
    if not (MIN_FRAME_SIZE <= frame_size <= MAX_FRAME_SIZE and frame_size & (frame_size - 1) == 0):
        raise ValueError(
            f"frame_size must be a power of two in [{MIN_FRAME_SIZE}, {MAX_FRAME_SIZE}], "
            f"got {frame_size}"
        )


@dataclass(frozen=True)
class Measurement:
    """Ground truth of the state just reached."""

    success: bool
    progress: float  # higher is closer to done


class ContinuePastTerminal(gym.Wrapper):
    """Fixed-length episodes for learned rewards: a true terminal is reported as a plain step
    (``info["env_terminated"]`` keeps it) and the episode runs on to its time limit."""

    def step(self, action: Any) -> Any:
        obs, reward, terminated, truncated, info = self.env.step(action)
        info["env_terminated"] = terminated
        return obs, reward, False, truncated, info


class TaskWrapper(gym.Wrapper[np.ndarray, np.ndarray, Any, Any]):
    """Adds `success` and `progress` to `info` and casts observations to float32.

    The wrapped env must have a `measure() -> Measurement` method describing its current
    state and a `render()` returning the frame. `task` holds the task's `EnvSpec`.
    """

    def __init__(self, env: gym.Env, task: EnvSpec) -> None:
        super().__init__(env)
        self.task = task
        space = env.observation_space
        assert isinstance(space, Box)
        self.observation_space = Box(
            space.low.astype(np.float32), space.high.astype(np.float32), dtype=np.float32
        )
        self._measure = env.measure  # type: ignore[attr-defined]

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        obs, info = self.env.reset(seed=seed, options=options)
        return self._observe(obs, info)

    def step(self, action: Any) -> tuple[np.ndarray, SupportsFloat, bool, bool, dict[str, Any]]:
        obs, reward, terminated, truncated, info = self.env.step(action)
        obs, info = self._observe(obs, info)
        return obs, float(reward), bool(terminated), bool(truncated), info

    def _observe(self, obs: Any, info: dict[str, Any]) -> tuple[np.ndarray, dict[str, Any]]:
        measurement: Measurement = self._measure()
        info = dict(info)
        info["success"] = measurement.success
        info["progress"] = measurement.progress
        return np.asarray(obs, dtype=np.float32), info
