"""The paper's "VLM-RM" baseline (Rocamonde et al.): a zero-shot CLIP reward.

The reward of a frame is ``1 - ||(x - t) P||^2 / 2``: ``x`` is the frame's unit CLIP image
embedding, ``t`` (``b``) the unit mean of the unit embeddings of the goal (baseline) prompts,
``d = t - b`` and ``P = alpha d d^T / ||d||^2 + (1 - alpha) I`` the goal-baseline projection.
With ``alpha = 0`` it is the cosine similarity of frame and goal prompt; with ``alpha = 1`` only
the frame's component along ``d`` counts. It is a fixed function of the frame, so nothing is
ever relabelled. ``transformers`` is imported only when the model is loaded.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from typing import TYPE_CHECKING, Any

import numpy as np
import torch

from goalladder.baselines.configs import VLMRMConfig, check_vlm_rm, clip_weights_dir
from goalladder.errors import ConfigError
from goalladder.models.weights import WeightsError

if TYPE_CHECKING:
    from goalladder.models.clip import ClipEncoder
    from goalladder.reward_source import Parts
    from goalladder.rl.replay import ReplayBuffer

BASELINE_PROMPTS: dict[str, str] = {
    # VLM-RM's own baseline prompts for these two tasks (its released configurations).
    "cartpole": "pole and cart",
    "mountaincar": "a car in the mountain",
    # Metaworld (not a VLM-RM task): the goal prompt's object without the goal's state, as
    # VLM-RM words its baselines ("a humanoid robot" against "a humanoid robot kneeling").
    "drawer-open": "drawer",
    "drawer-close": "drawer",
    "sweep-into": "green cube and a hole",
    "window-open": "window",
    "button-press-topdown": "button",
}


def prompt_target(embeddings: torch.Tensor) -> torch.Tensor:
    """(K, D) or (D,) prompt embeddings -> the (D,) unit mean of their unit vectors."""
    e = torch.atleast_2d(embeddings).float()
    mean = _unit(e).mean(dim=0)
    return mean / mean.norm().clamp_min(1e-12)


def vlm_rm_reward(
    image_embeddings: torch.Tensor,
    goal: torch.Tensor,
    baseline: torch.Tensor,
    alpha: float,
) -> torch.Tensor:
    """VLM-RM's reward of each of the (N, D) image embeddings (normalised here), given the
    goal and baseline prompt embeddings ((K, D) or (D,); see :func:`prompt_target`)."""
    if not 0.0 <= alpha <= 1.0:
        raise ValueError(f"alpha must be in [0, 1], got {alpha}")
    x = _unit(image_embeddings.float())
    t = prompt_target(goal).to(x.device)
    diff = x - t
    if alpha > 0.0:
        d = t - prompt_target(baseline).to(x.device)
        norm = d.norm()
        if float(norm) < 1e-6:
            raise ValueError("the goal and baseline prompts embed alike: no direction to keep")
        u = d / norm
        # (x - t) P without forming the D x D matrix: P = alpha u u^T + (1 - alpha) I.
        diff = alpha * (diff @ u)[:, None] * u + (1.0 - alpha) * diff
    return 1.0 - diff.pow(2).sum(dim=-1) / 2.0


def _unit(x: torch.Tensor) -> torch.Tensor:
    return x / x.norm(dim=-1, keepdim=True).clamp_min(1e-12)


class VLMRMReward:
    """VLM-RM as a reward source: each new frame gets its reward from one CLIP forward pass."""

    needs_frames = True
    latent_dim = 0
    learned = True

    def __init__(
        self,
        encoder: ClipEncoder,
        goal: torch.Tensor,
        baseline: torch.Tensor,
        *,
        alpha: float,
        batch_size: int = 64,
        goal_prompts: Sequence[str] | None = None,
        baseline_prompts: Sequence[str] | None = None,
    ) -> None:
        """``goal`` and ``baseline`` are prompt embeddings; the prompts themselves, when
        given, are kept so that a resume with other prompts is refused."""
        self._encoder: ClipEncoder | None = encoder
        self.goal = prompt_target(goal).to(encoder.device)
        self.baseline = prompt_target(baseline).to(encoder.device)
        self.alpha = float(alpha)
        self.batch_size = batch_size
        self.goal_prompts = None if goal_prompts is None else list(goal_prompts)
        self.baseline_prompts = None if baseline_prompts is None else list(baseline_prompts)
        vlm_rm_reward(self.goal[None], self.goal, self.baseline, self.alpha)  # fail early
        # Sums over the current log interval (see metrics).
        self._n, self._sum, self._encode_s = 0, 0.0, 0.0
        self._min, self._max = float("inf"), float("-inf")
        self._corr = np.zeros(6)
        self._last: dict[str, float] = {}

    @classmethod
    def from_prompts(
        cls,
        encoder: ClipEncoder,
        goal_prompts: Sequence[str],
        baseline_prompts: Sequence[str],
        *,
        alpha: float,
        batch_size: int = 64,
    ) -> VLMRMReward:
        return cls(
            encoder,
            encoder.encode_texts(list(goal_prompts)),
            encoder.encode_texts(list(baseline_prompts)),
            alpha=alpha,
            batch_size=batch_size,
            goal_prompts=goal_prompts,
            baseline_prompts=baseline_prompts,
        )

    @property
    def encoder(self) -> ClipEncoder:
        if self._encoder is None:
            raise RuntimeError("the VLM-RM reward was closed")
        return self._encoder

    def rewards(self, frames: np.ndarray) -> np.ndarray:
        """Rewards of (N, H, W, 3) uint8 frames, encoded ``batch_size`` at a time."""
        embeddings = self.encoder.encode_images(frames, batch_size=self.batch_size)
        r = vlm_rm_reward(embeddings, self.goal, self.baseline, self.alpha)
        return r.cpu().numpy().astype(np.float32)

    # -- RewardSource -----------------------------------------------------------------------

    def reward_of_new(
        self, env_reward: float, frame: np.ndarray | None
    ) -> tuple[float, np.ndarray | None]:
        if frame is None:
            raise ValueError("VLM-RM rewards frames: the trainer must render one per step")
        start = time.perf_counter()
        reward = float(self.rewards(frame[None])[0])  # .cpu() synchronises a GPU
        self._encode_s += time.perf_counter() - start
        self._n += 1
        self._sum += reward
        self._min, self._max = min(self._min, reward), max(self._max, reward)
        return reward, None

    def on_episode_end(self, replay: ReplayBuffer, indices: np.ndarray) -> None:
        # Pearson sums of the episode's rewards against ground-truth progress (analysis only).
        r = replay.reward[indices, 0].astype(np.float64)
        p = replay.progress[indices].astype(np.float64)
        keep = np.isfinite(p) & np.isfinite(r)
        r, p = r[keep], p[keep]
        self._corr += np.array([len(r), r.sum(), p.sum(), r @ r, p @ p, r @ p])

    def after_step(self, step: int, replay: ReplayBuffer) -> dict[str, float]:
        return {}  # the frame's forward pass is timed by the trainer as part of "reward"

    def metrics(self) -> dict[str, float]:
        """The last log interval's rewards (the previous interval's if none came since)."""
        if self._n:
            self._last = {
                "reward/mean": self._sum / self._n,
                "reward/min": self._min,
                "reward/max": self._max,
                "reward/encode_ms": 1000.0 * self._encode_s / self._n,
            }
            n, sr, sp, srr, spp, srp = self._corr
            cov = n * srp - sr * sp
            var = (n * srr - sr * sr) * (n * spp - sp * sp)
            if n > 2 and var > 0:
                self._last["reward/progress_corr"] = float(cov / np.sqrt(var))
            self._reset_interval()
        return dict(self._last)

    def state_dict(self) -> dict[str, Any]:
        # The prompt embeddings are recomputed from the weights; the settings are kept to
        # refuse a resume that would change the reward under the stored transitions.
        return {
            "alpha": self.alpha,
            "goal_prompts": self.goal_prompts,
            "baseline_prompts": self.baseline_prompts,
            "feature_dim": self.encoder.feature_dim,
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        mine = self.state_dict()
        for key in ("alpha", "goal_prompts", "baseline_prompts", "feature_dim"):
            theirs = state.get(key)
            if theirs is not None and mine[key] is not None and theirs != mine[key]:
                raise ConfigError(
                    f"the checkpoint's VLM-RM {key} is {theirs!r}, this run's {mine[key]!r}: "
                    "resume with the same settings, or start over with --fresh"
                )

    def finish(self) -> None:
        pass  # no judge

    def close(self) -> None:
        on_gpu = self._encoder is not None and self._encoder.device.type == "cuda"
        self._encoder = None  # the model's memory goes with its last reference
        if on_gpu:
            torch.cuda.empty_cache()

    def _reset_interval(self) -> None:
        self._n, self._sum, self._encode_s = 0, 0.0, 0.0
        self._min, self._max = float("inf"), float("-inf")
        self._corr = np.zeros(6)


def build_vlm_rm(parts: Parts, cfg: VLMRMConfig) -> VLMRMReward:
    """The VLM-RM reward source of a run: CLIP from local weights on the run's device."""
    from goalladder.models.clip import load_clip

    check_vlm_rm(cfg)
    goal = cfg.goal_prompt or parts.env.vlmrm_prompt
    baseline = cfg.baseline_prompt or BASELINE_PROMPTS.get(parts.env.name)
    if baseline is None:
        raise ConfigError(
            f"no default VLM-RM baseline prompt for {parts.env.name}: pass --vlm-rm.baseline-prompt"
        )
    try:
        encoder = load_clip(clip_weights_dir(cfg), parts.device, batch_size=cfg.batch_size)
        return VLMRMReward.from_prompts(
            encoder, [goal], [baseline], alpha=cfg.alpha, batch_size=cfg.batch_size
        )
    except (WeightsError, ValueError) as e:  # one line, before any training
        raise ConfigError(str(e)) from None
