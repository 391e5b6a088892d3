"""Scripted experts that reach each task's success: rollouts of known progress for tests
and calibration. Metaworld ships one per task; the classic ones are written here."""

from __future__ import annotations

import warnings
from collections.abc import Callable
from typing import Any

import gymnasium as gym
import numpy as np

from goalladder.envs import classic

Policy = Callable[[np.ndarray], np.ndarray]


def lqr_gain(
    step: Callable[[np.ndarray, float], np.ndarray],
    state_cost: np.ndarray,
    action_cost: float,
    iterations: int = 2000,
) -> np.ndarray:
    """Discrete LQR gain K (action = -K state) of `step` linearised at the origin."""
    size, eps = len(state_cost), 1e-5
    origin = np.zeros(size)
    a_matrix = np.stack(
        [
            (step(origin + eps * unit, 0.0) - step(origin - eps * unit, 0.0)) / (2 * eps)
            for unit in np.eye(size)
        ],
        axis=1,
    )
    b_matrix = ((step(origin, eps) - step(origin, -eps)) / (2 * eps))[:, None]
    riccati = state_cost.copy()
    for _ in range(iterations):  # value iteration on the Riccati equation
        gain = np.linalg.solve(
            action_cost + b_matrix.T @ riccati @ b_matrix, b_matrix.T @ riccati @ a_matrix
        )
        riccati = state_cost + a_matrix.T @ riccati @ (a_matrix - b_matrix @ gain)
    return gain[0]


def _unclamped_cartpole_step(state: np.ndarray, action: float) -> np.ndarray:
    return state + classic.TAU * classic.cartpole_derivatives(state, classic.FORCE_SCALE * action)


def cartpole_expert() -> Policy:
    """LQR balancer for the continuous CartPole (pole angle first, then the cart)."""
    gain = lqr_gain(_unclamped_cartpole_step, np.diag([0.1, 0.1, 10.0, 1.0]), action_cost=1.0)

    def act(obs: np.ndarray) -> np.ndarray:
        action = -float(gain @ np.asarray(obs, np.float64))
        return np.array([np.clip(action, -1.0, 1.0)], dtype=np.float32)

    return act


def mountaincar_expert() -> Policy:
    """Energy pumping: push along the velocity (right when at rest)."""

    def act(obs: np.ndarray) -> np.ndarray:
        return np.array([-1.0 if obs[1] < 0 else 1.0], dtype=np.float32)

    return act


def metaworld_expert(name: str) -> Policy:
    from metaworld.policies import ENV_POLICY_MAP

    # Metaworld warns when a policy's gains exceed the action range; we clip, as the env does.
    warnings.filterwarnings("ignore", message=r"Constant\(s\) may be too high")

    policy_class: Any = ENV_POLICY_MAP[f"{name}-v3"]  # typed as the abstract base class
    policy = policy_class()

    def act(obs: np.ndarray) -> np.ndarray:
        action = policy.get_action(np.asarray(obs, np.float64))
        return np.clip(action, -1.0, 1.0).astype(np.float32)

    return act


def expert_policy(env: gym.Env) -> Policy:
    """A scripted expert for an env made by `make_env`: observation -> action."""
    task = env.get_wrapper_attr("task")
    if task.name == "cartpole":
        return cartpole_expert()
    if task.name == "mountaincar":
        return mountaincar_expert()
    return metaworld_expert(task.name)
