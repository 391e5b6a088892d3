"""The ranking games of a GoalLadder run's candidate goals, read from its checkpoint.

    python benchmarks/goal_games.py runs/bench/drawer-open/goalladder-perdim/seed0

For each candidate in the buffer at the run's end (best true progress first): its rating and
rank, the games it played, how many it won, and how many of each it played against the
candidates rated above it at the end. A frame that wins nearly every game yet stays below the
top met the top too rarely for its wins to count (benchmarks/README.md, "A rare peak").

The goal buffer keeps no list of games, only its rating history (step, uid, rating after each
change); an ELO game moves two ratings by opposite amounts and is recorded as two consecutive
entries, which is how the games are read back here. Ground-truth progress is read for
analysis only.
"""

from __future__ import annotations

import argparse
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from goalladder.api import load_run
from goalladder.errors import ConfigError
from goalladder.method.goal_buffer import GoalBuffer


@dataclass(frozen=True)
class Game:
    step: int
    winner: int  # uid whose rating rose (with draws counted: the one the draw favoured)
    loser: int
    change: float


def games_from_history(steps: np.ndarray, uids: np.ndarray, ratings: np.ndarray) -> list[Game]:
    """The games in a rating history: two consecutive entries at one step, both of
    candidates already rated, moving by opposite amounts."""
    rating: dict[int, float] = {}
    games: list[Game] = []
    i = 0
    while i < len(uids):
        uid, value = int(uids[i]), float(ratings[i])
        if uid in rating and i + 1 < len(uids) and steps[i + 1] == steps[i]:
            other, other_value = int(uids[i + 1]), float(ratings[i + 1])
            change = value - rating[uid]
            if other in rating and change != 0 and np.isclose(other_value - rating[other], -change):
                winner, loser = (uid, other) if change > 0 else (other, uid)
                games.append(Game(int(steps[i]), winner, loser, abs(change)))
                rating[uid], rating[other] = value, other_value
                i += 2
                continue
        rating[uid] = value  # an entry into the buffer
        i += 1
    return games


def table(goals: dict) -> list[str]:
    games = games_from_history(goals["history_step"], goals["history_uid"], goals["history_rating"])
    buffer = GoalBuffer()
    buffer.load_state_dict(goals)
    rank = {candidate.uid: i + 1 for i, candidate in enumerate(buffer.ranked())}
    lines = [
        "| uid | progress | rating | rank | found at | games | won | games / won vs those above |",
        "|---|---|---|---|---|---|---|---|",
    ]
    candidates = zip(
        goals["uids"].tolist(),
        goals["progress"].tolist(),
        goals["ratings"].tolist(),
        goals["steps_found"].tolist(),
        strict=True,
    )
    for uid, progress, rating, found in sorted(candidates, key=lambda t: -t[1]):
        played = [g for g in games if uid in (g.winner, g.loser)]
        above = [
            g for g in played if rank.get(g.loser if g.winner == uid else g.winner, 99) < rank[uid]
        ]
        won = sum(g.winner == uid for g in played)
        won_above = sum(g.winner == uid for g in above)
        lines.append(
            f"| {uid} | {progress:+.3f} | {rating:,.0f} | {rank[uid]} | {found:,} | {len(played)} "
            f"| {won} | {len(above)} / {won_above} |"
        )
    return lines


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("runs", nargs="+", type=Path)
    args = parser.parse_args()
    for run_dir in args.runs:
        try:
            cfg, state = load_run(run_dir)
        except ConfigError as error:
            sys.exit(str(error))
        goals = state["reward_source"].get("goals")
        if goals is None:
            sys.exit(f"{run_dir} is a {cfg.method} run: it has no goal buffer")
        print(f"{run_dir} (step {int(state['step']):,})")
        print("\n".join(table(goals)))


if __name__ == "__main__":
    main()
