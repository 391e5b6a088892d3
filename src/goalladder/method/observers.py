"""What GoalLadder tells observers at each target update (diagnostics, pictures).

The method hands a :class:`TargetUpdate` to each :class:`TargetObserver` and reads nothing
back, so an observer may use ground truth for analysis without it reaching the reward.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np
import torch

from goalladder.method.goal_buffer import Candidate
from goalladder.method.goal_metric import GoalMetric


@dataclass
class TargetUpdate:
    """What a target update did, for observers (diagnostics, pictures); nothing in it is
    read back by the method."""

    step: int
    ranked: list[Candidate]
    rating_history: list[tuple[int, int, float]]
    """(step, uid, rating) after every rating change, oldest first."""
    target: Candidate
    previous_target: Candidate | None
    rewards_before: np.ndarray
    """The stored rewards before the relabel (n,)."""
    rewards: np.ndarray
    """The stored rewards after it (n,)."""
    progress: np.ndarray
    """Ground-truth progress of the stored transitions (n,), for analysis only."""
    distances: torch.Tensor
    """Distances of the stored frames to the new target (n,)."""
    previous_view: GoalMetric | None
    """The new target seen through the encoder that made ``stored_latents`` (VAE only)."""
    stored_latents: np.ndarray | None
    """The latents the replay held before the relabel re-encoded them (VAE only)."""
    relabel_s: float


class TargetObserver(Protocol):
    """Something told of every target update (the method never depends on it)."""

    def on_target_update(self, update: TargetUpdate) -> None: ...

    def metrics(self) -> dict[str, float]: ...

    def state_dict(self) -> dict[str, Any]: ...

    def load_state_dict(self, state: dict[str, Any]) -> None: ...
