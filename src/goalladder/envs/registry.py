"""The seven tasks of the paper, their instructions, and `make_env`."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import gymnasium as gym

from goalladder.envs.wrappers import TaskWrapper, check_frame_size
from goalladder.errors import check_choice

Progress = Literal["distance", "shaped"]
"""What a task's ground-truth ``progress`` measures: distance, minus the task's own distance
to success; shaped (Metaworld only), the task's dense reward of the state, which also pays
the gripper for nearing the object (metaworld_tasks.py)."""
SHAPED_PROGRESS_SCALE = 10.0  # Metaworld's dense rewards lie in [0, 10]


@dataclass(frozen=True)
class EnvSpec:
    """One task: how to build it and how the paper words its goal (appendix B)."""

    name: str
    suite: Literal["gym", "metaworld"]
    instruction: str  # GoalLadder / RL-VLM-F; the prompt reads "The goal {instruction}."
    vlmrm_prompt: str
    roboclip_prompt: str | None  # RoboCLIP was run on the Metaworld tasks only
    max_episode_steps: int
    terminates: bool  # True only where reaching the goal is a true terminal (mountaincar)
    progress_scale: float = 1.0
    """Typical span of ``progress`` over an episode (start state to goal), in its own units:
    the simulated teacher's equality margin and rationality are relative to it."""

    @property
    def success_rule(self) -> Literal["max", "last"]:
        """How an episode's success is scored: the max over its steps for Metaworld (as the
        peers report it) and MountainCar (the flag ends it), the last state for CartPole,
        whose start state is already upright."""
        return "max" if self.suite == "metaworld" or self.name == "mountaincar" else "last"

    def check_progress(self, progress: str) -> None:
        """Raise ValueError unless this task can measure ``progress`` of that kind."""
        check_choice("progress", progress, Progress)
        if progress != "distance" and self.suite != "metaworld":
            raise ValueError(f"progress {progress} applies to the Metaworld tasks only")

    def progress_scale_of(self, progress: Progress) -> float:
        """The span of ``progress`` of this kind (the simulated teacher's unit)."""
        return SHAPED_PROGRESS_SCALE if progress == "shaped" else self.progress_scale


def _metaworld(
    name: str, instruction: str, vlmrm: str, roboclip: str, progress_scale: float = 0.2
) -> EnvSpec:
    return EnvSpec(
        name=name,
        suite="metaworld",
        instruction=instruction,
        vlmrm_prompt=vlmrm,
        roboclip_prompt=roboclip,
        max_episode_steps=500,
        terminates=False,
        progress_scale=progress_scale,
    )


ENV_SPECS: dict[str, EnvSpec] = {
    spec.name: spec
    for spec in (
        EnvSpec(
            name="cartpole",
            suite="gym",
            instruction="is pole balanced upright",
            vlmrm_prompt="pole vertically upright on top of the cart",
            roboclip_prompt=None,
            max_episode_steps=100,
            terminates=False,
            progress_scale=30.0,  # degrees: the angle's clamp
        ),
        EnvSpec(
            name="mountaincar",
            suite="gym",
            instruction="is car at the peak of the mountain, to the right of the yellow flag",
            vlmrm_prompt="car at the peak of the mountain, to the right of the yellow flag",
            roboclip_prompt=None,
            max_episode_steps=999,
            terminates=True,
            progress_scale=1.0,  # position: valley floor (-0.52) to flag (0.45)
        ),
        _metaworld(
            "drawer-open",
            "of the robotic arm is to open the green drawer",
            "open drawer",
            "robot opening drawer",
        ),
        _metaworld(
            "drawer-close",
            "of the robotic arm is to close the green drawer",
            "closed drawer",
            "robot closing drawer",
        ),
        _metaworld(
            "sweep-into",
            "of the robotic arm is to sweep the green cube into the hole",
            "green cube in a hole",
            "robot pushing green cube into a hole",
        ),
        _metaworld(
            "window-open",
            "of the robotic arm is to open the window",
            "open window",
            "robot opening window",
        ),
        _metaworld(
            "button-press-topdown",
            "of the robotic arm is to press the red button into the orange box",
            "pressed button",
            "robot pressing red button",
            progress_scale=0.1,  # the button starts ~0.09 from pressed
        ),
    )
}


class UnknownEnvError(KeyError, ValueError):
    """A task name that is not in `ENV_SPECS` (both a KeyError and a ValueError)."""

    def __str__(self) -> str:  # KeyError would print the message in quotes
        return str(self.args[0]) if self.args else ""


def get_spec(name: str) -> EnvSpec:
    try:
        return ENV_SPECS[name]
    except KeyError:
        valid = ", ".join(ENV_SPECS)
        raise UnknownEnvError(f"unknown environment {name!r}; valid names: {valid}") from None


def make_env(
    name: str,
    *,
    seed: int = 0,
    frame_size: int = 64,
    camera: str | None = None,
    randomize_layout: bool = False,
    start_noise: float = 0.0,
    fast_render: bool | None = None,
    progress: Progress = "distance",
) -> gym.Env:
    """Build a task as a gymnasium env: float32 state observations, actions in [-1, 1],
    `render()` giving a (frame_size, frame_size, 3) uint8 upright frame, and `info` with
    `"success"` (bool) and `"progress"` (float, higher is closer to done) after every reset
    and step. Episodes are truncated at the task's `max_episode_steps`.

    `camera`, `randomize_layout`, `start_noise` and `fast_render` apply to the Metaworld tasks
    only (see `goalladder.envs.metaworld_tasks`); the classic tasks draw their own frames.
    `progress` is what `info["progress"]` measures (`Progress`); "shaped" is Metaworld's.
    The task's `EnvSpec` is the wrapper attribute `task` (`env.get_wrapper_attr("task")`).
    """
    spec = get_spec(name)
    check_frame_size(frame_size)
    core: gym.Env
    spec.check_progress(progress)
    if spec.suite == "gym":
        from goalladder.envs import classic

        core = classic.make_classic(name, seed=seed, frame_size=frame_size)
    else:
        # Imported here so that the classic tasks never load MuJoCo or pick a GL backend.
        from goalladder.envs import metaworld_tasks

        core = metaworld_tasks.MetaworldTask(
            name,
            seed=seed,
            frame_size=frame_size,
            camera=camera,
            randomize_layout=randomize_layout,
            start_noise=start_noise,
            fast_render=fast_render,
            progress=progress,
        )
    return gym.wrappers.TimeLimit(TaskWrapper(core, spec), spec.max_episode_steps)
