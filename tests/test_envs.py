"""The seven tasks against the contract the trainer and the simulated teacher rely on."""

from __future__ import annotations

import importlib.util
import math
from collections.abc import Iterator
from typing import Any

import gymnasium as gym
import numpy as np
import pytest

from goalladder.envs import ENV_SPECS, UnknownEnvError, expert_policy, make_env
from goalladder.envs.classic import cartpole_step, draw_cartpole, draw_mountaincar

CLASSIC = ["cartpole", "mountaincar"]
METAWORLD = ["drawer-open", "drawer-close", "sweep-into", "window-open", "button-press-topdown"]
ALL = CLASSIC + METAWORLD
# Metaworld's success thresholds on its distance to success (anchors.md), read independently
# of our code: success must be exactly "minus progress within the threshold".
SUCCESS_DISTANCE = {
    "drawer-open": 0.03,
    "drawer-close": 0.065,
    "sweep-into": 0.05,
    "window-open": 0.05,
    "button-press-topdown": 0.024,
}


def _has_metaworld() -> bool:
    # find_spec, not import: importing metaworld loads MuJoCo before a GL backend is chosen
    return importlib.util.find_spec("metaworld") is not None


def _param(name: str) -> object:
    if name in METAWORLD and not _has_metaworld():
        return pytest.param(name, marks=pytest.mark.skip(reason="metaworld not installed"))
    return name


@pytest.fixture(scope="module", params=[_param(name) for name in ALL])
def env(request: pytest.FixtureRequest) -> Iterator[gym.Env]:
    environment = make_env(request.param, seed=0, frame_size=64)
    yield environment
    environment.close()


@pytest.fixture(scope="module")
def expert_run(env: gym.Env) -> dict[str, object]:
    """One expert episode from a state that is not a success, to its end.

    CartPole starts upright (a success), so its episode begins with 15 pushes that topple
    the pole before the expert takes over."""
    policy = expert_policy(env)
    obs, info = env.reset()
    infos = [info]
    if _name(env) == "cartpole":
        for _ in range(15):
            obs, _, _, _, info = env.step(np.ones(1, np.float32))
            infos.append(info)
    expert_from, start_frame = len(infos) - 1, _frame(env)
    success_frame, truncated, terminated = None, False, False
    while not (terminated or truncated):
        obs, _, terminated, truncated, info = env.step(policy(obs))
        infos.append(info)
        if info["success"] and success_frame is None:
            success_frame = _frame(env)
    return {
        "infos": infos,
        "expert_from": expert_from,
        "start_frame": start_frame,
        "success_frame": success_frame,
        "terminated": terminated,
        "truncated": truncated,
    }


def _name(env: gym.Env) -> str:
    return env.get_wrapper_attr("task").name


def _frame(env: gym.Env) -> np.ndarray:
    frame = env.render()
    assert isinstance(frame, np.ndarray)
    return frame


def _model(env: gym.Env) -> Any:
    """The MuJoCo model of a Metaworld task (its env class is `env.unwrapped`)."""
    sawyer: Any = env.unwrapped
    return sawyer.model


# --- registry ---------------------------------------------------------------------------


def test_specs_follow_the_paper() -> None:
    assert list(ENV_SPECS) == ALL
    assert ENV_SPECS["cartpole"].instruction == "is pole balanced upright"
    assert "yellow flag" in ENV_SPECS["mountaincar"].instruction
    assert ENV_SPECS["drawer-open"].vlmrm_prompt == "open drawer"
    assert ENV_SPECS["sweep-into"].roboclip_prompt == "robot pushing green cube into a hole"
    assert [s.name for s in ENV_SPECS.values() if s.terminates] == ["mountaincar"]
    assert {s.name: s.max_episode_steps for s in ENV_SPECS.values() if s.suite == "gym"} == {
        "cartpole": 100,
        "mountaincar": 999,
    }
    assert all(ENV_SPECS[n].max_episode_steps == 500 for n in METAWORLD)
    assert all(ENV_SPECS[n].roboclip_prompt is None for n in CLASSIC)


def test_unknown_name_lists_the_valid_ones() -> None:
    with pytest.raises(UnknownEnvError) as raised:
        make_env("drawer-open-v3")
    assert isinstance(raised.value, KeyError) and isinstance(raised.value, ValueError)
    message = str(raised.value)
    assert "\n" not in message and "drawer-open-v3" in message
    assert all(name in message for name in ALL)


@pytest.mark.parametrize("frame_size", [31, 513])
def test_frame_size_out_of_range(frame_size: int) -> None:
    with pytest.raises(ValueError, match="frame_size"):
        make_env("cartpole", frame_size=frame_size)


# --- every task -------------------------------------------------------------------------


def test_reset_step_render_contract(env: gym.Env) -> None:
    name = _name(env)
    obs_dim = {"cartpole": 4, "mountaincar": 2}.get(name, 39)
    assert env.observation_space.shape == (obs_dim,)
    assert env.observation_space.dtype == np.float32
    assert isinstance(env.action_space, gym.spaces.Box)
    assert np.all(env.action_space.low == -1) and np.all(env.action_space.high == 1)
    assert env.render_mode == "rgb_array"

    obs, info = env.reset()
    assert obs.dtype == np.float32 and obs.shape == (obs_dim,)
    assert isinstance(info["success"], bool) and math.isfinite(info["progress"])
    for _ in range(3):
        obs, reward, terminated, truncated, info = env.step(env.action_space.sample())
        assert obs.dtype == np.float32 and obs.shape == (obs_dim,)
        assert isinstance(reward, float) and math.isfinite(reward)
        assert isinstance(info["success"], bool) and math.isfinite(info["progress"])
        assert not (terminated or truncated)
    frame = _frame(env)
    assert frame.shape == (64, 64, 3) and frame.dtype == np.uint8
    assert frame.std() > 5  # a picture, not a blank


def test_expert_reaches_success_and_progress_rises(
    env: gym.Env, expert_run: dict[str, object]
) -> None:
    infos, expert_from = expert_run["infos"], expert_run["expert_from"]
    assert isinstance(infos, list) and isinstance(expert_from, int)
    start = infos[expert_from]
    assert not start["success"]
    success = next(info for info in infos[expert_from:] if info["success"])
    assert success["progress"] > start["progress"]
    threshold = SUCCESS_DISTANCE.get(_name(env))
    if threshold is not None:  # Metaworld's success is its distance within its threshold
        assert all(info["success"] == (-info["progress"] <= threshold + 1e-12) for info in infos)


def test_episode_ends_as_specified(env: gym.Env, expert_run: dict[str, object]) -> None:
    infos = expert_run["infos"]
    assert isinstance(infos, list)
    if _name(env) == "mountaincar":  # gymnasium's terminal at the flag
        assert expert_run["terminated"] and not expert_run["truncated"]
        assert infos[-1]["success"]
    else:
        assert expert_run["truncated"] and not expert_run["terminated"]
        assert len(infos) - 1 == env.get_wrapper_attr("task").max_episode_steps


def test_success_frame_differs_from_start_frame(expert_run: dict[str, object]) -> None:
    start, success = expert_run["start_frame"], expert_run["success_frame"]
    assert isinstance(start, np.ndarray) and isinstance(success, np.ndarray)
    assert success.shape == start.shape
    assert np.abs(success.astype(int) - start).mean() > 0.1


def test_same_seed_same_start_other_seed_differs(env: gym.Env) -> None:
    name = _name(env)

    def first_steps(seed: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        other = make_env(name, seed=seed, frame_size=32)
        obs, _ = other.reset()
        step_obs = other.step(np.full(other.action_space.shape, 0.5, np.float32))[0]
        frame = _frame(other)
        other.close()
        return obs, step_obs, frame

    for first, again in zip(first_steps(0), first_steps(0), strict=True):
        np.testing.assert_array_equal(first, again)
    other_seed = make_env(name, seed=1)
    assert not np.array_equal(first_steps(0)[0], other_seed.reset()[0])
    other_seed.close()


# --- classic tasks ----------------------------------------------------------------------


def test_cartpole_follows_gymnasium_dynamics() -> None:
    from gymnasium.envs.classic_control.cartpole import CartPoleEnv

    reference = CartPoleEnv()
    reference.reset(seed=0)
    state = np.array([0.1, -0.2, 0.05, 0.3])
    reference.state = state.copy()
    expected = reference.step(1)[0]  # force +10, Euler, tau 0.02
    np.testing.assert_allclose(cartpole_step(state, 1.0), expected, rtol=1e-6)


def test_cartpole_stops_at_thirty_degrees_without_terminating() -> None:
    env = make_env("cartpole", seed=0)
    env.reset()
    for _ in range(60):
        obs, reward, terminated, _, info = env.step(np.array([1.0], np.float32))
        assert not terminated
    assert math.degrees(obs[2]) == pytest.approx(-30.0, abs=1e-4)
    assert reward == pytest.approx(-30.0, abs=1e-3) == info["progress"]
    assert not info["success"] and abs(obs[0]) <= 0.8 * 2.4 + 1e-6


def test_cartpole_pole_stands_above_the_cart_and_leans_with_theta() -> None:
    def pole_and_cart(theta: float) -> tuple[np.ndarray, np.ndarray]:
        frame = draw_cartpole(theta, 128).astype(int)
        brown = np.argwhere(np.abs(frame - [202, 152, 101]).sum(-1) < 40)
        black = np.argwhere(frame.sum(-1) < 60)
        return brown, black

    brown, black = pole_and_cart(0.0)
    assert brown[:, 0].mean() < black[:, 0].mean() - 20  # pole above the cart (rows down)
    assert abs(brown[:, 1].mean() - black[:, 1].mean()) < 2  # frame centred on the cart
    leaning, _ = pole_and_cart(math.radians(20))
    top = leaning[leaning[:, 0] < leaning[:, 0].min() + 5]
    assert top[:, 1].mean() > black[:, 1].mean() + 10  # positive theta leans to the right


def _yellow_centre(frame: np.ndarray) -> np.ndarray:
    yellow = (frame[..., 0] > 150) & (frame[..., 1] > 150) & (frame[..., 2] < 100)
    return np.argwhere(yellow).mean(axis=0)


def test_mountaincar_draws_gymnasiums_scene() -> None:
    pytest.importorskip("pygame")
    from PIL import Image

    reference: Any = gym.make("MountainCarContinuous-v0", render_mode="rgb_array").unwrapped
    reference.reset(seed=0)
    for position in (-1.0, -0.5, 0.3):
        reference.state = np.array([position, 0.0])
        padded = np.full((600, 600, 3), 255, np.uint8)  # gym's 600x400, white above
        padded[200:] = reference.render()
        theirs = np.asarray(Image.fromarray(padded).resize((128, 128), Image.Resampling.BILINEAR))
        ours = draw_mountaincar(position, 128)
        car_theirs = np.argwhere(theirs.astype(int).sum(-1) < 150).mean(axis=0)
        car_ours = np.argwhere(ours.astype(int).sum(-1) < 150)
        # our hill line is darker: keep only the pixels near their car
        car_ours = car_ours[np.abs(car_ours - car_theirs).max(axis=1) < 8].mean(axis=0)
        np.testing.assert_allclose(car_ours, car_theirs, atol=1.5)
        np.testing.assert_allclose(_yellow_centre(ours), _yellow_centre(theirs), atol=1.5)
    reference.close()


# --- Metaworld --------------------------------------------------------------------------

metaworld_only = pytest.mark.skipif(not _has_metaworld(), reason="metaworld not installed")


def _hand_pixels(env: gym.Env) -> np.ndarray:
    """Pixels of the gripper: the frame against the same frame with the gripper hidden."""
    model = _model(env)
    gripper = model.body("right_hand").id

    def under_gripper(body: int) -> bool:
        while body != 0:
            if body == gripper:
                return True
            body = model.body_parentid[body]
        return False

    geoms = [g for g in range(model.ngeom) if under_gripper(model.geom_bodyid[g])]
    return _pixels_of(env, geoms)


def _pixels_of(env: gym.Env, geoms: list[int]) -> np.ndarray:
    model = _model(env)
    shown = _frame(env).astype(int)
    groups = model.geom_group[geoms].copy()
    model.geom_group[geoms] = 5  # a group MuJoCo does not draw by default
    hidden = _frame(env).astype(int)
    model.geom_group[geoms] = groups
    return np.argwhere(np.abs(shown - hidden).sum(-1) > 30)


def _hand_after(env: gym.Env, action: list[float]) -> tuple[np.ndarray, np.ndarray]:
    obs, _ = env.reset()
    for _ in range(15):
        obs = env.step(np.array(action, np.float32))[0]
    return obs[:3], _hand_pixels(env).mean(axis=0)


@metaworld_only
def test_metaworld_frame_is_upright_and_unmirrored() -> None:
    """Default camera (front-left corner, looking along +x+y): world up is image up, and
    world +x runs to the viewer's right; the table lies below the hand."""
    env = make_env("drawer-open", seed=0, frame_size=64)
    start_pos, start_px = _hand_after(env, [0, 0, 0, 0])
    up_pos, up_px = _hand_after(env, [0, 0, 1, 0])
    right_pos, right_px = _hand_after(env, [1, 0, 0, 0])
    assert up_pos[2] > start_pos[2] + 0.05 and right_pos[0] > start_pos[0] + 0.05
    assert up_px[0] < start_px[0] - 2  # rows grow downwards
    assert right_px[1] > start_px[1] + 2
    env.reset()
    model = _model(env)
    table = [g for g in range(model.ngeom) if model.geom_bodyid[g] == model.body("tablelink").id]
    assert _pixels_of(env, table)[:, 0].mean() > start_px[0] + 5
    env.close()


@metaworld_only
@pytest.mark.parametrize("camera", ["corner2", "corner3", "corner4"])
def test_other_corner_cameras_are_upright(camera: str) -> None:
    env = make_env("drawer-open", seed=0, frame_size=64, camera=camera)
    _, start_px = _hand_after(env, [0, 0, 0, 0])
    _, up_px = _hand_after(env, [0, 0, 1, 0])
    assert up_px[0] < start_px[0] - 2
    env.close()


@metaworld_only
def test_unknown_camera() -> None:
    with pytest.raises(ValueError, match="corner"):
        make_env("drawer-open", camera="nowhere")


@metaworld_only
def test_layout_fixed_per_seed_or_drawn_per_episode() -> None:
    def object_positions(env: gym.Env, resets: int) -> list[np.ndarray]:
        return [env.reset()[0][4:7].copy() for _ in range(resets)]

    fixed = object_positions(make_env("drawer-open", seed=1), 3)
    assert all(np.array_equal(fixed[0], pos) for pos in fixed)
    drawn = object_positions(make_env("drawer-open", seed=1, randomize_layout=True), 6)
    assert len({tuple(pos) for pos in drawn}) > 1
    other_seed = object_positions(make_env("drawer-open", seed=2), 1)
    assert not np.array_equal(fixed[0], other_seed[0])


@metaworld_only
def test_start_noise_moves_the_hand_start_per_episode_and_repeats_with_the_seed() -> None:
    def hand_starts(env: gym.Env, seeds: list[int]) -> list[np.ndarray]:
        return [env.reset(seed=s)[0][:3].copy() for s in seeds]

    fixed = hand_starts(make_env("drawer-close", seed=0), [1, 2])
    assert np.allclose(fixed[0], fixed[1], atol=1e-6)
    env = make_env("drawer-close", seed=0, start_noise=0.05)
    starts = hand_starts(env, [1, 2, 3, 1])
    assert np.allclose(starts[0], starts[3])  # a seeded reset repeats
    assert min(np.linalg.norm(starts[0] - s) for s in starts[1:3]) > 0.005
    assert all(np.abs(s - fixed[0]).max() < 0.06 for s in starts)
    objects = [env.reset(seed=s)[0][4:7] for s in (1, 2)]
    assert np.allclose(objects[0], objects[1])  # the layout stays the seed's
    with pytest.raises(ValueError, match="start_noise"):
        make_env("drawer-close", start_noise=0.5)
    from goalladder.envs.metaworld_tasks import MetaworldTask

    with pytest.raises(ValueError, match="progress must be one of distance, shaped"):
        MetaworldTask("drawer-close", progress="dense")  # type: ignore[arg-type]


@metaworld_only
def test_shaped_progress_is_metaworlds_reward_and_rises_while_the_hand_reaches() -> None:
    distance = make_env("drawer-open", seed=0)
    shaped = make_env("drawer-open", seed=0, progress="shaped")
    expert = expert_policy(shaped)
    (obs, info), (_, distance_info) = shaped.reset(seed=0), distance.reset(seed=0)
    start_progress, start_distance = info["progress"], distance_info["progress"]
    for _ in range(15):  # the expert is still on its way to the handle
        action = expert(obs)
        obs, reward, *_, info = shaped.step(action)
        *_, distance_info = distance.step(action)
        assert info["progress"] == pytest.approx(reward)  # Metaworld's own dense reward
    assert distance_info["progress"] == pytest.approx(start_distance, abs=1e-3)  # not moved
    assert info["progress"] > start_progress + 0.2  # yet the shaped progress rose
    with pytest.raises(ValueError, match="Metaworld tasks only"):
        make_env("cartpole", progress="shaped")


@metaworld_only
def test_large_frames_and_full_quality_render() -> None:
    env = make_env("drawer-open", seed=0, frame_size=512, fast_render=False)
    env.reset()
    frame = _frame(env)
    assert frame.shape == (512, 512, 3) and frame.std() > 5
    env.close()


@metaworld_only
def test_coarse_render_model_looks_the_same_and_keeps_physics() -> None:
    import mujoco

    from goalladder.envs.mesh_lod import cell_for_frame_size, coarse_render_model

    env = make_env("drawer-close", seed=0, frame_size=64)
    env.reset()
    for _ in range(20):
        env.step(np.array([0.5, 0.3, -0.2, 0.0], np.float32))
    model = _model(env)
    faces_before = model.mesh_face.copy()
    coarse = coarse_render_model(model, cell_for_frame_size(64))
    assert coarse.mesh_facenum.sum() < model.mesh_facenum.sum() / 3
    assert np.array_equal(model.mesh_face, faces_before)  # physics' model untouched

    data = env.get_wrapper_attr("sawyer").data
    frames = []
    for render_model in (model, coarse):
        renderer = mujoco.Renderer(render_model, 64, 64)
        renderer.update_scene(data, camera="corner")
        frames.append(renderer.render().astype(np.int16))
        renderer.close()
    changed = np.abs(frames[0] - frames[1]).max(axis=-1) > 30
    assert frames[0].std() > 5 and changed.mean() < 0.03
    env.close()
