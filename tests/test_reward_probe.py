"""benchmarks/reward_probe.py: the pairs its simulated teacher judges for a metric learned
from answers."""

from __future__ import annotations

import numpy as np
from benchmark_scripts import load_benchmark

from goalladder.judges.simulated import SimulatedTeacher, TeacherConfig


def test_judged_pairs_put_the_more_progressed_frame_first_and_skip_the_target():
    progress = np.linspace(0.0, 1.0, 50)
    data = {"frames": np.zeros((50, 2, 2, 3), np.uint8), "progress": progress}
    teacher = SimulatedTeacher(TeacherConfig(preset="oracle"), seed=0)
    probe = load_benchmark("reward_probe")
    winners, losers = probe.judged_pairs(
        teacher, data, 400, exclude=7, rng=np.random.default_rng(0)
    )
    assert 300 < len(winners) <= 400  # pairs of one frame twice are undecided
    assert (progress[winners] > progress[losers]).all()
    assert 7 not in winners and 7 not in losers
