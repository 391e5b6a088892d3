"""What "nearer the target" means: the features a frame is measured in, and the distance.

The paper measures the Euclidean distance from a frame's VAE latent to the top-rated goal's.
Two options beyond it, chosen with the reward probe (benchmarks/reward_probe.py), which found
the 64 px VAE latent to follow the robot arm far more than the task's object:

- ``PixelFeatures``: the frame's own pixels in [0, 1] (no VAE to train), or their means
  over a coarse grid of cells.
- ``GoalMetric(goals=k)`` with k > 1: the target is the consensus of the k top-rated goals.
  Its centre is their mean, and each feature is weighted by how well it separates them from
  the replay's frames, a Fisher ratio:

      w_f = (c_f - m_f)^2 / (var_goals_f + var_replay_f + eps),   d(x)^2 = sum_f w_f (x_f - c_f)^2

  where c is the goals' mean, m the replay's. What equally good goals disagree on (where the
  arm happens to be) counts little; what they share and ordinary frames lack (the open
  drawer, the pressed button) counts most. Nothing here reads ground truth: the goals are
  the judge's, the replay is the agent's. With k = 1 it is the paper's plain distance.
- ``GoalMetric.weigh_by_answers``: weights learned from the judge's decided comparisons
  instead (method/answer_metric.py).
- ``GoalMetric.push_past``: the centre moved past the target, away from the rung below it
  (``--goalladder.target-extrapolation``). Closeness to a frame is highest at that frame, so
  a frame that goes further (the drawer opened more than in the top goal) is paid less than
  the top goal; the ladder then climbs only as fast as exploration overshoots by chance.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch

from goalladder.method.answer_metric import fit_answer_weights
from goalladder.method.latent_reward import latent_distances
from goalladder.method.vae import FrameBatch


class PixelFeatures:
    """Frames (N, H, W, 3) uint8 -> their pixels in [0, 1], flat: every pixel (N, 3 H W), or
    with ``cells`` the pixels averaged over a cells x cells grid (N, 3 cells^2)."""

    def __init__(self, device: torch.device | str = "cpu", cells: int | None = None) -> None:
        if cells is not None and cells < 1:
            raise ValueError(f"cells must be at least 1, got {cells}")
        self.device = torch.device(device)
        self.cells = cells

    def __call__(self, frames: FrameBatch) -> torch.Tensor:
        x = torch.as_tensor(np.asarray(frames)).to(self.device)
        if self.cells is None:
            return x.reshape(len(x), -1).float().div_(255.0)
        x = x.permute(0, 3, 1, 2).float().div_(255.0)
        return torch.nn.functional.adaptive_avg_pool2d(x, self.cells).reshape(len(x), -1)


class GoalMetric:
    """Distances of features to the target of ``goals`` top-rated goals (see the module)."""

    def __init__(self, goals: int = 1, eps: float = 0.01) -> None:
        if goals < 1:
            raise ValueError(f"goals must be at least 1, got {goals}")
        self.goals = goals
        self.eps = eps
        self.center: torch.Tensor | None = None
        self.weights: torch.Tensor | None = None  # None: plain Euclidean

    @property
    def fitted(self) -> bool:
        return self.center is not None

    def fit(self, goal_features: torch.Tensor, replay_features: torch.Tensor | None) -> None:
        """``goal_features`` (k, F), target first; ``replay_features`` (n, F) a sample of the
        replay (needed only with several goals)."""
        if goal_features.ndim != 2 or len(goal_features) == 0:
            raise ValueError(f"need goal features (k, F), got {tuple(goal_features.shape)}")
        if len(goal_features) == 1:
            self.center, self.weights = goal_features[0].clone(), None
            return
        if replay_features is None or len(replay_features) < 2:
            raise ValueError("a consensus of several goals needs a sample of the replay")
        center = goal_features.mean(dim=0)
        spread = goal_features.var(dim=0, unbiased=False) + replay_features.var(dim=0)
        weights = (center - replay_features.mean(dim=0)).pow(2) / (spread + self.eps)
        self.center = center
        self.weights = weights / weights.mean().clamp_min(1e-12)  # mean 1: readable scale

    def weigh_by_answers(self, winners: torch.Tensor, losers: torch.Tensor) -> None:
        """Replace the weights with those the judge's answers bear out (features of the
        decided comparisons' winners and losers, (n, F) each; method/answer_metric.py)."""
        if self.center is None:
            raise RuntimeError("GoalMetric.fit must be called before weigh_by_answers")
        self.weights = fit_answer_weights(winners, losers, self.center.to(winners.device))

    def push_past(self, below: torch.Tensor, share: float) -> None:
        """Move the centre past the target, away from ``below`` (F,), the features of the rung
        below it, by ``share`` of their difference: c + share (c - below)."""
        if self.center is None:
            raise RuntimeError("GoalMetric.fit must be called before push_past")
        if below.shape != self.center.shape:
            raise ValueError(f"need features {tuple(self.center.shape)}, got {tuple(below.shape)}")
        self.center = self.center + share * (self.center - below.to(self.center.device))

    def distances(self, features: torch.Tensor) -> torch.Tensor:
        """(N,) distances of features (N, F) to the target."""
        if self.center is None:
            raise RuntimeError("GoalMetric.fit must be called before distances")
        center = self.center.to(features.device)
        if features.ndim != 2 or features.shape[1] != center.shape[0]:
            raise ValueError(f"need features (N, {center.shape[0]}), got {tuple(features.shape)}")
        if self.weights is None:
            return latent_distances(features, center)
        return ((features - center).pow(2) * self.weights.to(features.device)).sum(dim=1).sqrt()

    def state_dict(self) -> dict[str, Any]:
        return {
            "goals": self.goals,
            "eps": self.eps,
            "center": self.center,
            "weights": self.weights,
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.goals, self.eps = int(state["goals"]), float(state["eps"])
        self.center, self.weights = state["center"], state["weights"]
