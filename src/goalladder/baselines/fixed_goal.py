"""A diagnostic: GoalLadder's reward with the goal given instead of discovered.

The goal is the frame the task's scripted expert reaches after ``goal_step`` steps (the task
done), and it never changes; no judge is asked. With ``goals`` > 1 the goal buffer holds that
many done frames, each from another start and continued by random actions while the task
stays done (the object done, the arm elsewhere), as a judge's equally good top goals would
be; ``--goalladder.target-goals`` of them make the target (their consensus). Everything else
is GoalLadder's: the VAE that trains online on the agent's frames (or the chosen reward
encoder), closeness to the goal, relabelling every L steps. It takes discovery away to show
what the reward itself lets SAC learn: if a task is not learned from its true goal, better
goals will not help.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from goalladder.errors import ConfigError

if TYPE_CHECKING:
    from goalladder.judges.base import Observation
    from goalladder.method.goalladder import GoalLadderReward
    from goalladder.reward_source import Parts


@dataclass
class FixedGoalConfig:
    goal_step: int = 150
    """Steps of the scripted expert before its frame is taken as the goal (the task must be
    done by then; drawer-open is done at ~90)."""
    goals: int = 1
    """Done frames in the goal buffer: goal k > 0 starts from another reset and takes up to
    k x random_steps_per_goal random actions after the expert's, its last frame with the task
    still done."""
    random_steps_per_goal: int = 10
    """Random actions after the expert's per goal index (goal k takes up to k times this)."""


def check_fixed_goal(cfg: FixedGoalConfig, buffer_capacity: int) -> None:
    if cfg.goal_step <= 0:
        raise ConfigError(f"--fixed-goal.goal-step must be positive, got {cfg.goal_step}")
    if not 1 <= cfg.goals <= buffer_capacity:
        raise ConfigError(
            f"--fixed-goal.goals must be in [1, --goalladder.buffer-capacity={buffer_capacity}],"
            f" got {cfg.goals}"
        )
    if cfg.random_steps_per_goal < 0:
        raise ConfigError("--fixed-goal.random-steps-per-goal must be >= 0")


def expert_goals(parts: Parts, cfg: FixedGoalConfig) -> list[Observation]:
    """The done frames (and progress) of ``cfg.goals`` expert episodes in the run's env."""
    from goalladder.envs import expert_policy
    from goalladder.judges.base import Observation
    from goalladder.runner import make_env_of

    env = make_env_of(parts.cfg)
    rng = np.random.default_rng(parts.seed)
    goals = []
    try:
        expert = expert_policy(env)
        low, high = env.action_space.low, env.action_space.high  # type: ignore[attr-defined]
        for k in range(cfg.goals):
            obs, info = env.reset(seed=parts.seed + k)
            for _ in range(cfg.goal_step):
                obs, _, _, _, info = env.step(expert(obs))
            if not info["success"]:
                raise ConfigError(
                    f"the expert has not done {parts.env.name} after {cfg.goal_step} steps: "
                    "raise --fixed-goal.goal-step"
                )
            goal = Observation(frame=np.asarray(env.render()), progress=float(info["progress"]))
            for _ in range(k * cfg.random_steps_per_goal):
                obs, _, _, _, info = env.step(rng.uniform(low, high).astype(np.float32))
                if not info["success"]:
                    break
                goal = Observation(frame=np.asarray(env.render()), progress=float(info["progress"]))
            goals.append(goal)
    finally:
        env.close()
    return goals


def build_fixed_goal(parts: Parts, cfg: FixedGoalConfig) -> GoalLadderReward:
    from goalladder.method.diagnostics import GoalPictures, RelabelDiagnostics
    from goalladder.method.goalladder import GoalLadderReward

    return GoalLadderReward(
        parts.cfg.goalladder,
        frame_size=parts.frame_size,
        instruction=parts.instruction,
        pool=None,
        device=parts.device,
        seed=parts.seed,
        observers=[RelabelDiagnostics(), GoalPictures(parts.run_dir / "goals")],
        fixed_goals=expert_goals(parts, cfg),
    )
