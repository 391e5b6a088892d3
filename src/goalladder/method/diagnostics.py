"""Observers of GoalLadder's target updates: what a relabel did, and the goal pictures.

They read a :class:`TargetUpdate` and keep what the log and the run directory show; the
method never reads anything back from them. Ground-truth progress is used here, for analysis
only.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import torch

from goalladder.method.observers import TargetUpdate
from goalladder.report.plots import save_goal_buffer_picture, save_rating_plot, save_target_strip


def average_ranks(x: torch.Tensor) -> torch.Tensor:
    """Ranks 0..n-1 of a vector's values, tied values sharing the mean of their ranks."""
    _, inverse, counts = torch.unique(
        x.flatten().cpu().double(), sorted=True, return_inverse=True, return_counts=True
    )
    ends = counts.cumsum(0).double()  # one past the last rank of each distinct value
    return (ends - (counts.double() + 1) / 2)[inverse]


def rank_correlation(a: torch.Tensor, b: torch.Tensor) -> float:
    """Spearman's correlation of two equally long vectors (ties share their mean rank, as
    scipy.stats.spearmanr has them); NaN if either is constant. Ties matter: on Metaworld most
    states hold the object at its start, and ranks broken among them at random would read
    the reward's order there as noise."""
    if len(a) < 2 or bool(a.min() == a.max()) or bool(b.min() == b.max()):
        return float("nan")
    ra, rb = (r - r.mean() for r in (average_ranks(a), average_ranks(b)))
    return float((ra * rb).sum() / (ra.norm() * rb.norm()).clamp_min(1e-12))


def progress_correlation(rewards: np.ndarray, progress: np.ndarray) -> float:
    """Pearson's correlation of rewards with the ground-truth progress, over the states whose
    progress is known; NaN if there are too few or either is constant."""
    finite = np.isfinite(progress)
    if finite.sum() <= 2 or rewards[finite].std() == 0 or progress[finite].std() == 0:
        return float("nan")
    return float(np.corrcoef(rewards[finite], progress[finite])[0, 1])


class RelabelDiagnostics:
    """``reward/*`` metrics of the latest relabel: how much the order of the stored rewards
    changed (``rank_corr_previous``), how much the encoder refresh alone reordered the frames
    by closeness (``encoder_rank_corr``, 1 = same order), the reward's correlation with the
    ground-truth progress, its mean and max, and the relabel's speed."""

    def __init__(self) -> None:
        self.latest: dict[str, float] = {}

    def on_target_update(self, update: TargetUpdate) -> None:
        rewards = update.rewards
        n = len(rewards)
        self.latest = {
            "reward/rank_corr_previous": rank_correlation(
                torch.from_numpy(update.rewards_before), torch.from_numpy(rewards.copy())
            ),
            "reward/mean": float(rewards.mean()),
            "reward/max": float(rewards.max()),
            "reward/progress_corr": progress_correlation(rewards, update.progress),
            "reward/relabel_s": update.relabel_s,
            "reward/relabel_frames_per_s": n / max(update.relabel_s, 1e-9),
            "goals/target_changed": float(
                update.previous_target is not None
                and update.previous_target.uid != update.target.uid
            ),
        }
        if update.previous_view is not None and update.stored_latents is not None:
            stored = torch.from_numpy(update.stored_latents).to(update.distances.device)
            self.latest["reward/encoder_rank_corr"] = rank_correlation(
                update.previous_view.distances(stored), update.distances
            )

    def metrics(self) -> dict[str, float]:
        return dict(self.latest)

    def state_dict(self) -> dict[str, Any]:
        return {"latest": dict(self.latest)}  # logged until the next relabel, resumed too

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.latest = {k: float(v) for k, v in state.get("latest", {}).items()}


class GoalPictures:
    """Writes the goal buffer (``goals/step_*.png``), the ratings over time
    (``goals/ratings.png``) and the target over training (``goals/targets.png``, the paper's
    Figure 2) at every target update."""

    def __init__(self, folder: Path | None) -> None:
        self.folder = folder
        self.target_history: list[tuple[int, np.ndarray, float]] = []

    def on_target_update(self, update: TargetUpdate) -> None:
        target = update.target
        self.target_history.append((update.step, target.frame, target.progress))
        if self.folder is None:
            return
        save_goal_buffer_picture(update.ranked, self.folder, update.step, target.uid)
        save_rating_plot(update.rating_history, self.folder / "ratings.png")
        save_target_strip(self.target_history, self.folder / "targets.png")

    def metrics(self) -> dict[str, float]:
        return {}

    def state_dict(self) -> dict[str, Any]:
        history = self.target_history
        return {
            "target_history": {
                "steps": np.array([t[0] for t in history], dtype=np.int64),
                "frames": np.stack([t[1] for t in history])
                if history
                else np.zeros((0, 1, 1, 3), np.uint8),
                "progress": np.array([t[2] for t in history], dtype=np.float64),
            }
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        kept = state["target_history"]
        self.target_history = [
            (int(step), frame, float(progress))
            for step, frame, progress in zip(
                kept["steps"], kept["frames"], kept["progress"], strict=True
            )
        ]
