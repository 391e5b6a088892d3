"""The methods a run can train with: a name, its settings, and how to build its reward source.

The trainer knows no method; `runner.py` looks the run's method up here, checks its settings
before any compute (``check``) and builds its reward source from the run's parts (``build``).
Adding a method is one file (its config dataclass, a check, a builder returning a
`RewardSource`), its config as a field of `TrainConfig`, and one entry below.

Ablation presets are entries too: a base method with some settings changed, so that each has
its own name, run directory and line in a results table.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, replace
from typing import TYPE_CHECKING

from goalladder.config import TrainConfig
from goalladder.errors import ConfigError

if TYPE_CHECKING:  # the registry is read at start-up, before torch is loaded
    from goalladder.reward_source import Parts, RewardSource


# The sections of `TrainConfig` that belong to methods; the rest (env, sac, steps, ...) every
# method reads.
METHOD_SECTIONS: frozenset[str] = frozenset(
    {"judge", "reward", "goalladder", "rl_vlm_f", "vlm_rm", "roboclip", "fixed_goal"}
)


@dataclass(frozen=True)
class MethodSpec:
    summary: str
    """One line for `goalladder train --method list`."""
    build: Callable[[Parts], RewardSource]
    uses_frames: bool = True
    """Whether the trainer renders and stores a frame per transition (and checks the size)."""
    uses_judge: bool = False
    """Whether it asks a judge (probed at start-up, before any compute)."""
    check: Callable[[TrainConfig], None] | None = None
    """Validation of its own settings with no compute; raises ConfigError (one line)."""
    configure: Callable[[TrainConfig], None] | None = None
    """Changes it makes to a preset's defaults (before the command line's overrides)."""
    sections: frozenset[str] = frozenset()
    """The sections of `METHOD_SECTIONS` it reads: the others do not change what it learns,
    so a resume or a report does not compare them (a preset's new GoalLadder default leaves
    an oracle run resumable)."""


# -- builders: each imports its method only when a run is built ---------------------------------


def _oracle(parts: Parts) -> RewardSource:
    from goalladder.baselines.oracle import OracleReward

    return OracleReward()


def _goalladder(parts: Parts) -> RewardSource:
    from goalladder.method.goalladder import build_goalladder

    return build_goalladder(parts, greedy=False)


def _greedy(parts: Parts) -> RewardSource:
    from goalladder.method.goalladder import build_goalladder

    return build_goalladder(parts, greedy=True)


def _rl_vlm_f(parts: Parts) -> RewardSource:
    from goalladder.baselines.rl_vlm_f import build_rl_vlm_f

    return build_rl_vlm_f(parts, parts.cfg.rl_vlm_f)


def _vlm_rm(parts: Parts) -> RewardSource:
    from goalladder.baselines.vlm_rm import build_vlm_rm

    return build_vlm_rm(parts, parts.cfg.vlm_rm)


def _roboclip(parts: Parts) -> RewardSource:
    from goalladder.baselines.roboclip import build_roboclip

    return build_roboclip(parts, parts.cfg.roboclip)


def _fixed_goal(parts: Parts) -> RewardSource:
    from goalladder.baselines.fixed_goal import build_fixed_goal

    return build_fixed_goal(parts, parts.cfg.fixed_goal)


# -- checks -----------------------------------------------------------------------------------


def _check_goalladder(cfg: TrainConfig) -> None:
    from goalladder.method.checks import check_goalladder

    check_goalladder(cfg.goalladder)


def _check_rl_vlm_f(cfg: TrainConfig) -> None:
    from goalladder.baselines.configs import check_rl_vlm_f

    check_rl_vlm_f(cfg.rl_vlm_f)


def _check_vlm_rm(cfg: TrainConfig) -> None:
    from goalladder.baselines.configs import check_vlm_rm

    check_vlm_rm(cfg.vlm_rm)


def _check_roboclip(cfg: TrainConfig) -> None:
    from goalladder.baselines.roboclip import check_roboclip
    from goalladder.envs import ENV_SPECS

    check_roboclip(cfg.roboclip, ENV_SPECS[cfg.env.name].roboclip_prompt)


def _check_fixed_goal(cfg: TrainConfig) -> None:
    from goalladder.baselines.fixed_goal import check_fixed_goal

    check_fixed_goal(cfg.fixed_goal, cfg.goalladder.buffer_capacity)
    if cfg.goalladder.metric_from_answers:  # its goals are given: no judge, so no answers
        raise ConfigError("--goalladder.metric-from-answers needs a judge; fixed-goal asks none")


def _without_answers(cfg: TrainConfig) -> None:
    """fixed-goal asks no judge, so there are no answers to weigh the features by."""
    cfg.goalladder = replace(cfg.goalladder, metric_from_answers=False)


def _buffer(capacity: int) -> Callable[[TrainConfig], None]:
    """The buffer-size ablation (paper table 3): keep ``capacity`` candidates after a prune."""

    def configure(cfg: TrainConfig) -> None:
        cfg.goalladder = replace(cfg.goalladder, buffer_capacity=capacity)

    return configure


GOALLADDER = MethodSpec(
    "GoalLadder (paper): ELO-rated goals from a judge, reward by VAE-latent closeness",
    _goalladder,
    uses_judge=True,
    check=_check_goalladder,
    sections=frozenset({"judge", "reward", "goalladder"}),
)

METHODS: dict[str, MethodSpec] = {
    "goalladder": GOALLADDER,
    "greedy": replace(
        GOALLADDER, summary="no-ELO ablation: a discovery win becomes the target", build=_greedy
    ),
    "oracle": MethodSpec("ground-truth reward of the environment", _oracle, uses_frames=False),
    "rl-vlm-f": MethodSpec(
        "RL-VLM-F: a reward model trained on a judge's preferences over frames",
        _rl_vlm_f,
        uses_judge=True,
        check=_check_rl_vlm_f,
        # its feedback schedule may be GoalLadder's (--rl-vlm-f.schedule goalladder)
        sections=frozenset({"judge", "reward", "rl_vlm_f", "goalladder"}),
    ),
    "vlm-rm": MethodSpec(
        "VLM-RM: CLIP image-text similarity with goal-baseline projection",
        _vlm_rm,
        check=_check_vlm_rm,
        sections=frozenset({"reward", "vlm_rm"}),
    ),
    "roboclip": MethodSpec(
        "RoboCLIP (text): S3D video-text similarity at the episode's end",
        _roboclip,
        check=_check_roboclip,
        sections=frozenset({"reward", "roboclip"}),
    ),
    "fixed-goal": MethodSpec(
        "diagnostic: reward by closeness to one fixed goal frame, no judge",
        _fixed_goal,
        check=_check_fixed_goal,
        configure=_without_answers,
        sections=frozenset({"reward", "fixed_goal", "goalladder"}),  # GoalLadder's reward
    ),
    **{
        f"goalladder-buffer{n}": replace(
            GOALLADDER, summary=f"buffer-size ablation: {n:,} candidates", configure=_buffer(n)
        )
        for n in (5, 25, 50, 10_000)
    },
}


def method_spec(name: str) -> MethodSpec:
    if name not in METHODS:
        raise ConfigError(f"unknown method {name!r}; choose one of: {', '.join(METHODS)}")
    return METHODS[name]


def method_table() -> str:
    width = max(len(name) for name in METHODS)
    return "\n".join(f"{name:<{width}}  {spec.summary}" for name, spec in METHODS.items())


def default_config(env_name: str, method: str = "goalladder", preset: str = "cpu") -> TrainConfig:
    """A preset's defaults for a task and a method, the method's own adjustments applied."""
    from goalladder.config import PRESETS, preset_config

    spec = method_spec(method)
    if preset not in PRESETS:
        raise ConfigError(f"unknown preset {preset!r}; choose one of: {', '.join(PRESETS)}")
    cfg = preset_config(env_name, method, preset)
    if spec.configure is not None:
        spec.configure(cfg)
    return cfg
