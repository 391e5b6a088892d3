"""One feedback session of Algorithm 1: discovery, then ranking, through a judge pool.

Discovery compares each newly seen observation with the top goal (a win enters the buffer at
the mean rating); ranking compares pairs of candidates and moves their ELO ratings. Training
and the ranking benchmark both run this code.

When answers are applied decides whether a run can be reproduced:

- An inline pool (``max_concurrency=0``, the simulated teacher) answers during ``submit``:
  each answer is applied before the next query is asked, so a session is synchronous.
- A threaded pool (a real VLM) answers whenever the provider does. Applying answers as they
  arrive would make the run depend on the network's timing, so a session's answers are
  taken and applied, in the order they were asked, at the start of the next session: at a
  fixed step, waiting only if the VLM is late. A checkpoint waits for the answers in flight
  and the pool keeps them untaken, so a resumed run applies them at the same step as an
  uninterrupted one, and asks the judge (and its cache) the same queries in the same order.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any, cast

import numpy as np

from goalladder.judges.base import Observation, Query, Verdict
from goalladder.judges.pool import JudgePool, Result
from goalladder.method.answer_metric import AnswerLog
from goalladder.method.goal_buffer import GoalBuffer

DISCOVERY, RANKING = "discovery", "ranking"


class FeedbackSession:
    def __init__(
        self,
        goals: GoalBuffer,
        pool: JudgePool,
        instruction: str,
        ranking_pairs: int,
        answers: AnswerLog | None = None,
    ) -> None:
        """``answers``: where the frames of each decided comparison are kept, winner first
        (for a metric learned from them)."""
        self.goals = goals
        self.answers = answers
        self.pool = pool
        self.instruction = instruction
        self.ranking_pairs = ranking_pairs
        self.deferred = not pool.inline
        self.admitted = 0
        """Observations that entered the buffer through discovery, over the run."""
        self.beaten: dict[int, np.ndarray] = {}
        """For each candidate discovery admitted and the buffer still holds: the frame of the
        top goal it was judged nearer the goal than (the rung it climbed over)."""
        self._asked = 0  # queries submitted over the run: their order of application
        self._held: list[Result] = []  # answers an older checkpoint held, for the next session

    def run(self, observations: Sequence[Observation], step: int) -> None:
        """Apply the previous session's answers (deferred mode), then ask the discovery
        comparisons of ``observations`` and the ranking pairs."""
        if self.deferred:
            self._apply(self._held + self.pool.wait_all(), step)
            self._held = []
        live = {c.uid for c in self.goals}
        self.beaten = {uid: frame for uid, frame in self.beaten.items() if uid in live}
        for seen in observations:
            # Against the top goal as it stands now: in greedy mode with an inline judge the
            # previous answer may already have replaced it.
            top = self.goals.top.observation()
            self._submit(Query(first=top, second=seen, instruction=self.instruction), DISCOVERY)
            self.apply_answers(step)
        for a, b in self.goals.sample_pairs(self.ranking_pairs):
            query = Query(
                first=a.observation(), second=b.observation(), instruction=self.instruction
            )
            self._submit(query, RANKING, a.uid, b.uid)
        self.apply_answers(step)

    def _submit(self, query: Query, *tag: object) -> None:
        self.pool.submit(query, tag=(self._asked, *tag))
        self._asked += 1

    def apply_answers(self, step: int) -> None:
        """Apply the answers that have arrived (inline pool; never blocks). A deferred
        session takes them at the next session instead, so what the run has received, and
        counts, at any step does not depend on the network's timing."""
        if not self.deferred:
            self._apply(self.pool.poll(), step)

    def _apply(self, results: list[Result], step: int) -> None:
        for tag, query, answer in sorted(results, key=lambda r: cast(tuple, r[0])[0]):
            _, kind, *uids = cast(tuple, tag)
            if self.answers is not None and answer.verdict != Verdict.NO_DECISION:
                first, second = query.first.frame, query.second.frame
                won_first = answer.verdict == Verdict.FIRST
                self.answers.add(*((first, second) if won_first else (second, first)))
            if kind == DISCOVERY:
                seen = query.second
                added = self.goals.discovery_outcome(
                    seen.frame, seen.progress, step, answer.verdict
                )
                if added is not None:
                    self.admitted += 1
                    self.beaten[added.uid] = query.first.frame
            else:
                # A no-op for a candidate pruned while its comparison was in flight.
                self.goals.apply_ranking(uids[0], uids[1], answer.verdict, step=step)

    # -- checkpoints --------------------------------------------------------------------------
    def state_dict(self) -> dict[str, Any]:
        """The counters and the rungs climbed over (the answers in flight are the pool's)."""
        return {"admitted": self.admitted, "asked": self._asked, "beaten": self.beaten}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        from goalladder.judges.base import Answer

        self.admitted = int(state["admitted"])
        self._asked = int(state.get("asked", 0))
        self.beaten = {int(uid): frame for uid, frame in state.get("beaten", {}).items()}
        self._held = []
        for entry in state.get("held", []):  # answers held by checkpoints of older versions
            frame = entry["frame"] if entry["frame"] is not None else np.zeros((1, 1, 3), np.uint8)
            seen = Observation(frame=frame, progress=float(entry["progress"]))
            query = Query(first=seen, second=seen, instruction=self.instruction)
            tag = (int(entry["order"]), entry["kind"], *(int(u) for u in entry["uids"]))
            self._held.append((tag, query, Answer(Verdict(int(entry["verdict"])))))
