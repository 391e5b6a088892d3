"""benchmarks/reward_in_runs.py: the replay's figures, on a replay where most states tie."""

from __future__ import annotations

import numpy as np
from benchmark_scripts import load_benchmark


def test_most_progressed_frames_are_read_by_range_not_by_rank():
    # 990 states tied at the object's start (as on Metaworld), 10 near the goal.
    progress = np.full(1000, -0.2)
    progress[:10] = np.linspace(-0.03, -0.01, 10)
    reward = np.where(progress > -0.1, 0.5, 0.01)
    replay = {
        "total_added": 1000, "capacity": 2000,
        "reward": np.concatenate([reward, np.zeros(1000)])[:, None].astype(np.float32),
        "progress": np.concatenate([progress, np.zeros(1000)])[:, None].astype(np.float32),
    }  # fmt: skip
    figures = load_benchmark("reward_in_runs").replay_figures(replay)
    assert figures["replay_most_progressed"] == 10
    assert np.isclose(figures["replay_reward_most_progressed"], 0.5)
    assert np.isclose(figures["replay_reward_least_progressed"], 0.01)
    assert np.isclose(figures["replay_reward_mean"], 0.01 * 0.99 + 0.5 * 0.01)
    assert figures["replay_share_paid"] == 0.01 and figures["replay_spearman"] > 0.1
    # Fifths of the range: the tied start in the first, the ten near the goal in the last.
    fifths = figures["replay_reward_by_progress_fifth"]
    assert [n for _, _, n, _ in fifths] == [990, 0, 0, 0, 10]
    assert np.isclose(fifths[0][3], 0.01) and np.isclose(fifths[4][3], 0.5)
    assert np.isnan(fifths[2][3]) and np.isclose(fifths[4][1], progress.max())


def test_correlation_by_fifth_of_training_follows_the_order_of_filling():
    # The reward orders the first 600 stored states by progress and the last 400 backwards:
    # stored by each fifth, the correlation falls once the reversed states come in.
    rng = np.random.default_rng(0)
    progress = rng.uniform(-0.2, 0.0, 1000)
    reward = np.where(np.arange(1000) < 600, progress, -progress)
    replay = {
        "total_added": 1000, "capacity": 1000,
        "reward": reward[:, None].astype(np.float32),
        "progress": progress[:, None].astype(np.float32),
    }  # fmt: skip
    figures = load_benchmark("reward_in_runs").replay_figures(replay)
    within = figures["replay_pearson_within_fifth"]
    assert np.allclose(within[:3], 1.0, atol=1e-5) and np.allclose(within[3:], -1.0, atol=1e-5)
    stored_by = figures["replay_pearson_stored_by_fifth"]
    assert np.allclose(stored_by[:3], 1.0, atol=1e-5)
    assert stored_by[2] > stored_by[3] > stored_by[4]
    # Once the replay has wrapped its order is no longer the order of filling: not read.
    wrapped = load_benchmark("reward_in_runs").replay_figures({**replay, "total_added": 1500})
    assert all(np.isnan(wrapped["replay_pearson_stored_by_fifth"]))
