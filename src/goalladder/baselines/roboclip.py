"""The paper's RoboCLIP baseline (text version): a sparse reward from a video-text model.

Every transition is stored with reward 0. When an episode ends, its frames are made into one
video, embedded by S3D (HowTo100M), and the dot product of that embedding with the embedding
of the task's RoboCLIP prompt becomes the reward of the episode's last transition, unscaled.
The weights are the S3D_HowTo100M release (models/s3d.py, loaded by models/s3d_weights.py).
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from goalladder.errors import ConfigError

if TYPE_CHECKING:
    from goalladder.models.s3d import S3D
    from goalladder.reward_source import Parts
    from goalladder.rl.replay import ReplayBuffer


@dataclass
class RoboCLIPConfig:
    weights: Path | None = None
    """Directory with s3d_howto100m.pth and s3d_dict.npy (the S3D_HowTo100M release);
    None: $GOALLADDER_S3D_WEIGHTS."""
    prompt: str | None = None
    """Text the episode's video is compared with; None: the task's RoboCLIP prompt (paper,
    appendix B; the Gym tasks have none)."""
    frame_stride: int = 4
    """Every n-th frame of the episode goes into its video (RoboCLIP: 4)."""
    max_frames: int | None = 32
    """Most frames in a video (even); a longer episode takes a wider stride so the video
    spans all of it (500 steps: every 16th frame). RoboCLIP's 128-step episodes give 32 at
    stride 4, the clip length S3D was trained on. None: every frame_stride-th frame."""
    video_size: int = 250
    """Side in pixels of the frames S3D sees (even; RoboCLIP: a 250 px centre crop)."""
    crop: float = 1.0
    """Share of each frame's shorter side kept by the centre crop before resizing."""


def _prompt(cfg: RoboCLIPConfig, prompt_of_task: str | None) -> str:
    prompt = cfg.prompt if cfg.prompt is not None else prompt_of_task
    if not prompt or not prompt.strip():
        raise ConfigError(
            "roboclip needs a prompt: this task has none (the paper ran RoboCLIP on Metaworld "
            "only); give --roboclip.prompt"
        )
    return prompt


def check_roboclip(cfg: RoboCLIPConfig, prompt_of_task: str | None) -> None:
    """Start-up checks, before any compute: a prompt, sane settings, the weight files."""
    from goalladder.models.s3d import S3DWeightsError
    from goalladder.models.s3d_weights import s3d_weights_dir

    _prompt(cfg, prompt_of_task)
    if cfg.frame_stride < 1:
        raise ConfigError(f"--roboclip.frame-stride must be >= 1, got {cfg.frame_stride}")
    if cfg.max_frames is not None and (cfg.max_frames < 2 or cfg.max_frames % 2):
        raise ConfigError(f"--roboclip.max-frames must be even and >= 2, got {cfg.max_frames}")
    if cfg.video_size < 32 or cfg.video_size % 2:
        raise ConfigError(f"--roboclip.video-size must be even and >= 32, got {cfg.video_size}")
    if not 0.0 < cfg.crop <= 1.0:
        raise ConfigError(f"--roboclip.crop must be in (0, 1], got {cfg.crop}")
    try:
        s3d_weights_dir(cfg.weights)
    except S3DWeightsError as e:
        raise ConfigError(str(e)) from None


class RoboCLIPReward:
    needs_frames = True
    latent_dim = 0
    learned = True

    def __init__(self, model: S3D, prompt: str, cfg: RoboCLIPConfig) -> None:
        self.model = model
        self.prompt = prompt
        self.cfg = cfg
        self.text_embedding = model.embed_text([prompt])[0]
        self.episodes = 0
        self.reward_sum = 0.0
        self.last_reward = float("nan")
        self.encode_seconds = 0.0  # all episodes, for the mean per episode
        self._pending_seconds = 0.0  # since the last after_step, for the time breakdown

    def reward_of_new(
        self, env_reward: float, frame: np.ndarray | None
    ) -> tuple[float, np.ndarray | None]:
        return 0.0, None

    def on_episode_end(self, replay: ReplayBuffer, indices: np.ndarray) -> None:
        from goalladder.models.s3d import sample_frame_indices

        if len(indices) == 0:
            return
        if replay.frames is None:
            raise RuntimeError("RoboCLIP needs a replay that stores frames")
        start = time.perf_counter()
        # Only the sampled frames are read from the (memory-mapped) ring.
        picked = indices[
            sample_frame_indices(len(indices), self.cfg.frame_stride, self.cfg.max_frames)
        ]
        video = self.model.embed_clip(
            np.asarray(replay.frames[picked]), size=self.cfg.video_size, crop=self.cfg.crop
        )
        reward = float(np.dot(self.text_embedding, video))
        replay.set_rewards_at(np.array([indices[-1]]), np.array([reward], dtype=np.float32))
        seconds = time.perf_counter() - start
        self.episodes += 1
        self.reward_sum += reward
        self.last_reward = reward
        self.encode_seconds += seconds
        self._pending_seconds += seconds

    def after_step(self, step: int, replay: ReplayBuffer) -> dict[str, float]:
        if not self._pending_seconds:
            return {}
        out = {"roboclip": self._pending_seconds}
        self._pending_seconds = 0.0
        return out

    def metrics(self) -> dict[str, float]:
        if not self.episodes:
            return {}
        return {
            "roboclip/last_reward": self.last_reward,
            "roboclip/mean_reward": self.reward_sum / self.episodes,
            "roboclip/encode_s": self.encode_seconds / self.episodes,
            "roboclip/episodes": float(self.episodes),
        }

    def state_dict(self) -> dict[str, Any]:
        return {
            "episodes": self.episodes,
            "reward_sum": self.reward_sum,
            "last_reward": self.last_reward,
            "encode_seconds": self.encode_seconds,
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.episodes = int(state["episodes"])
        self.reward_sum = float(state["reward_sum"])
        self.last_reward = float(state["last_reward"])
        self.encode_seconds = float(state["encode_seconds"])

    def finish(self) -> None:
        pass  # no judge

    def close(self) -> None:
        pass


def build_roboclip(parts: Parts, cfg: RoboCLIPConfig) -> RoboCLIPReward:
    """RoboCLIP's reward for the run of ``parts``, S3D loaded on its device."""
    from goalladder.models.s3d import S3DWeightsError
    from goalladder.models.s3d_weights import load_s3d, s3d_weights_dir

    check_roboclip(cfg, parts.env.roboclip_prompt)
    try:
        model = load_s3d(s3d_weights_dir(cfg.weights), parts.device)
    except S3DWeightsError as e:
        raise ConfigError(str(e)) from None
    return RoboCLIPReward(model, _prompt(cfg, parts.env.roboclip_prompt), cfg)
