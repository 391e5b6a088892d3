"""Which frames of an episode discovery asks about: the paper's uniform draw and `diverse`."""

import numpy as np
import pytest
import torch
from test_goalladder_method import cartpole_frames, filled_replay, make_source, train_cartpole_debug

from goalladder.method.discovery_picks import farthest_point_picks, pick_episode_rows, pick_frames


def episode_with_a_brief_success(length=500, size=64, done=range(300, 320), seed=0):
    """An arm (a small bright square) wandering over a fixed scene; at the ``done`` steps a
    large panel (the task's object) is moved, then moved back."""
    rng = np.random.default_rng(seed)
    frames = np.full((length, size, size, 3), 90, dtype=np.uint8)
    frames[:, 40:56, 8:40] = 160  # the object, in its start state
    position = np.array([20.0, 20.0])
    for t in range(length):
        position = np.clip(position + rng.normal(0, 1.5, 2), 4, size - 12)
        y, x = position.astype(int)
        frames[t, y : y + 6, x : x + 6] = 250
        if t in done:
            frames[t, 40:56, 8:40] = 90
            frames[t, 40:56, 24:56] = 160  # the object slid 16 px
    return frames


def test_diverse_picks_ask_about_the_brief_success_that_uniform_draws_miss():
    frames = episode_with_a_brief_success()
    done = set(range(300, 320))
    picks = farthest_point_picks(frames, 5)
    assert len(set(picks.tolist())) == 5
    assert int(picks[0]) in done  # the frame that changed the most from the start
    # the paper's draw: 5 uniform frames hit 20 of 500 in ~18% of episodes
    rng = np.random.default_rng(0)
    hits = [bool(done & set(pick_frames("uniform", frames, 5, rng).tolist())) for _ in range(400)]
    assert 0.1 < np.mean(hits) < 0.3


def test_each_diverse_pick_is_the_frame_farthest_from_the_start_and_earlier_picks():
    frames = episode_with_a_brief_success(length=60, size=48, done=range(30, 33), seed=1)
    picks = farthest_point_picks(frames, 4)
    x = torch.nn.functional.interpolate(
        torch.from_numpy(frames).permute(0, 3, 1, 2).float() / 255, size=(32, 32), mode="area"
    ).flatten(1)
    chosen = [0]
    for pick in picks:
        nearest = torch.cdist(x, x[chosen]).min(dim=1).values
        assert nearest[pick] == pytest.approx(float(nearest.max()), rel=1e-5)
        chosen.append(int(pick))
    # frames smaller than the comparison size are compared as they are
    small = farthest_point_picks(frames[:, :16, :16], 3)
    assert small.shape == (3,) and small.max() < 60


def test_uniform_is_the_paper_draw_and_bad_rules_are_refused():
    frames = episode_with_a_brief_success(length=50, size=16)
    a = pick_frames("uniform", frames, 5, np.random.default_rng(3))
    np.testing.assert_array_equal(a, np.random.default_rng(3).choice(50, size=5))
    with pytest.raises(ValueError, match="discovery picks"):
        pick_frames("newest", frames, 5, np.random.default_rng(0))  # type: ignore[arg-type]
    with pytest.raises(ValueError):
        farthest_point_picks(frames[:0], 5)


class UnreadableStore:
    """A frame store that fails when read: the uniform draw must not read frames."""

    def __getitem__(self, rows):
        raise AssertionError("the uniform draw read frames")


def test_episode_rows_are_drawn_among_the_episode_and_uniform_reads_no_frame():
    episode = np.arange(30, 70) % 50  # a wrapped ring's rows, in the episode's order
    unreadable, rng = UnreadableStore(), np.random.default_rng(3)
    rows = pick_episode_rows("uniform", episode, unreadable, 5, rng)  # type: ignore[arg-type]
    positions = np.random.default_rng(3).choice(len(episode), size=5)
    np.testing.assert_array_equal(rows, episode[positions])  # the paper's draw, same stream
    store = np.zeros((50, 64, 64, 3), dtype=np.uint8)
    store[episode] = episode_with_a_brief_success(length=40, done=range(12, 15))
    rows = pick_episode_rows("diverse", episode, store, 3, np.random.default_rng(0))
    np.testing.assert_array_equal(rows, episode[farthest_point_picks(store[episode], 3)])
    assert int(rows[0]) in {int(episode[t]) for t in range(12, 15)}


def test_the_method_asks_about_the_diverse_frames_of_a_wrapped_episode():
    source = make_source(discovery_picks="diverse")
    replay = filled_replay(source, cartpole_frames(70), capacity=50)  # wrapped at 50
    episode = np.arange(30, 70) % 50  # the latest episode's rows, in its order
    source.on_episode_end(replay, episode)
    asked = source._recent_observations(replay)
    expected = episode[farthest_point_picks(replay.frames[episode], 4)]
    assert len(asked) == 4
    for seen, row in zip(asked, expected, strict=True):
        np.testing.assert_array_equal(seen.frame, replay.frames[int(row)])
        assert seen.progress == pytest.approx(float(replay.progress[int(row)]))


def test_a_run_with_diverse_picks_trains_and_resumes(tmp_path):
    flags = ("--goalladder.discovery-picks", "diverse")
    summary, last = train_cartpole_debug(tmp_path, 300, *flags)
    assert summary["steps"] == 300 and last["vlm/queries"] > 0
    summary, _ = train_cartpole_debug(tmp_path, 500, *flags)  # resumes from the checkpoint
    assert summary["steps"] == 500
