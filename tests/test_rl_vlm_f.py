"""RL-VLM-F's reward model on real CartPole frames: the Bradley-Terry loss by hand, learning
an order from a judge's labels, what is dropped, relabelling, and resuming."""

from __future__ import annotations

import io
import math

import numpy as np
import pytest
import torch

from goalladder.baselines.configs import RLVLMFConfig
from goalladder.baselines.rl_vlm_f import FrameRewardCNN, RLVLMFReward, bradley_terry_loss
from goalladder.envs import make_env
from goalladder.judges.pool import JudgePool
from goalladder.judges.simulated import SimulatedTeacher, TeacherConfig
from goalladder.rl.replay import ReplayBuffer

torch.set_num_threads(1)
SIZE = 32


def test_bradley_terry_loss_by_hand():
    r1, r2 = torch.tensor([0.5, -0.2]), torch.tensor([0.1, 0.4])
    label = torch.tensor([1, 0])  # second better, then first better
    p_second = math.exp(0.1) / (math.exp(0.5) + math.exp(0.1))
    p_first = math.exp(-0.2) / (math.exp(-0.2) + math.exp(0.4))
    expected = -(math.log(p_second) + math.log(p_first)) / 2
    assert float(bradley_terry_loss(r1, r2, label)) == pytest.approx(expected, rel=1e-6)


def test_cnn_takes_small_frames_and_outputs_in_tanh_range():
    model = FrameRewardCNN(SIZE)
    out = model(torch.rand(3, 3, SIZE, SIZE))
    assert out.shape == (3,) and bool((out.abs() <= 1).all())


def episodes_of_frames(episodes: int, steps: int) -> ReplayBuffer:
    """CartPole episodes of random actions, stored as a run stores them."""
    env = make_env("cartpole", seed=0, frame_size=SIZE)
    replay = ReplayBuffer(episodes * steps, 4, 1, frame_shape=(SIZE, SIZE, 3))
    rng = np.random.default_rng(0)
    for episode in range(episodes):
        obs, info = env.reset(seed=episode)
        for _ in range(steps):
            action = rng.uniform(-1, 1, 1).astype(np.float32)
            next_obs, _, _, _, info = env.step(action)
            replay.add(
                obs,
                action,
                0.0,
                next_obs,
                False,
                episode=episode,
                frame=env.render(),
                progress=info["progress"],
            )
            obs = next_obs
    return replay


def make_source(teacher: str = "oracle", epochs: int = 30, **overrides) -> RLVLMFReward:
    cfg = RLVLMFConfig(**{"ensemble": 2, "batch_size": 32, **overrides})
    pool = JudgePool(SimulatedTeacher(TeacherConfig(preset=teacher), seed=0), max_concurrency=0)
    return RLVLMFReward(
        cfg,
        frame_size=SIZE,
        instruction="is pole balanced upright",
        pool=pool,
        device=torch.device("cpu"),
        seed=0,
        session_every=100,
        session_queries=120,
        update_every=100,
        epochs=epochs,
    )


def feed_episodes(source: RLVLMFReward, replay: ReplayBuffer, steps: int) -> None:
    for start in range(0, len(replay), steps):
        source.on_episode_end(replay, np.arange(start, start + steps))


def test_learns_the_judges_order_and_relabels_every_transition():
    replay = episodes_of_frames(8, 60)
    source = make_source()
    feed_episodes(source, replay, 60)
    assert source.reward_of_new(0.0, replay.frames[0])[0] == 0.0  # untrained: no reward
    timings = source.after_step(100, replay)
    assert {"judge", "reward_train", "relabel"} <= set(timings)
    assert source.labels > 60 and source.updates == 1
    rewards = replay.reward[: len(replay), 0]
    predicted = source.predict(np.asarray(replay.frames[: len(replay)])).numpy()
    assert np.allclose(rewards, predicted, atol=1e-6)  # every stored reward rewritten
    progress = replay.progress[: len(replay)]
    order = np.corrcoef(np.argsort(np.argsort(rewards)), np.argsort(np.argsort(progress)))[0, 1]
    assert order > 0.6, order  # the reward follows the pole's angle, which only labels taught
    assert source.metrics()["rlvlmf/train_acc"] > 0.8


def test_unsure_answers_and_identical_pairs_are_dropped():
    replay = episodes_of_frames(2, 20)
    replay.frames[20:40] = replay.frames[0]  # episode 1 shows one frame, episode 0's first
    source = make_source(teacher="equal")
    feed_episodes(source, replay, 20)
    source._ask(replay, 50)
    source._apply_answers(source.pool.poll())
    assert source.dropped > 0
    assert source.labels + source.dropped == 50
    for row in range(source.labels):
        assert not np.array_equal(source.first[row], source.second[row])


def test_state_round_trip_gives_the_same_rewards():
    replay = episodes_of_frames(4, 40)
    source = make_source(epochs=3)
    feed_episodes(source, replay, 40)
    source.after_step(100, replay)
    restored = make_source(epochs=3)
    saved = io.BytesIO()  # through bytes, as a checkpoint is: no tensor shared with source
    torch.save(source.state_dict(), saved)
    saved.seek(0)
    restored.load_state_dict(torch.load(saved, weights_only=False))
    frames = np.asarray(replay.frames[:10])
    assert torch.equal(source.predict(frames), restored.predict(frames))
    assert restored.labels == source.labels and len(restored.episodes) == 4
    source.after_step(200, replay)
    restored.after_step(200, replay)  # the same labels asked and the same training
    assert torch.allclose(source.predict(frames), restored.predict(frames))
