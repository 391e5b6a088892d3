"""The classic-control tasks: continuous CartPole and MountainCarContinuous.

Both draw their frames with a small numpy rasteriser straight at the requested size
(antialiased by edge distance), which is several times faster than pygame at 600x400
followed by a resize. What never moves (track and cart, hill and flag) is drawn once per
frame size; a frame only adds the pole, or the car.
"""

from __future__ import annotations

import itertools
import math
from functools import lru_cache
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium.envs.classic_control.continuous_mountain_car import Continuous_MountainCarEnv
from gymnasium.spaces import Box

from goalladder.envs.wrappers import Measurement

WHITE = (255, 255, 255)
BLACK = (0, 0, 0)
POLE_BROWN = (202, 152, 101)
AXLE_BLUE = (129, 132, 203)
WHEEL_GREY = (128, 128, 128)
FLAG_YELLOW = (204, 204, 0)


# --- rasteriser -------------------------------------------------------------------------
# Points are (column, row) in pixels, rows growing downwards; pixel centres at +0.5.


def _blend(canvas: np.ndarray, r0: int, c0: int, coverage: np.ndarray, color: Any) -> None:
    """Paint `color` over the canvas block at (r0, c0) with per-pixel coverage in [0, 1]."""
    rows, cols = coverage.shape
    block = canvas[r0 : r0 + rows, c0 : c0 + cols].astype(np.float32)
    block += (np.asarray(color, np.float32) - block) * coverage[..., None]
    canvas[r0 : r0 + rows, c0 : c0 + cols] = (block + 0.5).astype(np.uint8)


def _pixel_grid(
    canvas: np.ndarray, lo: np.ndarray, hi: np.ndarray
) -> tuple[int, int, np.ndarray, np.ndarray] | None:
    """Pixel-centre coordinates of the canvas block covering the box [lo, hi] (col, row)."""
    height, width = canvas.shape[:2]
    c0, r0 = max(math.floor(lo[0]) - 1, 0), max(math.floor(lo[1]) - 1, 0)
    c1, r1 = min(math.ceil(hi[0]) + 1, width), min(math.ceil(hi[1]) + 1, height)
    if c0 >= c1 or r0 >= r1:
        return None
    cols = np.arange(c0, c1, dtype=np.float32) + 0.5
    rows = np.arange(r0, r1, dtype=np.float32) + 0.5
    return r0, c0, cols[None, :], rows[:, None]


def fill_convex(canvas: np.ndarray, points: np.ndarray, color: Any) -> None:
    """Fill a convex polygon; coverage is 0.5 + the distance to the nearest edge."""
    grid = _pixel_grid(canvas, points.min(axis=0), points.max(axis=0))
    if grid is None:
        return
    r0, c0, cols, rows = grid
    starts, ends = points, np.roll(points, -1, axis=0)
    edges = ends - starts
    # Left normals point inside for a polygon of positive (shoelace) area.
    area2 = float(np.sum(starts[:, 0] * ends[:, 1] - ends[:, 0] * starts[:, 1]))
    normals = np.stack([-edges[:, 1], edges[:, 0]], axis=1) * (1.0 if area2 > 0 else -1.0)
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    inside = np.full(np.broadcast_shapes(cols.shape, rows.shape), np.inf, np.float32)
    for (sx, sy), (nx, ny) in zip(starts, normals, strict=True):
        np.minimum(inside, (cols - sx) * nx + (rows - sy) * ny, out=inside)
    _blend(canvas, r0, c0, np.clip(inside + 0.5, 0.0, 1.0), color)


def fill_circle(canvas: np.ndarray, center: np.ndarray, radius: float, color: Any) -> None:
    grid = _pixel_grid(canvas, center - radius, center + radius)
    if grid is None:
        return
    r0, c0, cols, rows = grid
    distance = np.sqrt((cols - center[0]) ** 2 + (rows - center[1]) ** 2)
    _blend(canvas, r0, c0, np.clip(radius + 0.5 - distance, 0.0, 1.0), color)


def draw_polyline(canvas: np.ndarray, points: np.ndarray, width: float, color: Any) -> None:
    """A line of the given width through the points (coverage from the nearest segment)."""
    half = width / 2
    grid = _pixel_grid(canvas, points.min(axis=0) - half, points.max(axis=0) + half)
    if grid is None:
        return
    r0, c0, cols, rows = grid
    nearest = np.full(np.broadcast_shapes(cols.shape, rows.shape), np.inf, np.float32)
    for start, end in itertools.pairwise(points):
        direction = end - start
        length2 = max(float(direction @ direction), 1e-12)
        along = ((cols - start[0]) * direction[0] + (rows - start[1]) * direction[1]) / length2
        along = np.clip(along, 0.0, 1.0)
        dx = cols - (start[0] + along * direction[0])
        dy = rows - (start[1] + along * direction[1])
        np.minimum(nearest, np.sqrt(dx * dx + dy * dy), out=nearest)
    _blend(canvas, r0, c0, np.clip(half + 0.5 - nearest, 0.0, 1.0), color)


def _box(left: float, bottom: float, right: float, top: float) -> np.ndarray:
    return np.array([[left, bottom], [left, top], [right, top], [right, bottom]])


def _rotate(points: np.ndarray, angle: float) -> np.ndarray:
    """Rotate (x, y) points counter-clockwise by `angle` radians (y up)."""
    cos, sin = math.cos(angle), math.sin(angle)
    return points @ np.array([[cos, sin], [-sin, cos]])


class _Scene:
    """Maps scene units (y up, origin bottom-left, `extent` units square) to pixels."""

    def __init__(self, extent: float, frame_size: int) -> None:
        self.extent = extent
        self.scale = frame_size / extent
        self.frame_size = frame_size

    def to_pixels(self, points: np.ndarray) -> np.ndarray:
        points = np.asarray(points, np.float64)
        return np.stack(
            [points[..., 0] * self.scale, (self.extent - points[..., 1]) * self.scale], axis=-1
        )

    def line_width(self, units: float) -> float:
        """Lines of the gym drawings stay at least a pixel wide at small frame sizes."""
        return max(units * self.scale, 1.0)

    def blank(self) -> np.ndarray:
        return np.full((self.frame_size, self.frame_size, 3), 255, np.uint8)


# --- CartPole ---------------------------------------------------------------------------

GRAVITY = 9.8
CART_MASS = 1.0
POLE_MASS = 0.1
POLE_HALF_LENGTH = 0.5
FORCE_SCALE = 10.0
TAU = 0.02
THETA_LIMIT = math.radians(30.0)
X_LIMIT = 0.8 * 2.4
SUCCESS_DEGREES = 5.0


def cartpole_derivatives(state: np.ndarray, force: float) -> np.ndarray:
    """d/dt of (x, x_dot, theta, theta_dot): gymnasium's CartPole equations."""
    _, x_dot, theta, theta_dot = state
    total_mass = CART_MASS + POLE_MASS
    cos, sin = math.cos(theta), math.sin(theta)
    temp = (force + POLE_MASS * POLE_HALF_LENGTH * theta_dot**2 * sin) / total_mass
    theta_acc = (GRAVITY * sin - cos * temp) / (
        POLE_HALF_LENGTH * (4.0 / 3.0 - POLE_MASS * cos**2 / total_mass)
    )
    x_acc = temp - POLE_MASS * POLE_HALF_LENGTH * theta_acc * cos / total_mass
    return np.array([x_dot, x_acc, theta_dot, theta_acc])


def cartpole_step(state: np.ndarray, action: float) -> np.ndarray:
    """One Euler step (tau = 0.02) under force 10 * action, then the end stops.

    The pole angle stops at +-30 degrees and the cart at +-0.8 * 2.4 (no termination, as
    in the VLM papers' CartPole); a stop also kills the velocity pushing into it, so a
    pinned coordinate does not keep a growing velocity.
    """
    x, x_dot, theta, theta_dot = state + TAU * cartpole_derivatives(state, FORCE_SCALE * action)
    if abs(x) >= X_LIMIT:
        x = math.copysign(X_LIMIT, x)
        x_dot = 0.0 if x_dot * x > 0 else x_dot
    if abs(theta) >= THETA_LIMIT:
        theta = math.copysign(THETA_LIMIT, theta)
        theta_dot = 0.0 if theta_dot * theta > 0 else theta_dot
    return np.array([x, x_dot, theta, theta_dot])


# Gym's drawing, in its pixels: 600 px for the 4.8 m world (125 px a metre). The frame is a
# 200 x 200 window centred on the cart, the track 40 px above the window's bottom.
_CART_WINDOW = 200.0
_TRACK_Y = 40.0
_CART_W, _CART_H = 50.0, 30.0
_POLE_W = 10.0
_POLE_LEN = 125.0 * 2 * POLE_HALF_LENGTH
_AXLE_Y = _TRACK_Y + _CART_H / 4


@lru_cache(maxsize=8)
def _cartpole_background(frame_size: int) -> np.ndarray:
    """White window with the track and the cart, which stays centred."""
    scene = _Scene(_CART_WINDOW, frame_size)
    canvas = scene.blank()
    track = scene.to_pixels(np.array([[0.0, _TRACK_Y], [_CART_WINDOW, _TRACK_Y]]))
    draw_polyline(canvas, track, scene.line_width(1.0), BLACK)
    mid, half_w, half_h = _CART_WINDOW / 2, _CART_W / 2, _CART_H / 2
    cart = _box(mid - half_w, _TRACK_Y - half_h, mid + half_w, _TRACK_Y + half_h)
    fill_convex(canvas, scene.to_pixels(cart), BLACK)
    canvas.flags.writeable = False
    return canvas


def draw_cartpole(theta: float, frame_size: int) -> np.ndarray:
    scene = _Scene(_CART_WINDOW, frame_size)
    canvas = _cartpole_background(frame_size).copy()
    half = _POLE_W / 2
    pole = _box(-half, -half, half, _POLE_LEN - half)
    pivot = np.array([_CART_WINDOW / 2, _AXLE_Y])
    # Positive theta leans the pole towards +x, as in gymnasium.
    fill_convex(canvas, scene.to_pixels(_rotate(pole, -theta) + pivot), POLE_BROWN)
    fill_circle(canvas, scene.to_pixels(pivot), half * scene.scale, AXLE_BLUE)
    return canvas


class ContinuousCartPoleEnv(gym.Env[np.ndarray, np.ndarray]):
    """CartPole with a continuous force, end stops instead of termination, reward -|theta|
    in degrees, success |theta| < 5 degrees. The frame follows the cart."""

    metadata = {"render_modes": ["rgb_array"], "render_fps": 50}  # noqa: RUF012 (gym's API)

    def __init__(self, frame_size: int = 64) -> None:
        self.render_mode = "rgb_array"
        self.frame_size = frame_size
        self.action_space = Box(-1.0, 1.0, shape=(1,), dtype=np.float32)
        high = np.array([X_LIMIT, np.inf, THETA_LIMIT, np.inf], dtype=np.float32)
        self.observation_space = Box(-high, high, dtype=np.float32)
        self.state = np.zeros(4)

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        super().reset(seed=seed)
        self.state = self.np_random.uniform(-0.05, 0.05, size=4)
        return self.state.astype(np.float32), {}

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        force = float(np.clip(np.asarray(action, np.float64).reshape(-1)[0], -1.0, 1.0))
        self.state = cartpole_step(self.state, force)
        return self.state.astype(np.float32), self.angle_degrees_penalty(), False, False, {}

    def angle_degrees_penalty(self) -> float:
        return -abs(math.degrees(self.state[2]))

    def measure(self) -> Measurement:
        progress = self.angle_degrees_penalty()
        return Measurement(success=-progress < SUCCESS_DEGREES, progress=progress)

    def render(self) -> np.ndarray:
        return draw_cartpole(float(self.state[2]), self.frame_size)


# --- MountainCar ------------------------------------------------------------------------

# Gym's 600 x 400 drawing, padded with white above to a 600 x 600 square.
_MC_WIDTH = 600.0
_MC_MIN_X, _MC_MAX_X = -1.2, 0.6
_MC_SCALE = _MC_WIDTH / (_MC_MAX_X - _MC_MIN_X)
_MC_GOAL_X = 0.45
_CAR_W, _CAR_H, _CLEARANCE = 40.0, 20.0, 10.0


def hill_height(position: np.ndarray | float) -> np.ndarray:
    return np.sin(3 * np.asarray(position)) * 0.45 + 0.55


def _hill_point(position: float) -> np.ndarray:
    return np.array([(position - _MC_MIN_X) * _MC_SCALE, float(hill_height(position)) * _MC_SCALE])


@lru_cache(maxsize=8)
def _mountaincar_background(frame_size: int) -> np.ndarray:
    """The hill and the yellow flag."""
    scene = _Scene(_MC_WIDTH, frame_size)
    canvas = scene.blank()
    xs = np.linspace(_MC_MIN_X, _MC_MAX_X, 100)
    hill = np.stack([(xs - _MC_MIN_X) * _MC_SCALE, hill_height(xs) * _MC_SCALE], axis=1)
    draw_polyline(canvas, scene.to_pixels(hill), scene.line_width(1.0), BLACK)
    foot = _hill_point(_MC_GOAL_X)
    top = foot + np.array([0.0, 50.0])
    draw_polyline(canvas, scene.to_pixels(np.stack([foot, top])), scene.line_width(1.0), BLACK)
    flag = np.stack([top, top + np.array([0.0, -10.0]), top + np.array([25.0, -5.0])])
    fill_convex(canvas, scene.to_pixels(flag), FLAG_YELLOW)
    canvas.flags.writeable = False
    return canvas


def draw_mountaincar(position: float, frame_size: int) -> np.ndarray:
    scene = _Scene(_MC_WIDTH, frame_size)
    canvas = _mountaincar_background(frame_size).copy()
    tilt = math.cos(3 * position)
    base = _hill_point(position) + np.array([0.0, _CLEARANCE])
    half = _CAR_W / 2
    body = _box(-half, 0.0, half, _CAR_H)
    fill_convex(canvas, scene.to_pixels(_rotate(body, tilt) + base), BLACK)
    wheels = _rotate(np.array([[_CAR_W / 4, 0.0], [-_CAR_W / 4, 0.0]]), tilt) + base
    for wheel in scene.to_pixels(wheels):
        fill_circle(canvas, wheel, _CAR_H / 2.5 * scene.scale, WHEEL_GREY)
    return canvas


class MountainCarEnv(Continuous_MountainCarEnv):
    """gymnasium's MountainCarContinuous-v0 (dynamics, reward, terminal at the flag) with
    the same scene drawn at the frame size; success is position >= 0.45."""

    def __init__(self, frame_size: int = 64) -> None:
        super().__init__(render_mode="rgb_array")
        self.frame_size = frame_size

    def measure(self) -> Measurement:
        position = float(self.state[0])
        return Measurement(success=position >= self.goal_position, progress=position)

    def render(self) -> np.ndarray:
        return draw_mountaincar(float(self.state[0]), self.frame_size)


def make_classic(name: str, *, seed: int, frame_size: int) -> gym.Env:
    """The core env of a classic task, seeded so that plain `reset()` calls reproduce."""
    env: gym.Env
    if name == "cartpole":
        env = ContinuousCartPoleEnv(frame_size)
    elif name == "mountaincar":
        env = MountainCarEnv(frame_size)
    else:
        raise ValueError(f"not a classic task: {name!r}")
    env.reset(seed=seed)
    env.action_space.seed(seed)
    return env
