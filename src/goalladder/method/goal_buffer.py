"""The candidate goal buffer: discovery, ELO ranking and pruning (paper 3.2.1-3.2.2, A.3).

A buffer starts with random observations (Algorithm 1). Every K steps a feedback session
(method/feedback.py) compares a few recent observations with the top goal: an observation the
judge finds closer to the task's goal enters the buffer at the mean rating of the candidates
already there (beyond the paper, ``entry_rating="top"``: at the top goal's). It then compares
pairs of candidates and moves their ratings by ELO. Every L steps the lowest-rated candidates
are pruned back to ``capacity`` and the top goal becomes the RL target. Between prunes the
buffer may hold more than ``capacity`` candidates, as in the paper.

``greedy=True`` is the paper's "no ELO" ablation: whichever observation beats the top goal
becomes the top goal at once and no ranking comparisons are made.
"""

from __future__ import annotations

import json
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np

from goalladder.errors import check_choice
from goalladder.judges.base import Observation, Verdict
from goalladder.method.elo import ELO_SCALE, ELO_STEP, elo_update, outcome_of_first

PairSelection = Literal["uniform", "top-rivals"]
EntryRating = Literal["mean", "top"]


@dataclass(eq=False)  # identity, not a comparison of frames
class Candidate:
    frame: np.ndarray  # (H, W, 3) uint8
    rating: float
    step_found: int
    progress: float  # ground truth, kept for analysis only; never used for decisions
    uid: int  # unique id, stable across the run
    games: int = 0  # ranking comparisons that changed its rating

    def observation(self) -> Observation:
        return Observation(frame=self.frame, progress=self.progress)


def _rank_key(candidate: Candidate) -> tuple[float, int]:
    """Higher is better: the rating, then the earlier uid on ties."""
    return candidate.rating, -candidate.uid


class GoalBuffer:
    """Candidate goals with ELO ratings.

    ``pair_selection`` decides which pairs ``sample_pairs`` proposes for ranking:

    - ``"uniform"`` (the paper): distinct candidate pairs drawn uniformly without replacement
      (a full sweep of all pairs before any pair repeats).
    - ``"top-rivals"``: spends comparisons where they decide the target. Each pair is, with
      probability ``explore_rate``, a uniform pair (so every candidate is compared eventually);
      otherwise it is the top goal against its next rival, rivals being ordered by: never
      ranked yet first (newcomers that just beat the top in discovery), then closest rating to
      the top, then uid. The rivals are taken in that order, one per pair.

    In both modes the side each candidate is shown on is random, so that a judge's position
    bias does not favour any candidate.
    """

    def __init__(
        self,
        capacity: int = 10,
        initial_rating: float = 1000.0,
        *,
        greedy: bool = False,
        pair_selection: PairSelection = "uniform",
        seed: int = 0,
        elo_scale: float = ELO_SCALE,
        elo_step: float = ELO_STEP,
        no_decision_as_draw: bool = False,
        explore_rate: float = 0.2,
        entry_rating: EntryRating = "mean",
    ) -> None:
        if capacity < 1:
            raise ValueError(f"capacity must be at least 1, got {capacity}")
        check_choice("pair_selection", pair_selection, PairSelection)
        check_choice("entry_rating", entry_rating, EntryRating)
        if not 0.0 <= explore_rate <= 1.0:
            raise ValueError(f"explore_rate must be in [0, 1], got {explore_rate}")
        self.capacity = capacity
        self.initial_rating = initial_rating
        self.greedy = greedy
        self.pair_selection: PairSelection = pair_selection
        self.elo_scale = elo_scale
        self.elo_step = elo_step
        self.no_decision_as_draw = no_decision_as_draw
        self.explore_rate = explore_rate
        self.entry_rating: EntryRating = entry_rating
        self._candidates: list[Candidate] = []  # insertion order
        self._next_uid = 0
        self._step = 0  # latest environment step the buffer was told about
        self._rng = np.random.default_rng(seed)
        self._history: list[tuple[int, int, float]] = []  # (step, uid, rating) after each change

    # --- reading -------------------------------------------------------------------------

    def __len__(self) -> int:
        return len(self._candidates)

    def __iter__(self) -> Iterator[Candidate]:
        """Candidates in the order they entered."""
        return iter(self._candidates)

    @property
    def top(self) -> Candidate:
        """The highest-rated candidate (ties: the earliest uid)."""
        if not self._candidates:
            raise LookupError("the goal buffer is empty; seed it with observations first")
        return max(self._candidates, key=_rank_key)

    def ranked(self) -> list[Candidate]:
        """Candidates best first."""
        return sorted(self._candidates, key=_rank_key, reverse=True)

    def ratings(self) -> dict[int, float]:
        """A snapshot {uid: rating}."""
        return {c.uid: c.rating for c in self._candidates}

    def history(self) -> list[tuple[int, int, float]]:
        """(step, uid, rating) after every entry and rating change, oldest first, for plots."""
        return list(self._history)

    def get(self, uid: int) -> Candidate | None:
        return next((c for c in self._candidates if c.uid == uid), None)

    # --- discovery -----------------------------------------------------------------------

    def seed_with(
        self, frames: Sequence[np.ndarray], progresses: Sequence[float], step: int
    ) -> None:
        """Fill the buffer with (random) observations, all at the initial rating."""
        for frame, progress in zip(frames, progresses, strict=True):
            self.add(frame, progress, step)

    def add(self, frame: np.ndarray, progress: float, step: int) -> Candidate:
        """Insert a candidate at the mean rating of the current ones (initial rating if none)."""
        if self._candidates:
            rating = float(np.mean([c.rating for c in self._candidates]))
        else:
            rating = self.initial_rating
        return self._insert(frame, progress, step, rating)

    def discovery_outcome(
        self, candidate_frame: np.ndarray, progress: float, step: int, verdict: Verdict
    ) -> Candidate | None:
        """Act on the verdict of ``Query(first=top, second=candidate)``.

        The candidate enters only when the judge says it is closer to the goal (``SECOND``);
        "top is better" and "no decision" both discard it. In greedy mode the winner is
        rated one ELO step above the old top, so it becomes the target at once (and the
        ratings record the order of succession). Otherwise it enters at the mean rating
        (paper), or with ``entry_rating="top"`` at the top goal's: it has just beaten that
        goal, so its first ranking win makes it the top, its first loss takes it below.
        """
        self._step = max(self._step, step)
        if verdict != Verdict.SECOND:
            return None
        if self.greedy:
            return self._insert(candidate_frame, progress, step, self.top.rating + self.elo_step)
        if self.entry_rating == "top":
            return self._insert(candidate_frame, progress, step, self.top.rating)
        return self.add(candidate_frame, progress, step)

    def _insert(self, frame: np.ndarray, progress: float, step: int, rating: float) -> Candidate:
        frame = np.array(frame, copy=True)  # the caller may reuse its render buffer
        if frame.ndim != 3 or frame.shape[-1] != 3 or frame.dtype != np.uint8:
            raise ValueError(f"a frame must be (H, W, 3) uint8, got {frame.shape} {frame.dtype}")
        candidate = Candidate(
            frame=frame,
            rating=rating,
            step_found=step,
            progress=float(progress),
            uid=self._next_uid,
        )
        self._next_uid += 1
        self._step = max(self._step, step)
        self._candidates.append(candidate)
        self._record(candidate)
        return candidate

    def _record(self, candidate: Candidate) -> None:
        self._history.append((self._step, candidate.uid, candidate.rating))

    # --- ranking -------------------------------------------------------------------------

    def sample_pairs(self, n: int) -> list[tuple[Candidate, Candidate]]:
        """Up to ``n`` pairs to compare; none in greedy mode or with fewer than two candidates."""
        if self.greedy or n <= 0 or len(self._candidates) < 2:
            return []
        if self.pair_selection == "uniform":
            return self._uniform_pairs(n)
        return self._top_rival_pairs(n)

    def _oriented(self, a: Candidate, b: Candidate) -> tuple[Candidate, Candidate]:
        return (b, a) if self._rng.random() < 0.5 else (a, b)

    def _uniform_pairs(self, n: int) -> list[tuple[Candidate, Candidate]]:
        if n == 0:
            return []
        rows, cols = np.triu_indices(len(self._candidates), k=1)
        sweeps = -(-n // len(rows))
        order = np.concatenate([self._rng.permutation(len(rows)) for _ in range(sweeps)])[:n]
        return [self._oriented(self._candidates[rows[i]], self._candidates[cols[i]]) for i in order]

    def _top_rival_pairs(self, n: int) -> list[tuple[Candidate, Candidate]]:
        top = self.top
        rivals = sorted(
            (c for c in self._candidates if c is not top),
            key=lambda c: (c.games > 0, abs(c.rating - top.rating), c.uid),
        )
        explore = self._rng.random(n) < self.explore_rate
        uniform = iter(self._uniform_pairs(int(explore.sum())))
        pairs = []
        next_rival = 0
        for is_exploring in explore:
            if is_exploring:
                pairs.append(next(uniform))
            else:
                pairs.append(self._oriented(top, rivals[next_rival % len(rivals)]))
                next_rival += 1
        return pairs

    def apply_ranking(
        self, a_uid: int, b_uid: int, verdict: Verdict, *, step: int | None = None
    ) -> bool:
        """Update ratings after ``Query(first=a, second=b)``; ``FIRST`` means a won.

        Returns whether ratings changed: False for a no-decision (unless counted as a draw)
        and for a candidate pruned since the pair was sampled.
        """
        if self.greedy:
            raise RuntimeError("a greedy goal buffer does no ranking")
        if a_uid == b_uid:
            raise ValueError(f"a candidate cannot be compared with itself (uid {a_uid})")
        if step is not None:
            self._step = max(self._step, step)
        a, b = self.get(a_uid), self.get(b_uid)
        outcome = outcome_of_first(verdict, no_decision_as_draw=self.no_decision_as_draw)
        if a is None or b is None or outcome is None:
            return False
        a.rating, b.rating = elo_update(
            a.rating, b.rating, outcome, scale=self.elo_scale, step=self.elo_step
        )
        for candidate in (a, b):
            candidate.games += 1
            self._record(candidate)
        return True

    def prune(self, *, step: int | None = None) -> list[Candidate]:
        """Remove the lowest-rated candidates until at most ``capacity`` remain; returns them."""
        if step is not None:
            self._step = max(self._step, step)
        ranked = self.ranked()
        removed = ranked[self.capacity :]
        kept = {c.uid for c in ranked[: self.capacity]}
        self._candidates = [c for c in self._candidates if c.uid in kept]
        return removed[::-1]  # lowest first

    # --- checkpoints ---------------------------------------------------------------------

    def state_dict(self) -> dict[str, Any]:
        """Everything, as numpy arrays and Python scalars (fits torch.save and np.savez)."""
        cands = self._candidates
        frames = np.stack([c.frame for c in cands]) if cands else np.zeros((0, 0, 0, 3), np.uint8)
        history = self._history
        return {
            "capacity": self.capacity,
            "initial_rating": self.initial_rating,
            "greedy": self.greedy,
            "pair_selection": self.pair_selection,
            "elo_scale": self.elo_scale,
            "elo_step": self.elo_step,
            "no_decision_as_draw": self.no_decision_as_draw,
            "explore_rate": self.explore_rate,
            "entry_rating": self.entry_rating,
            "next_uid": self._next_uid,
            "step": self._step,
            "rng_state": json.dumps(self._rng.bit_generator.state),
            "frames": frames,
            "ratings": np.array([c.rating for c in cands], dtype=np.float64),
            "steps_found": np.array([c.step_found for c in cands], dtype=np.int64),
            "progress": np.array([c.progress for c in cands], dtype=np.float64),
            "uids": np.array([c.uid for c in cands], dtype=np.int64),
            "games": np.array([c.games for c in cands], dtype=np.int64),
            "history_step": np.array([h[0] for h in history], dtype=np.int64),
            "history_uid": np.array([h[1] for h in history], dtype=np.int64),
            "history_rating": np.array([h[2] for h in history], dtype=np.float64),
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Restore a ``state_dict`` (also one read back by np.load, with 0-d arrays)."""
        self.capacity = int(state["capacity"])
        self.initial_rating = float(state["initial_rating"])
        self.greedy = bool(state["greedy"])
        self.pair_selection = check_choice(
            "pair_selection", str(state["pair_selection"]), PairSelection
        )
        self.elo_scale = float(state["elo_scale"])
        self.elo_step = float(state["elo_step"])
        self.no_decision_as_draw = bool(state["no_decision_as_draw"])
        self.explore_rate = float(state["explore_rate"])
        # checkpoints written before the option hold no entry rating: the paper's mean
        self.entry_rating = check_choice(
            "entry_rating", str(state.get("entry_rating", "mean")), EntryRating
        )
        self._next_uid = int(state["next_uid"])
        self._step = int(state["step"])
        self._rng = np.random.default_rng()
        self._rng.bit_generator.state = json.loads(str(state["rng_state"]))
        self._candidates = [
            Candidate(
                frame=np.array(frame, dtype=np.uint8),
                rating=float(rating),
                step_found=int(step_found),
                progress=float(progress),
                uid=int(uid),
                games=int(games),
            )
            for frame, rating, step_found, progress, uid, games in zip(
                state["frames"],
                state["ratings"],
                state["steps_found"],
                state["progress"],
                state["uids"],
                state["games"],
                strict=True,
            )
        ]
        self._history = [
            (int(s), int(u), float(r))
            for s, u, r in zip(
                state["history_step"], state["history_uid"], state["history_rating"], strict=True
            )
        ]
