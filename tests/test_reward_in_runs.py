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
