"""The Metaworld v3 tasks, rendered headless with MuJoCo.

Layout: Metaworld's MT1 benchmark defines 50 variations (object positions) of a task. By
default one of them is chosen from the seed and kept at every reset; with
`randomize_layout=True` each reset draws one of the 50, as `gym.make("Meta-World/MT1")`
does.

Start: Metaworld puts the hand at the same rest position at every reset, so with a fixed
layout every episode of a deterministic policy is the same episode, and an evaluation of
several reads 0 or 1 from one trajectory. With `start_noise=n` each reset draws the hand's
start uniformly in a box of half-width n metres around the rest position (from the reset's
seed, so a seeded reset repeats), which makes evaluation episodes differ.

Frames: our own `mujoco.Renderer` at the frame size, from a named camera. Metaworld's
`corner` cameras are defined with their up axis pointing below the horizon, so their raw
pictures are upside down; a picture is turned 180 degrees (a rotation, not a mirror) when
the camera's up axis points downwards. tests/test_envs.py checks the result against the
scene: the hand moving up moves up in the frame, moving along +x moves right.

`fast_render` drops multisampling, shadows and reflections and draws the meshes from a
coarser copy of the model (`mesh_lod.py`, below a pixel's footprint): on llvmpipe (no GPU)
that is about 20x faster than the default settings, and the robot and objects look the same.

Progress is minus the task's own distance to success, the quantity Metaworld thresholds
for `info["success"]` (`info["obj_to_target"]` in all five tasks: handle error for the
drawers, cube to goal for sweep-into, handle x error for the window, button depth).
With `progress="shaped"` it is instead Metaworld's dense reward of the state, in [0, 10]: it
also grows as the gripper nears the object, before the object moves (its reach term), the
staged progress that B-Pref's simulated teachers read from a task's true reward.
"""

from __future__ import annotations

import atexit
import weakref
from functools import lru_cache
from typing import Any

import gymnasium as gym
import numpy as np

from goalladder.envs.mesh_lod import cell_for_frame_size, coarse_render_model, sync_visual_fields
from goalladder.envs.registry import Progress
from goalladder.envs.wrappers import Measurement
from goalladder.errors import check_choice
from goalladder.headless import choose_gl_backend

choose_gl_backend()  # again, in case the package was imported in an unusual order

import metaworld  # noqa: E402  (needs MUJOCO_GL set before mujoco is imported)
import mujoco  # noqa: E402
from metaworld.env_dict import ALL_V3_ENVIRONMENTS  # noqa: E402

# The corner camera looks at the table from the front-left corner, past the robot's
# side: arm, gripper and the task's object are all in view for the five tasks.
DEFAULT_CAMERA = "corner"

_NO_ACTION = np.zeros(4, dtype=np.float32)

# Renderers still open at exit are closed before MuJoCo terminates the EGL display (its
# exit hook is registered with the first GL context, so ours goes after it and runs
# first); otherwise the garbage collector reports EGL errors at exit.
_open_tasks: weakref.WeakSet[MetaworldTask] = weakref.WeakSet()


def _close_open_renderers() -> None:
    for task in list(_open_tasks):
        task.close_renderer()


@lru_cache(maxsize=32)
def mt1_tasks(env_id: str, seed: int) -> tuple[metaworld.Task, ...]:
    """The 50 task variations of MT1 for this seed (about half a second to build)."""
    return tuple(metaworld.MT1(env_id, seed=seed).train_tasks)


def default_fast_render() -> bool:
    """Fast rendering when no CUDA GPU is visible (MuJoCo then renders on the CPU)."""
    import torch

    return not torch.cuda.is_available()


def upright(raw: np.ndarray, camera_up_z: float) -> np.ndarray:
    """Turn a camera picture 180 degrees when the camera's up axis points downwards."""
    if camera_up_z < 0:
        return np.ascontiguousarray(raw[::-1, ::-1])
    return raw


class MetaworldTask(gym.Wrapper[np.ndarray, np.ndarray, np.ndarray, np.ndarray]):
    """A Metaworld v3 task with a fixed or per-episode layout, frames from a named camera
    and `measure()` for `TaskWrapper`. Wraps Metaworld's env class (`env.unwrapped`)."""

    def __init__(
        self,
        name: str,
        *,
        seed: int = 0,
        frame_size: int = 64,
        camera: str | None = None,
        randomize_layout: bool = False,
        start_noise: float = 0.0,
        fast_render: bool | None = None,
        progress: Progress = "distance",
    ) -> None:
        check_choice("progress", progress, Progress)
        self.progress_kind: Progress = progress
        env_id = f"{name}-v3"
        if env_id not in ALL_V3_ENVIRONMENTS:
            raise ValueError(f"not a Metaworld v3 task: {name!r}")
        inner = ALL_V3_ENVIRONMENTS[env_id]()
        self._tasks = mt1_tasks(env_id, seed)
        inner.seed(seed)
        inner.set_task(self._tasks[0])
        inner.render_mode = "rgb_array"  # we render ourselves; Metaworld's renderer stays unused
        super().__init__(inner)
        self.frame_size = frame_size
        self.randomize_layout = randomize_layout
        if not 0.0 <= start_noise <= 0.2:
            raise ValueError(f"start_noise must be in [0, 0.2] metres, got {start_noise}")
        self.start_noise = start_noise
        self._rest_hand = np.array(inner.hand_init_pos, dtype=np.float64)
        self.fast_render = default_fast_render() if fast_render is None else fast_render
        self.camera = camera or DEFAULT_CAMERA
        self._camera_id = mujoco.mj_name2id(inner.model, mujoco.mjtObj.mjOBJ_CAMERA, self.camera)
        if self._camera_id < 0:
            cameras = [inner.model.camera(i).name for i in range(inner.model.ncam)]
            raise ValueError(f"unknown camera {self.camera!r}; cameras: {', '.join(cameras)}")
        self._reset_rng = np.random.default_rng(seed)
        self._renderer: mujoco.Renderer | None = None
        self._last = Measurement(success=False, progress=float("nan"))

    @property
    def sawyer(self) -> Any:
        return self.env.unwrapped

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        """`seed` reseeds the draws of layout (`randomize_layout`) and start (`start_noise`)."""
        if seed is not None:
            self._reset_rng = np.random.default_rng(seed)
        if self.randomize_layout:
            self.sawyer.set_task(self._tasks[int(self._reset_rng.integers(len(self._tasks)))])
        if self.start_noise > 0:
            offset = self._reset_rng.uniform(-self.start_noise, self.start_noise, 3)
            self.sawyer.hand_init_pos = np.clip(
                self._rest_hand + offset, self.sawyer.mocap_low, self.sawyer.mocap_high
            )
        obs, info = self.env.reset()
        # Metaworld reports its distances only from step(); evaluate the start state alike.
        reward, start = self.sawyer.evaluate_state(obs, _NO_ACTION)
        self._last = self._measurement(start, reward)
        return obs, info

    def step(self, action: np.ndarray) -> tuple[np.ndarray, Any, bool, bool, dict[str, Any]]:
        obs, reward, terminated, truncated, info = self.env.step(action)
        # After a simulator instability Metaworld reports a zero distance: keep the last.
        if not self.sawyer._did_see_sim_exception:
            self._last = self._measurement(info, float(reward))
        return obs, reward, terminated, truncated, info

    def measure(self) -> Measurement:
        return self._last

    def _measurement(self, info: dict[str, Any], reward: float) -> Measurement:
        success = bool(info["success"] > 0.5)
        if self.progress_kind == "shaped":
            return Measurement(success=success, progress=float(reward))
        return Measurement(success=success, progress=-float(info["obj_to_target"]))

    def render(self) -> np.ndarray:
        renderer = self._renderer or self._make_renderer()
        data = self.sawyer.data
        if renderer.model is not self.sawyer.model:
            sync_visual_fields(self.sawyer.model, renderer.model)
        renderer.update_scene(data, camera=self._camera_id)
        if self.fast_render:
            renderer.scene.flags[mujoco.mjtRndFlag.mjRND_SHADOW] = False
            renderer.scene.flags[mujoco.mjtRndFlag.mjRND_REFLECTION] = False
        camera_up_z = float(data.cam_xmat[self._camera_id][7])  # world z of the camera's y
        return upright(renderer.render(), camera_up_z)

    def _make_renderer(self) -> mujoco.Renderer:
        model = self.sawyer.model
        model.vis.global_.offwidth = max(model.vis.global_.offwidth, self.frame_size)
        model.vis.global_.offheight = max(model.vis.global_.offheight, self.frame_size)
        if self.fast_render:
            model.vis.quality.offsamples = 0  # read when the GL context is created
            # The renderer keeps its own model; update_scene reads the physics' data.
            model = coarse_render_model(model, cell_for_frame_size(self.frame_size))
        self._renderer = mujoco.Renderer(model, self.frame_size, self.frame_size)
        if not _open_tasks:
            atexit.unregister(_close_open_renderers)
            atexit.register(_close_open_renderers)
        _open_tasks.add(self)
        return self._renderer

    def close_renderer(self) -> None:
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None

    def close(self) -> None:
        self.close_renderer()
        super().close()
