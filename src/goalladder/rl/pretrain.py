"""PEBBLE's unsupervised pre-training reward: state entropy by k-nearest neighbours.

The intrinsic reward of a transition is the distance from its next state to the k-th nearest
stored state, divided by a running standard deviation so its scale stays put while the
buffer grows. PEBBLE resets the critic when this phase ends.
"""

from __future__ import annotations

import torch
from torch import Tensor


def knn_distance(points: Tensor, reference: Tensor, k: int, chunk: int = 10_000) -> Tensor:
    """Distance from each of ``points`` (B, D) to its k-th nearest row of ``reference`` (N, D)."""
    nearest: list[Tensor] = []
    for start in range(0, reference.shape[0], chunk):
        d = torch.cdist(points, reference[start : start + chunk])
        nearest.append(d.topk(min(k + 1, d.shape[1]), dim=1, largest=False).values)
    # the k+1 smallest (the point itself is usually stored, at distance 0), merged over chunks
    merged = (
        torch.cat(nearest, dim=1)
        .topk(min(k + 1, sum(n.shape[1] for n in nearest)), dim=1, largest=False)
        .values
    )
    return merged[:, -1]


class RunningStd:
    """Running variance by Chan's parallel algorithm."""

    def __init__(self) -> None:
        self.mean = 0.0
        self.var = 1.0
        self.count = 1e-4

    def update(self, values: Tensor) -> None:
        batch_mean = float(values.mean())
        batch_var = float(values.var(unbiased=False))
        n = values.numel()
        delta = batch_mean - self.mean
        total = self.count + n
        self.mean += delta * n / total
        self.var = (
            self.var * self.count + batch_var * n + delta**2 * self.count * n / total
        ) / total
        self.count = total

    @property
    def std(self) -> float:
        return max(self.var, 1e-12) ** 0.5


def state_entropy_reward(next_obs: Tensor, stored_obs: Tensor, k: int, stats: RunningStd) -> Tensor:
    distance = knn_distance(next_obs, stored_obs, k)
    stats.update(distance)
    return (distance / stats.std).unsqueeze(-1)
