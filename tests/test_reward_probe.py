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


def test_true_position_references_read_the_object_apart_from_the_arm():
    # Progress is how far the object has moved; the hand wanders independently of it.
    rng = np.random.default_rng(0)
    n = 400
    progress = np.linspace(-0.2, 0.0, n)
    obj = np.c_[progress, np.zeros(n), np.zeros(n)]
    hand = rng.uniform(-0.3, 0.3, (n, 3))
    hand[-20:] = obj[-20:] + 0.01  # done with the hand still at the object, for (c)
    data = {"progress": progress, "hand": hand, "object": obj,
            "success": progress > -0.02}  # fmt: skip
    probe = load_benchmark("reward_probe")
    probe.add_reach_masks(data)
    goal = n - 1  # the most progressed frame, the object at its goal
    scores = {
        name: probe.score(
            probe.reference_distances(values, goal), data, goal, 0.005, np.random.default_rng(1)
        )
        for name, values in {"object_only": obj, "state": np.c_[hand, obj]}.items()
    }
    assert np.isclose(scores["object_only"][0], 1.0)  # (a): ordered by progress exactly
    assert scores["object_only"][1] == 1.0  # (b): the hand near the goal's, the object read
    assert scores["state"][0] < 0.6  # the hand's distance drowns the object's
    row = probe.measures("state_", [scores["state"]])
    assert set(row) == {"state_progress_corr", "state_object_sensitivity",
                        "state_done_at_object_over_idle"}  # fmt: skip
    assert row["state_progress_corr"] == scores["state"][0]
