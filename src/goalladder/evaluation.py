"""Evaluation episodes: the deterministic policy with the environment's own reward, ending
and success, as every method is scored."""

from __future__ import annotations

from dataclasses import dataclass, field

import gymnasium as gym
import numpy as np
import torch

from goalladder.rl.sac import SAC


@dataclass
class EvalResult:
    success: float
    episode_return: float
    successes: list[float] = field(default_factory=list)
    frames: list[np.ndarray] = field(default_factory=list)
    final_observations: list[np.ndarray] = field(default_factory=list)


def evaluate(
    agent: SAC,
    env: gym.Env,
    episodes: int,
    *,
    seed: int,
    success_rule: str,
    device: torch.device,
    record: bool = False,
) -> EvalResult:
    """Deterministic-policy episodes with the environment's own reward and ending; an
    episode's success is scored by ``success_rule`` ("max" over its steps, or "last")."""
    successes, returns, frames = [], [], []  # type: list[float], list[float], list[np.ndarray]
    finals: list[np.ndarray] = []
    for episode in range(episodes):
        obs, info = env.reset(seed=seed + episode)
        done, total, hits = False, 0.0, []
        if record and episode == 0:
            frames.append(render_frame(env))
        while not done:
            obs_t = torch.as_tensor(obs, dtype=torch.float32, device=device).unsqueeze(0)
            action = agent.act(obs_t, sample=False)[0].cpu().numpy()
            obs, reward, terminated, truncated, info = env.step(action)
            total += float(reward)
            hits.append(float(info["success"]))
            done = terminated or truncated
            if record and episode == 0:
                frames.append(render_frame(env))
        successes.append(max(hits) if success_rule == "max" else hits[-1])
        returns.append(total)
        finals.append(np.asarray(obs))
    return EvalResult(float(np.mean(successes)), float(np.mean(returns)), successes, frames, finals)


def render_frame(env: gym.Env) -> np.ndarray:
    frame = env.render()
    assert isinstance(frame, np.ndarray), "environments render rgb_array frames"
    return frame
