"""S3D (models/s3d.py) and the RoboCLIP reward (baselines/roboclip.py), on a tiny random S3D."""

from __future__ import annotations

from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
import torch
from tiny_models import S3D_TINY, S3D_WORDS, save_s3d_weights, tiny_s3d

from goalladder.baselines.roboclip import (
    RoboCLIPConfig,
    RoboCLIPReward,
    build_roboclip,
    check_roboclip,
)
from goalladder.errors import ConfigError
from goalladder.models.s3d import (
    S3D,
    S3DWeightsError,
    WordTokenizer,
    frames_to_video,
    sample_frame_indices,
)
from goalladder.models.s3d_weights import S3D_WEIGHTS_ENV, load_s3d
from goalladder.rl.replay import ReplayBuffer

torch.set_num_threads(1)

WORDS, TINY = S3D_WORDS, S3D_TINY
SIZE = 32  # frame side in these tests

# Entries of the HowTo100M checkpoint's state dict (s3d_howto100m.pth) as the reference
# S3D-G module tree names them: 537 entries, 76 of them batch-norm step counters.
CHECKPOINT_ENTRIES = 537
CHECKPOINT_KEYS = [
    ("conv1.conv1.weight", (64, 24, 2, 4, 4)),
    ("conv1.bn1.running_var", (64,)),
    ("conv_2b.conv1.weight", (64, 64, 1, 1, 1)),
    ("conv_2c.conv1.weight", (192, 64, 1, 3, 3)),
    ("conv_2c.conv2.weight", (192, 192, 3, 1, 1)),
    ("conv_2c.bn2.weight", (192,)),
    ("gating.fc.weight", (192, 192)),
    ("gating.fc.bias", (192,)),
    ("mixed_3b.conv_b0.conv1.weight", (64, 192, 1, 1, 1)),
    ("mixed_3b.conv_b1_a.conv1.weight", (96, 192, 1, 1, 1)),
    ("mixed_3b.conv_b1_b.conv1.weight", (128, 96, 1, 3, 3)),
    ("mixed_3b.conv_b1_b.conv2.weight", (128, 128, 3, 1, 1)),
    ("mixed_3b.conv_b2_b.conv1.weight", (32, 16, 1, 3, 3)),
    ("mixed_3b.conv_b3_b.conv1.weight", (32, 192, 1, 1, 1)),
    ("mixed_3b.gating_b1.fc.weight", (128, 128)),
    ("mixed_3b.gating_b3.fc.bias", (32,)),
    ("mixed_3c.conv_b2_b.conv2.weight", (96, 96, 3, 1, 1)),
    ("mixed_4b.conv_b0.conv1.weight", (192, 480, 1, 1, 1)),
    ("mixed_4c.conv_b1_b.conv1.weight", (224, 112, 1, 3, 3)),
    ("mixed_4d.gating_b1.fc.weight", (256, 256)),
    ("mixed_4e.conv_b1_b.conv2.weight", (288, 288, 3, 1, 1)),
    ("mixed_4e.conv_b2_a.conv1.weight", (32, 512, 1, 1, 1)),
    ("mixed_4f.conv_b3_b.conv1.weight", (128, 528, 1, 1, 1)),
    ("mixed_5b.conv_b0.conv1.weight", (256, 832, 1, 1, 1)),
    ("mixed_5c.conv_b0.conv1.weight", (384, 832, 1, 1, 1)),
    ("mixed_5c.conv_b1_b.bn2.running_mean", (384,)),
    ("mixed_5c.conv_b2_a.conv1.weight", (48, 832, 1, 1, 1)),
    ("mixed_5c.gating_b0.fc.weight", (384, 384)),
    ("mixed_5c.gating_b3.fc.bias", (128,)),
    ("fc.weight", (512, 1024)),
    ("fc.bias", (512,)),
    ("text_module.word_embd.weight", (66250, 300)),
    ("text_module.fc1.weight", (2048, 300)),
    ("text_module.fc1.bias", (2048,)),
    ("text_module.fc2.weight", (512, 2048)),
    ("text_module.fc2.bias", (512,)),
]


tiny_model = tiny_s3d
save_weights = save_s3d_weights


@pytest.fixture(scope="module")
def weights(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return save_weights(tmp_path_factory.mktemp("s3d"), tiny_model().state_dict())


def episode_frames(n: int, seed: int) -> np.ndarray:
    return np.random.default_rng(seed).integers(0, 256, (n, SIZE, SIZE, 3), dtype=np.uint8)


def one_line(e: pytest.ExceptionInfo[BaseException]) -> str:
    message = str(e.value)
    assert "\n" not in message
    return message


# -- the model -----------------------------------------------------------------------------


def test_full_architecture_has_the_checkpoint_keys():
    with torch.device("meta"):
        model = S3D()
    shapes = {k: tuple(v.shape) for k, v in model.state_dict().items()}
    assert len(shapes) == CHECKPOINT_ENTRIES
    assert sum(k.endswith("num_batches_tracked") for k in shapes) == 76
    for key, shape in CHECKPOINT_KEYS:
        assert shapes.get(key) == shape, key


def test_tiny_model_loads_and_embeds(weights: Path):
    model = load_s3d(weights, "cpu")
    assert not model.training
    reference = tiny_model()
    for k, v in reference.state_dict().items():
        assert torch.equal(model.state_dict()[k], v), k
    frames = episode_frames(20, seed=1)
    video = model.embed_video(frames, size=SIZE)
    assert video.shape == (512,) and video.dtype == np.float32
    np.testing.assert_array_equal(video, reference.embed_video(frames, size=SIZE))
    text = model.embed_text(["robot opening drawer", "red button"])
    assert text.shape == (2, 512)
    assert not np.allclose(text[0], text[1])
    # Non-square frames of another size are centre-cropped and resized.
    wide = np.random.default_rng(2).integers(0, 256, (6, 40, 56, 3), dtype=np.uint8)
    assert model.embed_video(wide, size=SIZE).shape == (512,)


def test_tokenizer():
    tok = WordTokenizer(WORDS)
    ids = tok(["Robot, OPENING the drawer!", "don't press", "nothing known", "robot " * 20])
    assert ids.shape == (4, 16) and ids.dtype == torch.long
    assert ids[0].tolist() == [1, 2, 3] + [0] * 13  # "the" is not in the dictionary
    assert ids[1].tolist() == [7] + [0] * 15  # apostrophes stay inside a word
    assert ids[2].tolist() == [0] * 16
    assert ids[3].tolist() == [1] * 16  # cut to 16 words


def test_frame_sampling():
    # 500 steps: a stride of ceil(500 / 32) = 16 keeps the video at 32 frames.
    assert sample_frame_indices(500).tolist() == list(range(0, 500, 16))
    # RoboCLIP's own 128-step episodes: every 4th frame, 32 frames.
    assert sample_frame_indices(128).tolist() == list(range(0, 128, 4))
    # 100 steps: every 4th frame is 25 frames; the last frame makes the count even.
    assert sample_frame_indices(100).tolist() == [*range(0, 100, 4), 99]
    assert sample_frame_indices(500, max_frames=None).tolist() == [*range(0, 500, 4), 499]
    assert sample_frame_indices(1).tolist() == [0, 0]
    with pytest.raises(ValueError):
        sample_frame_indices(10, max_frames=31)


def test_frames_to_video():
    frames = np.random.default_rng(0).integers(0, 256, (4, 30, 50, 3), dtype=np.uint8)
    video = frames_to_video(frames, size=SIZE)
    assert video.shape == (1, 3, 4, SIZE, SIZE)
    assert float(video.min()) >= 0.0 and float(video.max()) <= 1.0
    # A square frame at the target size is only scaled to [0, 1]; the crop takes the centre.
    same = frames_to_video(frames[:, :, 10:40], size=30)
    expected = torch.from_numpy(frames[:, :, 10:40]).permute(3, 0, 1, 2)[None].float() / 255
    torch.testing.assert_close(same, expected)
    torch.testing.assert_close(frames_to_video(frames, size=30), expected)


# -- the reward ----------------------------------------------------------------------------


def test_reward_is_the_episode_end_dot_product(weights: Path):
    cfg = RoboCLIPConfig(weights=weights, prompt="robot opening drawer", video_size=SIZE)
    reward = RoboCLIPReward(load_s3d(weights), cfg.prompt or "", cfg)
    assert reward.reward_of_new(1.0, episode_frames(1, 0)[0]) == (0.0, None)
    replay = ReplayBuffer(64, 3, 2, frame_shape=(SIZE, SIZE, 3))
    episodes = [episode_frames(40, seed=10), episode_frames(37, seed=11)]  # the second wraps
    expected: dict[int, float] = {}
    for e, frames in enumerate(episodes):
        start = replay.total_added
        for frame in frames:
            r, _ = reward.reward_of_new(0.5, frame)
            obs = np.zeros(3, np.float32)
            replay.add(obs, np.zeros(2), r, obs, False, env_reward=0.5, episode=e, frame=frame)
        indices = np.arange(start, replay.total_added) % replay.capacity
        reward.on_episode_end(replay, indices)
        by_hand = float(
            np.dot(
                reward.model.embed_text([cfg.prompt or ""])[0],
                reward.model.embed_video(frames, size=SIZE),
            )
        )
        expected[int(indices[-1])] = by_hand
    assert sorted(expected) == [12, 39]
    nonzero = np.flatnonzero(replay.reward[:, 0])
    assert sorted(nonzero.tolist()) == [12, 39]
    for i, value in expected.items():
        assert replay.reward[i, 0] == pytest.approx(value, rel=1e-5, abs=1e-6)
        assert value != 0.0

    m = reward.metrics()
    assert m["roboclip/episodes"] == 2
    assert m["roboclip/last_reward"] == pytest.approx(expected[12], rel=1e-5)
    assert m["roboclip/mean_reward"] == pytest.approx(sum(expected.values()) / 2, rel=1e-5)
    assert set(reward.after_step(77, replay)) == {"roboclip"}
    assert reward.after_step(78, replay) == {}
    resumed = RoboCLIPReward(reward.model, "robot opening drawer", cfg)
    resumed.load_state_dict(reward.state_dict())
    assert resumed.metrics() == m


def test_build_uses_the_task_prompt(weights: Path):
    parts = SimpleNamespace(
        env=SimpleNamespace(roboclip_prompt="robot closing drawer"), device=torch.device("cpu")
    )
    source = build_roboclip(parts, RoboCLIPConfig(weights=weights, video_size=SIZE))
    assert source.prompt == "robot closing drawer"
    assert (source.needs_frames, source.latent_dim, source.learned) == (True, 0, True)
    np.testing.assert_allclose(
        source.text_embedding, source.model.embed_text(["robot closing drawer"])[0]
    )


# -- one-line errors -----------------------------------------------------------------------


def test_checkpoint_that_does_not_fit(tmp_path: Path):
    state = tiny_model().state_dict()
    del state["mixed_4c.conv_b1_b.conv2.weight"]
    with pytest.raises(S3DWeightsError) as e:
        load_s3d(save_weights(tmp_path / "missing", state))
    assert "missing: mixed_4c.conv_b1_b.conv2.weight" in one_line(e)

    state = tiny_model().state_dict()
    state["fc.bias"] = torch.zeros(7)
    with pytest.raises(S3DWeightsError) as e:
        load_s3d(save_weights(tmp_path / "shape", state))
    assert "wrong shape: fc.bias" in one_line(e)

    cfg = RoboCLIPConfig(weights=tmp_path / "shape", prompt="robot opening drawer")
    parts = SimpleNamespace(env=SimpleNamespace(roboclip_prompt=None), device=torch.device("cpu"))
    with pytest.raises(ConfigError) as e:
        build_roboclip(parts, cfg)
    assert "fc.bias" in one_line(e)


def test_missing_weights(tmp_path: Path, monkeypatch: pytest.MonkeyPatch, weights: Path):
    monkeypatch.delenv(S3D_WEIGHTS_ENV, raising=False)
    with pytest.raises(ConfigError) as e:
        check_roboclip(RoboCLIPConfig(), "robot opening drawer")
    assert S3D_WEIGHTS_ENV in one_line(e) and "S3D_HowTo100M" in str(e.value)

    monkeypatch.setenv(S3D_WEIGHTS_ENV, str(tmp_path / "nowhere"))
    with pytest.raises(ConfigError) as e:
        check_roboclip(RoboCLIPConfig(), "robot opening drawer")
    assert "nowhere" in one_line(e) and S3D_WEIGHTS_ENV in str(e.value)

    (tmp_path / "empty").mkdir()
    with pytest.raises(ConfigError) as e:
        check_roboclip(RoboCLIPConfig(weights=tmp_path / "empty"), "robot opening drawer")
    assert "s3d_howto100m.pth and s3d_dict.npy" in one_line(e)

    monkeypatch.setenv(S3D_WEIGHTS_ENV, str(weights))
    check_roboclip(RoboCLIPConfig(), "robot opening drawer")


def test_prompt_and_settings_are_checked(weights: Path):
    with pytest.raises(ConfigError) as e:
        check_roboclip(RoboCLIPConfig(weights=weights), None)  # a Gym task
    assert "--roboclip.prompt" in one_line(e)
    check_roboclip(RoboCLIPConfig(weights=weights, prompt="pole upright"), None)
    with pytest.raises(ConfigError, match="max-frames"):
        check_roboclip(RoboCLIPConfig(weights=weights, max_frames=31), "robot opening drawer")
    with pytest.raises(ConfigError, match="video-size"):
        check_roboclip(RoboCLIPConfig(weights=weights, video_size=33), "robot opening drawer")
