"""Reward from the distance to the target goal in the VAE's latent space (paper 3.2.3, A.3).

The paper's reward is -||psi(o) - psi(o*)||. In practice it min-max normalises the distance to
[0, 1] (nearer is higher) and raises it to the power gamma = 20, so that the reward's scale does
not drift as the VAE keeps training, and reward concentrates near the target.

Min-max bounds come from the two extreme frames, so the bulk of the closeness depends on where
the other frames sit between them, which moves as the encoder is refreshed: with gamma = 20
the mean reward over drawer-close's replay fell from 0.04-0.1 at 5k steps to 0.0001-0.0009 by
30k (benchmarks/notes/reward.md, "What reward the agent saw"). The ``rank`` normalisation
instead takes the closeness of a distance as the share of the replay's frames that are at
least as far from the target: it depends only on the order of the distances, so a refreshed
encoder changes which frames are near, never the reward's scale (its mean over the replay is
1/(gamma + 1)).
"""

from __future__ import annotations

from typing import Literal

import torch

Normalisation = Literal["min-max", "rank"]


def latent_distances(latents: torch.Tensor, goal: torch.Tensor) -> torch.Tensor:
    """Euclidean distances (N,) of latents (N, D) to one goal latent (D,)."""
    if goal.ndim != 1 or latents.ndim != 2 or latents.shape[1] != goal.shape[0]:
        raise ValueError(f"need latents (N, D) and goal (D,), got {latents.shape}, {goal.shape}")
    return torch.linalg.vector_norm(latents - goal, dim=1)


class LatentReward:
    """r = closeness(d) ** gamma, in [0, 1], non-increasing in d.

    min-max: closeness = ((d_max - d) / (d_max - d_min)).clamp(0, 1); rank: closeness = the
    share of the fitted distances >= d. ``fit`` takes the bounds (or the sorted distances)
    from the whole replay when it is relabelled; between relabels, new transitions are scored
    against the same fit, so rewards stay comparable with the stored ones. If every distance
    is equal, every reward is 1 (min-max).
    """

    def __init__(self, gamma: float = 20.0, normalisation: Normalisation = "min-max") -> None:
        if gamma <= 0:
            raise ValueError(f"gamma must be positive, got {gamma}")
        if normalisation not in ("min-max", "rank"):
            raise ValueError(f"normalisation must be min-max or rank, got {normalisation!r}")
        self.gamma = gamma
        self.normalisation: Normalisation = normalisation
        self.d_min: float | None = None
        self.d_max: float | None = None
        self.sorted_distances: torch.Tensor | None = None  # rank only

    @property
    def fitted(self) -> bool:
        return self.d_min is not None

    def fit(self, distances: torch.Tensor) -> None:
        if distances.numel() == 0:
            raise ValueError("cannot fit the reward bounds on no distances")
        self.d_min = float(distances.min())
        self.d_max = float(distances.max())
        if self.normalisation == "rank":
            self.sorted_distances = distances.detach().flatten().float().sort().values

    def __call__(self, distances: torch.Tensor) -> torch.Tensor:
        if self.d_min is None or self.d_max is None:
            raise RuntimeError("LatentReward.fit must be called before computing rewards")
        if self.normalisation == "rank":
            assert self.sorted_distances is not None
            reference = self.sorted_distances.to(distances.device)
            nearer = torch.searchsorted(reference, distances.float().contiguous(), side="left")
            closeness = (len(reference) - nearer).to(distances.dtype) / len(reference)
            return closeness**self.gamma
        span = self.d_max - self.d_min
        if span <= 0.0:
            return torch.ones_like(distances)
        closeness = ((self.d_max - distances) / span).clamp(0.0, 1.0)
        return closeness**self.gamma

    def state_dict(self) -> dict[str, object]:
        return {
            "gamma": self.gamma,
            "normalisation": self.normalisation,
            "d_min": self.d_min,
            "d_max": self.d_max,
            "sorted_distances": self.sorted_distances,
        }

    def load_state_dict(self, state: dict) -> None:
        gamma, d_min, d_max = state["gamma"], state["d_min"], state["d_max"]
        if gamma is None:
            raise ValueError("state has no gamma")
        self.gamma = float(gamma)
        self.normalisation = state.get("normalisation", "min-max")
        self.d_min = None if d_min is None else float(d_min)
        self.d_max = None if d_max is None else float(d_max)
        self.sorted_distances = state.get("sorted_distances")
