"""PEBBLE's unsupervised pre-training reward: state entropy by k-nearest neighbours.

The intrinsic reward of a transition is the distance from its next state to the k-th nearest
stored state, divided by a running standard deviation so its scale stays put while the
buffer grows. PEBBLE resets the critic when this phase ends.

Beyond PEBBLE, the distance can be measured per dimension: each dimension of the state divided
by its spread over the stored states. Raw distances are ruled by the dimensions that move the
most (on Metaworld the hand, ~0.15 m); the task's object barely moves by chance (~1 mm), so
moving it is hardly novel. Scaled, a millimetre of the object counts as much as the hand's
usual sweep, and touching the object becomes what exploration looks for.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Literal

import torch
from torch import Tensor

if TYPE_CHECKING:
    from goalladder.config import TrainConfig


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


# Spread below which a dimension's scale stops shrinking (in the state's units, metres on
# Metaworld): a dimension that never moved adds nothing, and simulator jitter (~1e-5) stays
# small beside a millimetre of real motion.
DIMENSION_SPREAD_FLOOR = 1e-3


def per_dimension_scale(stored_obs: Tensor) -> Tensor:
    """Each dimension's standard deviation over the stored states, floored. (Written out:
    `Tensor.std(dim=0)` over the rows of a (10k, 39) tensor takes 4x as long.)"""
    spread = (stored_obs - stored_obs.mean(dim=0)).square().mean(dim=0).sqrt()
    return spread.clamp_min(DIMENSION_SPREAD_FLOOR)


def state_entropy_reward(
    next_obs: Tensor, stored_obs: Tensor, k: int, stats: RunningStd, per_dimension: bool = False
) -> Tensor:
    if per_dimension:
        scale = per_dimension_scale(stored_obs)
        next_obs, stored_obs = next_obs / scale, stored_obs / scale
    distance = knn_distance(next_obs, stored_obs, k)
    stats.update(distance)
    return (distance / stats.std).unsqueeze(-1)


def scaled_bonus(
    novelty: Tensor, reward: Tensor, weight: float, unit: Literal["novelty", "reward"]
) -> Tensor:
    """The exploration bonus: `weight` times the novelty, in its running-std unit (`novelty`)
    or rescaled so its batch mean is the reward's mean magnitude (`reward`): the weight then
    says how much the bonus counts beside the reward on any task (the running-std unit paid
    five times the learned reward's mean on window-open, a twentieth of it on drawer-open)."""
    if unit == "reward":
        novelty = novelty * (reward.abs().mean() / novelty.mean().clamp_min(1e-12))
    return weight * novelty


def bonus_weight(cfg: TrainConfig, step: int) -> float:
    """The exploration bonus's weight at `step`: `cfg.exploration_bonus`, falling linearly
    from the end of the pre-training to zero at `cfg.exploration_bonus_until` (0: constant)."""
    bonus, until, start = cfg.exploration_bonus, cfg.exploration_bonus_until, cfg.reward_starts
    if until == 0:
        return bonus
    return bonus * min(1.0, max(0.0, (until - step) / (until - start)))
