"""benchmarks/goal_games.py reads back the ranking games from a goal buffer's rating history."""

from __future__ import annotations

import numpy as np
from benchmark_scripts import load_benchmark

from goalladder.judges.base import Verdict
from goalladder.method.goal_buffer import GoalBuffer


def test_games_are_read_back_from_the_rating_history():
    goal_games = load_benchmark("goal_games")
    frame = np.zeros((4, 4, 3), np.uint8)
    buffer = GoalBuffer(capacity=5, seed=0)
    buffer.seed_with([frame] * 3, [0.1, 0.2, 0.3], step=0)
    buffer.apply_ranking(2, 0, Verdict.FIRST, step=500)  # 2 beats 0
    buffer.apply_ranking(1, 2, Verdict.NO_DECISION, step=500)  # no game
    buffer.add(frame, 0.4, step=1000)  # an entry between games
    buffer.apply_ranking(3, 1, Verdict.SECOND, step=1000)  # 1 beats 3
    buffer.apply_ranking(0, 3, Verdict.FIRST, step=1000)  # 0 beats 3
    state = buffer.state_dict()
    games = goal_games.games_from_history(
        state["history_step"], state["history_uid"], state["history_rating"]
    )
    assert [(g.step, g.winner, g.loser) for g in games] == [(500, 2, 0), (1000, 1, 3), (1000, 0, 3)]
    rows = goal_games.table(state)
    # uid 3 (progress 0.4, best) lost both its games, both to candidates now rated above it
    assert rows[2].startswith("| 3 | +0.400 |") and rows[2].endswith("| 2 | 0 | 2 / 0 |"), rows
