"""benchmarks/answer_metric.py: weights learned from answers explain held-out answers and
follow progress, on frames whose one region decides the judge and another moves at random."""

from __future__ import annotations

import numpy as np
from benchmark_scripts import load_benchmark

from goalladder.method.goal_metric import PixelFeatures


def frames_with_an_object_and_an_arm(n: int, rng: np.random.Generator):
    """16 px frames: the top-left 4x4 block's brightness is the task's progress (the object),
    the rest is noise that varies more (the arm)."""
    progress = rng.uniform(0, 1, n)
    frames = rng.integers(0, 256, (n, 16, 16, 3)).astype(np.uint8)
    frames[:, :4, :4] = (progress * 80).astype(np.uint8)[:, None, None, None]
    return frames, progress


def test_learned_weights_beat_equal_ones_where_one_region_decides():
    rng = np.random.default_rng(0)
    a, pa = frames_with_an_object_and_an_arm(300, rng)
    b, pb = frames_with_an_object_and_an_arm(300, rng)
    a_wins = (pa > pb)[:, None, None, None]
    winners, losers = np.where(a_wins, a, b), np.where(a_wins, b, a)
    target, _ = frames_with_an_object_and_an_arm(1, rng)
    target[:, :4, :4] = 80  # the task done
    seen, progress = frames_with_an_object_and_an_arm(500, rng)
    module = load_benchmark("answer_metric")
    winners[:5], losers[5:10] = target[0], target[0]  # comparisons with the target: left out
    rows = module.answer_figures(
        winners, losers, target[0], seen, progress, PixelFeatures(cells=4), [0.01]
    )
    equal, learned = rows
    assert equal["weights"] == "equal" and learned["weights"] == "prior 0.01"
    assert equal["pairs"] == learned["pairs"] == 290
    assert learned["held_out"] > equal["held_out"] + 0.1 and learned["held_out"] > 0.85
    assert learned["progress_corr"] > equal["progress_corr"] + 0.2
