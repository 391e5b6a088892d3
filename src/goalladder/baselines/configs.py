"""The settings of the two learned-reward baselines and their start-up checks.

Kept apart from the models (rl_vlm_f.py, vlm_rm.py), which need torch, so that the command
line reads and checks a configuration, and answers bad input, without loading torch.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Literal

from goalladder.errors import ConfigError
from goalladder.models.weights import (
    CLIP_HINT,
    CLIP_WEIGHTS_ENV,
    WeightsError,
    check_loadable,
    resolve_weights,
)


@dataclass
class RLVLMFConfig:
    schedule: Literal["goalladder", "own"] = "goalladder"
    """goalladder: 2 x goalladder.queries-per-feedback pairs every goalladder.feedback-every
    steps and a reward update every goalladder.target-update-every steps (GoalLadder's
    feedback rate, as the paper compares them); own: RL-VLM-F's schedule (own-queries pairs,
    then a reward update, every own-every steps)."""
    own_every: int | None = None
    """Steps between sessions on the own schedule; None: 5000 on Gym, 4000 on Metaworld."""
    own_queries: int | None = None
    """Pairs per session on the own schedule; None: 50 on Gym, 40 on Metaworld."""
    ensemble: int = 3
    """Reward models in the ensemble."""
    lr: float = 3e-4
    batch_size: int = 64
    """Labels per gradient step."""
    epochs: int | None = None
    """Passes over the labels at each reward update; None: RL-VLM-F's, 50 on Gym, 10 on
    Metaworld."""
    label_capacity: int = 20_000
    """Labels kept (the oldest go first), RL-VLM-F's max_feedback."""
    recent_episodes: int = 100
    """Pairs are drawn from frames of this many latest episodes."""
    predict_batch_size: int = 1024
    """Frames scored at once when the replay is relabelled."""


def check_rl_vlm_f(cfg: RLVLMFConfig) -> None:
    values = {
        "ensemble": cfg.ensemble,
        "lr": cfg.lr,
        "batch-size": cfg.batch_size,
        "epochs": cfg.epochs if cfg.epochs is not None else 1,
        "label-capacity": cfg.label_capacity,
        "recent-episodes": cfg.recent_episodes,
        "predict-batch-size": cfg.predict_batch_size,
        "own-every": cfg.own_every if cfg.own_every is not None else 1,
        "own-queries": cfg.own_queries if cfg.own_queries is not None else 1,
    }
    for name, value in values.items():
        if not value > 0:
            raise ConfigError(f"--rl-vlm-f.{name} must be positive, got {value}")
    if cfg.recent_episodes < 2:
        raise ConfigError("--rl-vlm-f.recent-episodes must be at least 2 (pairs span two)")


@dataclass
class VLMRMConfig:
    """VLM-RM: the reward of a frame is its CLIP embedding's closeness to the goal prompt's,
    after the goal-baseline projection."""

    weights: Path | None = None
    """Local CLIP model directory (transformers save_pretrained, with its tokenizer); None:
    $GOALLADDER_CLIP_WEIGHTS. VLM-RM's configurations used a LAION ViT-g-14; any CLIP
    works."""
    alpha: float = 0.5
    """Goal-baseline regularisation in [0, 1]: 0 is the plain cosine similarity of frame and
    goal prompt (how the GoalLadder paper describes this baseline), 1 keeps only the
    frame's component along goal - baseline. 0.5 is what VLM-RM's released CartPole and
    MountainCar configurations use; its paper found partial projection helps most for
    smaller CLIP models."""
    goal_prompt: str | None = None
    """None: the task's VLM-RM prompt (paper appendix B)."""
    baseline_prompt: str | None = None
    """A description of the scene without the goal; None: the task's ("pole and cart" and
    "a car in the mountain", VLM-RM's own, for the classic tasks; the goal's object, e.g.
    "drawer", for Metaworld)."""
    batch_size: int = 64
    """Frames per CLIP forward pass when several are encoded at once."""


def clip_weights_dir(cfg: VLMRMConfig) -> Path:
    path = resolve_weights(
        cfg.weights, CLIP_WEIGHTS_ENV, "VLM-RM", flag="--vlm-rm.weights", hint=CLIP_HINT
    )
    return check_loadable(path, model_type="clip", needs_tokenizer=True)


def check_vlm_rm(cfg: VLMRMConfig) -> None:
    """Validate the settings and find the weights, without loading them (ConfigError)."""
    if not 0.0 <= cfg.alpha <= 1.0:
        raise ConfigError(f"--vlm-rm.alpha must be in [0, 1], got {cfg.alpha}")
    if cfg.batch_size < 1:
        raise ConfigError(f"--vlm-rm.batch-size must be positive, got {cfg.batch_size}")
    for name, prompt in (("goal", cfg.goal_prompt), ("baseline", cfg.baseline_prompt)):
        if prompt is not None and not prompt.strip():
            raise ConfigError(f"--vlm-rm.{name}-prompt is empty")
    if cfg.alpha > 0 and cfg.goal_prompt is not None and cfg.goal_prompt == cfg.baseline_prompt:
        raise ConfigError("--vlm-rm.goal-prompt and --vlm-rm.baseline-prompt are the same")
    try:
        clip_weights_dir(cfg)
    except WeightsError as e:
        raise ConfigError(str(e)) from None
