"""A metric on the reward's features learned from the judge's own answers (beyond the paper).

Every decided comparison, in discovery or ranking, says which of two frames is nearer the
instruction's goal. If the target is a good goal, the winner should also be nearer the
target than the loser. With a weighted squared distance to the target's features c,

    d_w(x)^2 = sum_f w_f (x_f - c_f)^2,    w_f >= 0,

the Bradley-Terry chance that the winner u beats the loser l is

    P(u > l) = sigmoid(d_w(l)^2 - d_w(u)^2) = sigmoid(sum_f w_f [(l_f - c_f)^2 - (u_f - c_f)^2]),

a logistic regression with non-negative weights on per-feature differences of squared
distance. ``fit_answer_weights`` finds them by maximum likelihood, with a pull towards equal
weights, and returns their direction (mean 1; the reward's normalisation removes the scale).
Features the answers bear out (the drawer's position) count more; features that winners and
losers share in any pose (where the arm happens to be) count less. Nothing here reads ground
truth: the answers are the judge's, the frames the agent's.
"""

from __future__ import annotations

from collections import deque
from typing import Any

import numpy as np
import torch

MIN_PAIRS = 20
"""Decided comparisons needed before the weights are fitted; until then, equal weights."""


class AnswerLog:
    """The frames of the judge's decided comparisons, winner and loser, newest ``capacity``."""

    def __init__(self, capacity: int = 2000) -> None:
        """``capacity``: about the decided comparisons of a 100k-step Metaworld run."""
        if capacity < 1:
            raise ValueError(f"capacity must be at least 1, got {capacity}")
        self.winners: deque[np.ndarray] = deque(maxlen=capacity)
        self.losers: deque[np.ndarray] = deque(maxlen=capacity)

    @property
    def capacity(self) -> int:
        assert self.winners.maxlen is not None
        return self.winners.maxlen

    def __len__(self) -> int:
        return len(self.winners)

    def add(self, winner: np.ndarray, loser: np.ndarray) -> None:
        if winner.shape != loser.shape or (self.winners and winner.shape != self.winners[0].shape):
            return  # a placeholder frame (answers held by an old checkpoint): nothing to learn
        self.winners.append(np.array(winner, dtype=np.uint8))
        self.losers.append(np.array(loser, dtype=np.uint8))

    def frames(self) -> tuple[np.ndarray, np.ndarray]:
        """(n, H, W, 3) winners and losers."""
        return np.stack(self.winners), np.stack(self.losers)

    def state_dict(self) -> dict[str, Any]:
        winners, losers = self.frames() if self.winners else (None, None)
        return {"capacity": self.capacity, "winners": winners, "losers": losers}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        capacity = int(state["capacity"])
        self.winners = deque([] if state["winners"] is None else state["winners"], capacity)
        self.losers = deque([] if state["losers"] is None else state["losers"], capacity)


def without_target(
    winners: np.ndarray, losers: np.ndarray, target: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """The comparisons that do not involve the target's frame: the target is at distance 0
    under any weights, so a comparison with it says nothing about the metric around it."""
    with_target = (winners == target).all(axis=(1, 2, 3)) | (losers == target).all(axis=(1, 2, 3))
    return winners[~with_target], losers[~with_target]


def fit_answer_weights(
    winners: torch.Tensor,
    losers: torch.Tensor,
    center: torch.Tensor,
    *,
    prior: float = 0.1,
    steps: int = 200,
    lr: float = 0.1,
) -> torch.Tensor:
    """Feature weights (F,), mean 1, under which winners (n, F) are nearer ``center`` (F,)
    than losers (n, F); ``prior`` weighs the pull towards equal weights (the variance of the
    log-weights)."""
    if winners.shape != losers.shape or winners.ndim != 2 or winners.shape[1] != center.shape[0]:
        raise ValueError(
            f"need winners and losers (n, {center.shape[0]}), got "
            f"{tuple(winners.shape)} and {tuple(losers.shape)}"
        )
    with torch.no_grad():
        margins = (losers - center).pow(2) - (winners - center).pow(2)  # (n, F)
        scale = margins.sum(dim=1).abs().mean().clamp_min(1e-12)  # logits of O(1) at the start
        margins = (margins / scale).float()
    # The weights' direction (log-weights of mean 0) and their overall scale, apart: the
    # prior pulls only the direction towards equal weights.
    log_weights = torch.zeros(center.shape[0], device=margins.device, requires_grad=True)
    log_scale = torch.zeros((), device=margins.device, requires_grad=True)
    optimiser = torch.optim.Adam([log_weights, log_scale], lr=lr)
    for _ in range(steps):
        optimiser.zero_grad()
        direction = log_weights - log_weights.mean()
        logits = margins @ (direction + log_scale).exp()
        loss = torch.nn.functional.softplus(-logits).mean() + prior * direction.pow(2).mean()
        loss.backward()
        optimiser.step()
    with torch.no_grad():
        weights = (log_weights - log_weights.mean()).exp()
        return weights / weights.mean()
