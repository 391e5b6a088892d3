"""Frames/s of `render()` and steps/s of `step()` for the tasks, on this machine.

    python benchmarks/env_speed.py [--seconds 1.0] [--tasks cartpole mountaincar drawer-open]

Render figures are for `render()` alone (state fixed), at 64 and 256 px; Metaworld with
fast_render on and off. Step figures are `step()` alone with random actions (no render).
MountainCar is also timed the way gymnasium draws it (pygame 600x400, padded, resized),
for comparison.
"""

from __future__ import annotations

import argparse
import time
from collections.abc import Callable

import numpy as np

from goalladder.envs import ENV_SPECS, make_env


def calls_per_second(fn: Callable[[], object], seconds: float) -> float:
    fn()  # warm-up (GL context, cached backgrounds)
    calls, start = 0, time.perf_counter()
    while (elapsed := time.perf_counter() - start) < seconds or calls < 5:
        fn()
        calls += 1
    return calls / elapsed


def step_rate(name: str, seconds: float) -> float:
    env = make_env(name, seed=0)
    env.reset()
    rng = np.random.default_rng(0)

    def step() -> None:
        action = rng.uniform(-1, 1, env.action_space.shape).astype(np.float32)
        if any(env.step(action)[2:4]):
            env.reset()

    rate = calls_per_second(step, seconds)
    env.close()
    return rate


def render_rate(name: str, frame_size: int, fast_render: bool | None, seconds: float) -> float:
    env = make_env(name, seed=0, frame_size=frame_size, fast_render=fast_render)
    env.reset()
    rate = calls_per_second(env.render, seconds)
    env.close()
    return rate


def gymnasium_mountaincar_rate(frame_size: int, seconds: float) -> float | None:
    try:
        import gymnasium as gym
        from PIL import Image
    except ImportError:
        return None
    env = gym.make("MountainCarContinuous-v0", render_mode="rgb_array")
    env.reset(seed=0)

    def render() -> None:
        square = np.full((600, 600, 3), 255, np.uint8)
        square[200:] = np.asarray(env.render())
        Image.fromarray(square).resize((frame_size, frame_size), Image.Resampling.BILINEAR)

    rate = calls_per_second(render, seconds)
    env.close()
    return rate


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=1.0, help="time per measurement")
    parser.add_argument("--tasks", nargs="+", default=["cartpole", "mountaincar", "drawer-open"])
    args = parser.parse_args()
    print(f"{'task':<22}{'what':<34}{'per second':>12}")
    for name in args.tasks:
        print(f"{name:<22}{'step only':<34}{step_rate(name, args.seconds):>12.0f}")
        modes: tuple[bool | None, ...] = (
            (True, False) if ENV_SPECS[name].suite == "metaworld" else (None,)
        )
        for frame_size in (64, 256):
            for fast in modes:
                what = f"render {frame_size}px"
                what += "" if fast is None else f" fast_render={fast}"
                rate = render_rate(name, frame_size, fast, args.seconds)
                print(f"{name:<22}{what:<34}{rate:>12.0f}")
            if name == "mountaincar":
                reference = gymnasium_mountaincar_rate(frame_size, args.seconds)
                if reference is not None:
                    what = f"gymnasium pygame+resize {frame_size}px"
                    print(f"{name:<22}{what:<34}{reference:>12.0f}")


if __name__ == "__main__":
    main()
