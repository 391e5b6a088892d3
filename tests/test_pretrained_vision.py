"""Pretrained encoders (CLIP, DINOv2) and the VLM-RM baseline, on tiny random models that
each test saves with save_pretrained and loads back through the project's loaders."""

import json
import math
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import torch
from tiny_models import CLIP_EMBED, save_tiny_clip, save_tiny_dinov2

from goalladder.baselines.configs import VLMRMConfig, check_vlm_rm
from goalladder.baselines.vlm_rm import (
    BASELINE_PROMPTS,
    VLMRMReward,
    build_vlm_rm,
    prompt_target,
    vlm_rm_reward,
)
from goalladder.envs import ENV_SPECS, make_env
from goalladder.errors import ConfigError
from goalladder.models.clip import ClipEncoder, load_clip
from goalladder.models.dinov2 import load_dinov2
from goalladder.models.encoders import (
    CLIP_WEIGHTS_ENV,
    DINOV2_WEIGHTS_ENV,
    check_frames,
    frame_encoder_weights,
    frames_to_pixels,
    load_frame_encoder,
)
from goalladder.models.weights import WeightsError, check_loadable, resolve_weights
from goalladder.rl.replay import ReplayBuffer

torch.set_num_threads(1)
CPU = torch.device("cpu")
EMBED = CLIP_EMBED


@pytest.fixture(scope="module")
def clip_dir(tmp_path_factory) -> Path:
    return save_tiny_clip(tmp_path_factory.mktemp("clip"))


@pytest.fixture(scope="module")
def dinov2_dir(tmp_path_factory) -> Path:
    return save_tiny_dinov2(tmp_path_factory.mktemp("dinov2"))


@pytest.fixture(scope="module")
def clip(clip_dir) -> ClipEncoder:
    return load_clip(clip_dir, CPU, batch_size=4)


@pytest.fixture(scope="module")
def cartpole_frames() -> np.ndarray:
    """Real 32-px CartPole frames: the upright start, then the pole falling."""
    env = make_env("cartpole", seed=0, frame_size=32)
    env.reset(seed=0)
    frames = [env.render()]
    for _ in range(30):
        env.step(np.array([1.0], dtype=np.float32))
        frames.append(env.render())
    env.close()
    return np.stack(frames[::6])  # 6 frames, start first, the most fallen last


def random_frames(n: int, h: int = 32, w: int = 32, seed: int = 0) -> np.ndarray:
    return np.random.default_rng(seed).integers(0, 256, (n, h, w, 3), dtype=np.uint8)


# -- encoders -------------------------------------------------------------------------------


def test_clip_embeddings_are_unit_deterministic_and_batch_free(clip):
    frames = random_frames(7)
    z = clip.encode_images(frames)
    assert z.shape == (7, EMBED) and z.dtype == torch.float32
    assert clip.feature_dim == EMBED and not clip.model.training
    torch.testing.assert_close(z.norm(dim=-1), torch.ones(7))
    assert torch.equal(z, clip.encode_images(frames))
    torch.testing.assert_close(clip.encode_images(frames, batch_size=7), z)  # 4+3 vs 7
    assert clip.encode_images(frames[:0]).shape == (0, EMBED)
    # Any frame size: the shortest side is resized to the model's input, then centre-cropped.
    assert clip.encode_images(random_frames(2, 64, 48)).shape == (2, EMBED)

    texts = clip.encode_texts(["pole and cart", "pole vertically upright on top of the cart"])
    assert texts.shape == (2, EMBED)
    torch.testing.assert_close(texts.norm(dim=-1), torch.ones(2))
    assert not torch.allclose(texts[0], texts[1])
    torch.testing.assert_close(clip.encode_texts(["pole and cart"])[0], texts[0])  # padding
    assert clip.encode_texts(["x " * 100]).shape == (1, EMBED)  # cut to the context


def test_dinov2_features_and_image_size(dinov2_dir):
    enc = load_dinov2(dinov2_dir, CPU, image_size=32)
    frames = random_frames(3, 64, 64)
    z = enc.encode_images(frames)
    assert z.shape == (3, 32) and enc.feature_dim == 32 and not enc.model.training
    assert torch.isfinite(z).all()
    assert torch.equal(z, enc.encode_images(frames))
    torch.testing.assert_close(enc.encode_images(frames, batch_size=1), z)
    # The CLS token after the final layernorm, taken by hand.
    pixels = frames_to_pixels(frames, 32, (0.485, 0.456, 0.406), (0.229, 0.224, 0.225), CPU)
    with torch.inference_mode():
        hidden = enc.model(pixel_values=pixels).last_hidden_state
    torch.testing.assert_close(z, hidden[:, 0])

    assert load_dinov2(dinov2_dir, CPU).image_size == 16 * 8  # 224 for 14-px patches
    with pytest.raises(WeightsError, match="multiple of its 8-px patch"):
        load_dinov2(dinov2_dir, CPU, image_size=30)


def test_load_frame_encoder_gives_both_kinds(clip_dir, dinov2_dir):
    for kind, path, dim in (("clip", clip_dir, EMBED), ("dinov2", dinov2_dir, 32)):
        enc = load_frame_encoder(kind, path, CPU, dinov2_image_size=16)
        assert enc.feature_dim == dim
        assert enc.encode_images(random_frames(2)).shape == (2, dim)
    with pytest.raises(WeightsError, match="holds a 'clip' model, not a 'dinov2'"):
        load_frame_encoder("dinov2", clip_dir, CPU)


def test_pixels_are_normalised_and_cropped():
    frame = np.full((1, 40, 64, 3), 128, dtype=np.uint8)
    frame[:, :, :8] = 0  # a strip at the left edge, cut off by the centre crop
    mean, std = (0.5, 0.4, 0.3), (0.2, 0.25, 0.5)
    x = frames_to_pixels(frame, 20, mean, std, CPU)
    assert x.shape == (1, 3, 20, 20)
    expected = (128 / 255 - torch.tensor(mean)) / torch.tensor(std)
    torch.testing.assert_close(x[0, :, 10, 10], expected)
    torch.testing.assert_close(x[0].amin(dim=(1, 2)), expected)  # the dark strip is gone
    for bad in (np.zeros((2, 8, 8, 3), np.float32), np.zeros((8, 8, 3), np.uint8)):
        with pytest.raises(ValueError, match=r"\(N, H, W, 3\) uint8"):
            check_frames(bad)


def test_transformers_is_not_imported_by_the_config_modules():
    code = (
        "import sys, goalladder.baselines.vlm_rm, goalladder.models.encoders, "
        "goalladder.models.clip, goalladder.models.dinov2; "
        "sys.exit('transformers' in sys.modules)"
    )
    import subprocess

    assert subprocess.run([sys.executable, "-c", code], timeout=60).returncode == 0


# -- weights --------------------------------------------------------------------------------


def _one_line(e: pytest.ExceptionInfo) -> str:
    message = str(e.value)
    assert "\n" not in message
    return message


def test_weights_errors_are_one_line_and_say_what_to_do(tmp_path, monkeypatch, clip_dir):
    monkeypatch.delenv(CLIP_WEIGHTS_ENV, raising=False)
    with pytest.raises(WeightsError) as e:
        resolve_weights(None, CLIP_WEIGHTS_ENV, "VLM-RM", flag="--vlm-rm.weights", hint="a CLIP")
    assert CLIP_WEIGHTS_ENV in _one_line(e) and "--vlm-rm.weights" in str(e.value)
    with pytest.raises(ConfigError) as c:
        check_vlm_rm(VLMRMConfig())
    assert CLIP_WEIGHTS_ENV in _one_line(c) and "laion/CLIP" in str(c.value)

    monkeypatch.setenv(CLIP_WEIGHTS_ENV, str(clip_dir))
    assert resolve_weights(None, CLIP_WEIGHTS_ENV, "x") == clip_dir
    assert resolve_weights(tmp_path, CLIP_WEIGHTS_ENV, "x") == tmp_path  # the flag wins
    check_vlm_rm(VLMRMConfig())

    missing = tmp_path / "nowhere"
    with pytest.raises(ConfigError) as c:
        check_vlm_rm(VLMRMConfig(weights=missing))
    assert "does not exist" in _one_line(c) and str(missing) in str(c.value)

    empty = tmp_path / "empty"
    empty.mkdir()
    with pytest.raises(WeightsError) as e:
        check_loadable(empty)
    assert "no config.json" in _one_line(e) and str(empty) in str(e.value)

    (empty / "config.json").write_text(json.dumps({"model_type": "clip"}))
    with pytest.raises(WeightsError, match="no weights file"):
        check_loadable(empty)
    (empty / "model.safetensors").write_text("version https://git-lfs.github.com/spec/v1\n")
    with pytest.raises(WeightsError, match="git-lfs pointer"):
        check_loadable(empty)
    (empty / "model.safetensors").write_bytes(b"\0" * 2048)  # present but not loadable
    with pytest.raises(WeightsError, match="no tokenizer"):
        check_loadable(empty, model_type="clip", needs_tokenizer=True)
    for name in ("vocab.json", "merges.txt"):
        (empty / name).write_bytes((clip_dir / name).read_bytes())
    assert check_loadable(empty, model_type="clip", needs_tokenizer=True) == empty
    with pytest.raises(WeightsError) as e:
        load_clip(empty, CPU)
    assert _one_line(e).startswith(f"cannot load CLIP from {empty}")

    monkeypatch.delenv(DINOV2_WEIGHTS_ENV, raising=False)
    with pytest.raises(WeightsError) as e:
        frame_encoder_weights("dinov2", None, flag="--goalladder.encoder-weights")
    assert DINOV2_WEIGHTS_ENV in _one_line(e) and "facebook/dinov2" in str(e.value)
    monkeypatch.setenv(DINOV2_WEIGHTS_ENV, str(clip_dir))
    with pytest.raises(WeightsError, match="holds a 'clip' model"):
        frame_encoder_weights("dinov2", None)
    assert frame_encoder_weights("clip", None) == clip_dir


def test_vlm_rm_config_checks():
    for cfg, message in (
        (VLMRMConfig(alpha=1.5), "alpha must be in"),
        (VLMRMConfig(batch_size=0), "batch-size must be positive"),
        (VLMRMConfig(goal_prompt=" "), "goal-prompt is empty"),
        (VLMRMConfig(goal_prompt="cart", baseline_prompt="cart"), "are the same"),
    ):
        with pytest.raises(ConfigError, match=message):
            check_vlm_rm(cfg)
    assert set(BASELINE_PROMPTS) == set(ENV_SPECS)


# -- the VLM-RM reward ----------------------------------------------------------------------


def test_vlm_rm_reward_by_hand():
    t, b = torch.tensor([0.0, 1.0]), torch.tensor([1.0, 0.0])
    x = torch.tensor([[0.6, 0.8]])
    # x - t = (0.6, -0.2); u = d/|d| = (-1, 1)/sqrt(2); (x - t).u = -0.8/sqrt(2).
    # alpha 0: 1 - |x - t|^2/2 = 1 - 0.40/2 = x.t = 0.8 (cosine similarity).
    # alpha 1: (x - t)P = (0.4, -0.4): 1 - 0.32/2 = 0.84.
    # alpha 0.5: (x - t)P = (0.5, -0.3): 1 - 0.34/2 = 0.83.
    for alpha, expected in ((0.0, 0.8), (1.0, 0.84), (0.5, 0.83)):
        torch.testing.assert_close(vlm_rm_reward(x, t, b, alpha), torch.tensor([expected]))
    # Unnormalised inputs are normalised first.
    torch.testing.assert_close(vlm_rm_reward(3 * x, 2 * t, 5 * b, 0.5), torch.tensor([0.83]))

    # alpha 1 sees only the component along d: e3 and (e1 + e2)/sqrt(2) are both orthogonal
    # to d = e1 - e2, so they score alike there, though only the second is near t = e1.
    e = torch.eye(3)
    xs = torch.stack([e[2], (e[0] + e[1]) / math.sqrt(2)])
    torch.testing.assert_close(vlm_rm_reward(xs, e[0], e[1], 1.0), torch.tensor([0.75, 0.75]))
    torch.testing.assert_close(
        vlm_rm_reward(xs, e[0], e[1], 0.0), torch.tensor([0.0, 1 / math.sqrt(2)])
    )


def test_vlm_rm_reward_matches_the_projection_matrix():
    g = torch.Generator().manual_seed(0)
    x, goals, baselines = (torch.randn(n, 8, generator=g) for n in (5, 3, 2))
    t, b = prompt_target(goals), prompt_target(baselines)
    assert math.isclose(float(t.norm()), 1.0, rel_tol=1e-6)
    xn = x / x.norm(dim=-1, keepdim=True)
    d = (t - b)[None]
    for alpha in (0.0, 0.3, 1.0):
        p = alpha * d.T @ d / d.norm() ** 2 + (1 - alpha) * torch.eye(8)
        expected = 1 - ((xn - t) @ p).norm(dim=-1) ** 2 / 2
        torch.testing.assert_close(vlm_rm_reward(x, goals, baselines, alpha), expected)
        assert (vlm_rm_reward(x, goals, baselines, alpha).abs() <= 1).all()
    with pytest.raises(ValueError, match="embed alike"):
        vlm_rm_reward(x, goals, goals, 0.5)
    torch.testing.assert_close(  # no direction is needed without the projection
        vlm_rm_reward(x, goals, goals, 0.0), xn @ t
    )
    with pytest.raises(ValueError, match="alpha"):
        vlm_rm_reward(x, goals, baselines, -0.1)


def test_vlm_rm_source_on_cartpole_frames(clip, cartpole_frames, tmp_path):
    frames = cartpole_frames
    z = clip.encode_images(frames)
    # Goal embedding = the upright frame's, baseline = the fallen frame's: the upright frame
    # then scores 1 exactly and the fallen one less, whatever the random model.
    source = VLMRMReward(clip, z[0], z[-1], alpha=0.5, batch_size=4)
    rewards = source.rewards(frames)
    assert rewards.shape == (len(frames),) and np.isfinite(rewards).all()
    assert rewards[0] == pytest.approx(1.0, abs=1e-5)
    assert rewards[-1] < rewards[0] - 1e-4

    replay = ReplayBuffer(16, 4, 1)
    for i, frame in enumerate(frames):
        reward, latent = source.reward_of_new(0.0, frame)
        assert latent is None and reward == pytest.approx(float(rewards[i]), abs=1e-5)
        replay.add(np.zeros(4), np.zeros(1), reward, np.zeros(4), False, progress=-i)
    source.on_episode_end(replay, np.arange(len(frames)))
    assert source.after_step(len(frames), replay) == {}
    m = source.metrics()
    assert m["reward/mean"] == pytest.approx(float(rewards.mean()), abs=1e-5)
    assert m["reward/max"] == pytest.approx(1.0, abs=1e-5) and m["reward/encode_ms"] > 0
    assert -1 <= m["reward/progress_corr"] <= 1
    assert source.metrics() == m  # nothing new: the last interval's values stay

    state = source.state_dict()
    source.load_state_dict(state)
    source.load_state_dict({**state, "alpha": 0.5})
    with pytest.raises(ConfigError, match="alpha"):
        source.load_state_dict({**state, "goal_prompts": None, "alpha": 0.0})
    with pytest.raises(ValueError, match="rewards frames"):
        source.reward_of_new(0.0, None)
    source.close()
    with pytest.raises(RuntimeError, match="closed"):
        source.rewards(frames)


def test_build_vlm_rm_from_a_run_config(clip_dir, cartpole_frames, monkeypatch, tmp_path):
    from goalladder.config import TrainConfig
    from goalladder.reward_source import Parts

    monkeypatch.setenv(CLIP_WEIGHTS_ENV, str(clip_dir))
    cfg = TrainConfig()
    parts = Parts(
        cfg=cfg,
        run_dir=tmp_path,
        device=CPU,
        instruction="is pole balanced upright",
        env=ENV_SPECS["cartpole"],
    )
    start = time.perf_counter()
    source = build_vlm_rm(parts, VLMRMConfig(alpha=0.0))
    assert time.perf_counter() - start < 10
    assert source.goal_prompts == ["pole vertically upright on top of the cart"]
    assert source.baseline_prompts == ["pole and cart"]
    rewards = source.rewards(cartpole_frames)
    # alpha 0: the cosine similarity of frame and goal prompt.
    goal = source.encoder.encode_texts(source.goal_prompts)[0]
    torch.testing.assert_close(
        torch.from_numpy(rewards), source.encoder.encode_images(cartpole_frames) @ goal
    )
    assert np.isfinite(rewards).all() and (np.abs(rewards) <= 1).all()

    resumed = build_vlm_rm(parts, VLMRMConfig(alpha=0.0, goal_prompt="pole upright"))
    with pytest.raises(ConfigError, match="goal_prompts"):
        resumed.load_state_dict(source.state_dict())
    with pytest.raises(ConfigError, match="embed alike"):
        build_vlm_rm(parts, VLMRMConfig(goal_prompt="pole and cart"))
