"""Reward from the distance to the target goal in the VAE's latent space (paper 3.2.3, A.3).

The paper's reward is -||psi(o) - psi(o*)||. In practice it min-max normalises the distance to
[0, 1] (nearer is higher) and raises it to the power gamma = 20, so that the reward's scale does
not drift as the VAE keeps training, and reward concentrates near the target.
"""

from __future__ import annotations

import torch


def latent_distances(latents: torch.Tensor, goal: torch.Tensor) -> torch.Tensor:
    """Euclidean distances (N,) of latents (N, D) to one goal latent (D,)."""
    if goal.ndim != 1 or latents.ndim != 2 or latents.shape[1] != goal.shape[0]:
        raise ValueError(f"need latents (N, D) and goal (D,), got {latents.shape}, {goal.shape}")
    return torch.linalg.vector_norm(latents - goal, dim=1)


class LatentReward:
    """r = ((d_max - d) / (d_max - d_min)).clamp(0, 1) ** gamma, in [0, 1], non-increasing in d.

    ``fit`` takes d_min and d_max from the distances of the whole replay when it is relabelled;
    between relabels, new transitions use the same bounds (clamped), so rewards stay comparable
    with the stored ones. If every distance is equal, every reward is 1.
    """

    def __init__(self, gamma: float = 20.0) -> None:
        if gamma <= 0:
            raise ValueError(f"gamma must be positive, got {gamma}")
        self.gamma = gamma
        self.d_min: float | None = None
        self.d_max: float | None = None

    @property
    def fitted(self) -> bool:
        return self.d_min is not None

    def fit(self, distances: torch.Tensor) -> None:
        if distances.numel() == 0:
            raise ValueError("cannot fit the reward bounds on no distances")
        self.d_min = float(distances.min())
        self.d_max = float(distances.max())

    def __call__(self, distances: torch.Tensor) -> torch.Tensor:
        if self.d_min is None or self.d_max is None:
            raise RuntimeError("LatentReward.fit must be called before computing rewards")
        span = self.d_max - self.d_min
        if span <= 0.0:
            return torch.ones_like(distances)
        closeness = ((self.d_max - distances) / span).clamp(0.0, 1.0)
        return closeness**self.gamma

    def state_dict(self) -> dict[str, float | None]:
        return {"gamma": self.gamma, "d_min": self.d_min, "d_max": self.d_max}

    def load_state_dict(self, state: dict[str, float | None]) -> None:
        gamma, d_min, d_max = state["gamma"], state["d_min"], state["d_max"]
        if gamma is None:
            raise ValueError("state has no gamma")
        self.gamma = float(gamma)
        self.d_min = None if d_min is None else float(d_min)
        self.d_max = None if d_max is None else float(d_max)
