"""Runs judge queries concurrently so the training loop never waits on a VLM.

The trainer ``submit``s queries with a tag (what the answer is for) and ``poll``s for finished
ones between environment steps; ``wait_all`` drains at the end of a run. With
``max_concurrency=0`` every query runs inline in ``submit`` (no threads): the simulated teacher
answers in microseconds. A judge that raises is answered NO_DECISION, so training goes on.

The counters (``stats``) count an answer when the run receives it from ``poll`` or
``wait_all``, not when the provider sends it: a run that collects answers at fixed steps then
logs the same counters at every step however fast the network was. A checkpoint
(``state_dict``) waits for the queries in flight and keeps their answers untaken, so a resumed
run takes and counts them at the step the uninterrupted run does, wherever the checkpoint fell.
"""

from __future__ import annotations

import itertools
import logging
import threading
from concurrent.futures import Future, ThreadPoolExecutor
from concurrent.futures import wait as wait_futures
from typing import Any

import numpy as np

from goalladder.judges.base import Answer, Judge, Observation, Query, Verdict
from goalladder.judges.wrappers import BudgetJudge, iter_judge_chain, provider_queries

logger = logging.getLogger(__name__)

Result = tuple[object, Query, Answer]

_COUNTERS = (
    "answers",
    "queries",
    "cached",
    "first",
    "second",
    "no_decision",
    "errors",
    "transport_errors",
    "budget_skipped",
    "cost_usd",
    "input_tokens",
    "output_tokens",
    "latency_s",
)


class JudgePool:
    def __init__(self, judge: Judge, *, max_concurrency: int = 4) -> None:
        if max_concurrency < 0:
            raise ValueError("max_concurrency must be >= 0")
        self.judge = judge
        self._executor = (
            ThreadPoolExecutor(max_concurrency, thread_name_prefix="judge")
            if max_concurrency > 0
            else None
        )
        self._budget = next(
            (link for link in iter_judge_chain(judge) if isinstance(link, BudgetJudge)), None
        )
        self._lock = threading.Lock()
        # ticket -> future; a worker removes its ticket when its answer is recorded, so a
        # finished future always has its result in ``_finished`` already.
        self._pending: dict[int, Future[None] | None] = {}
        self._tickets = itertools.count()
        self._finished: list[Result] = []
        self._counted_untaken = 0  # the first ones of _finished, counted by count_arrived
        self._counters = dict.fromkeys(_COUNTERS, 0.0)
        self._closed = False

    def submit(self, query: Query, tag: object = None) -> None:
        """Queue ``query``; its answer comes back from :meth:`poll` with ``tag``."""
        if self._closed:
            raise RuntimeError("JudgePool is closed")
        if self._executor is None:
            self._finish(tag, query, self._run(query))
            return
        with self._lock:
            ticket = next(self._tickets)
            self._pending[ticket] = None
        future = self._executor.submit(self._work, ticket, query, tag)
        with self._lock:
            if ticket in self._pending:
                self._pending[ticket] = future

    def poll(self) -> list[Result]:
        """Answers finished since the last poll (never blocks)."""
        with self._lock:
            self._count_uncounted()
            finished, self._finished = self._finished, []
            self._counted_untaken = 0
        return finished

    def count_arrived(self) -> None:
        """Wait for the queries in flight and count every answer not taken yet, leaving it to
        be taken (at the end of a run: its totals then include what it paid for last)."""
        self.settle()
        with self._lock:
            self._count_uncounted()

    def settle(self, timeout: float | None = None) -> None:
        """Wait up to ``timeout`` seconds for every pending query; the answers stay untaken."""
        with self._lock:
            pending = [future for future in self._pending.values() if future is not None]
        if pending:
            wait_futures(pending, timeout=timeout)

    def wait_all(self, timeout: float | None = None) -> list[Result]:
        """Wait up to ``timeout`` seconds for every pending query, then :meth:`poll`."""
        self.settle(timeout)
        return self.poll()

    @property
    def inline(self) -> bool:
        """Whether every query is answered within ``submit`` (no threads)."""
        return self._executor is None

    @property
    def budget_exhausted(self) -> bool:
        return self._budget is not None and self._budget.exhausted

    @property
    def stats(self) -> dict[str, float]:
        with self._lock:
            stats = dict(self._counters)
            # Asked and not yet taken by the run: in flight, or arrived and waiting for a poll.
            stats["pending"] = float(len(self._pending) + len(self._finished))
        stats["budget_exhausted"] = float(self.budget_exhausted)
        return stats

    def metrics(self) -> dict[str, float]:
        """The stats as log keys (``vlm/queries``, ...), as every method that asks logs them."""
        return {f"vlm/{k}": float(v) for k, v in self.stats.items()}

    def state_dict(self) -> dict[str, object]:
        """Counters, the answers not yet taken (after waiting for those in flight), and the
        state of every wrapped judge that has one (the budget spent, the simulated teacher's
        random generator), for resuming a run."""
        self.settle()
        with self._lock:
            counters = dict(self._counters)
            untaken = [_result_state(result) for result in self._finished]
        judges = [
            {"type": type(link).__name__, "state": save()}
            for link in iter_judge_chain(self.judge)
            if callable(save := getattr(link, "state_dict", None))
        ]
        return {
            "counters": counters,
            "untaken": untaken,
            "counted_untaken": self._counted_untaken,
            "judges": judges,
        }

    def load_state_dict(self, state: dict[str, object]) -> None:
        counters = state.get("counters", {})
        with self._lock:
            if isinstance(counters, dict):
                for key in _COUNTERS:
                    self._counters[key] = float(counters.get(key, 0.0))
            untaken = state.get("untaken", [])
            self._finished = (
                [_result_of(entry) for entry in untaken] if isinstance(untaken, list) else []
            )
            self._counted_untaken = int(state.get("counted_untaken", 0))  # type: ignore[call-overload]
        saved = state.get("judges", [])
        links = [
            link
            for link in iter_judge_chain(self.judge)
            if callable(getattr(link, "load_state_dict", None))
        ]
        for entry in saved if isinstance(saved, list) else []:
            match = next((link for link in links if type(link).__name__ == entry["type"]), None)
            if match is not None:
                links.remove(match)
                match.load_state_dict(entry["state"])  # type: ignore[attr-defined]

    def close(self) -> None:
        """Cancel queued queries, cut retry waits short, finish running ones, close the judge."""
        if self._closed:
            return
        self._closed = True
        for link in iter_judge_chain(self.judge):
            stop = getattr(link, "stop_waiting", None)
            if callable(stop):
                stop()
        if self._executor is not None:
            self._executor.shutdown(wait=True, cancel_futures=True)
        self.judge.close()

    def _run(self, query: Query) -> Answer:
        try:
            return self.judge.judge(query)
        except Exception as exc:  # a judge must not raise; if one does, training goes on
            logger.exception("judge %s raised", self.judge.name)
            return Answer(
                Verdict.NO_DECISION,
                error=f"judge raised {type(exc).__name__}: {exc}",
                extra={"transport_error": True},
            )

    def _work(self, ticket: int, query: Query, tag: object) -> None:
        self._finish(tag, query, self._run(query), ticket)

    def _finish(self, tag: object, query: Query, answer: Answer, ticket: int | None = None) -> None:
        with self._lock:
            if ticket is not None:
                self._pending.pop(ticket, None)
            self._finished.append((tag, query, answer))

    def _count_uncounted(self) -> None:
        """Count the answers arrived and not counted yet (under the lock)."""
        for _, _, answer in self._finished[self._counted_untaken :]:
            self._count(answer)
        self._counted_untaken = len(self._finished)

    def _count(self, answer: Answer) -> None:
        counters = self._counters
        counters["answers"] += 1
        counters["queries"] += provider_queries(answer)
        counters["cached"] += answer.cached
        counters["first"] += answer.verdict == Verdict.FIRST
        counters["second"] += answer.verdict == Verdict.SECOND
        counters["no_decision"] += answer.verdict == Verdict.NO_DECISION
        if answer.extra.get("budget_exhausted"):
            counters["budget_skipped"] += 1
        elif answer.error is not None:
            counters["errors"] += 1
            counters["transport_errors"] += bool(answer.extra.get("transport_error"))
        counters["cost_usd"] += answer.cost_usd
        counters["input_tokens"] += answer.input_tokens
        counters["output_tokens"] += answer.output_tokens
        counters["latency_s"] += answer.latency_s


# -- answers in a checkpoint (plain types only: checkpoints load with weights_only=True) -----


def _result_state(result: Result) -> dict[str, Any]:
    tag, query, answer = result
    extra = {k: v for k, v in answer.extra.items() if v is None or isinstance(v, (str, int, float))}
    return {
        "tag": tag,  # ints and strings, or tuples of them
        "frames": [np.array(query.first.frame), np.array(query.second.frame)],
        "progress": [float(query.first.progress), float(query.second.progress)],
        "instruction": query.instruction,
        "verdict": int(answer.verdict),
        "answer": {
            "raw": answer.raw,
            "latency_s": answer.latency_s,
            "input_tokens": answer.input_tokens,
            "output_tokens": answer.output_tokens,
            "cost_usd": answer.cost_usd,
            "cached": answer.cached,
            "error": answer.error,
            "extra": extra,
        },
    }


def _result_of(entry: dict[str, Any]) -> Result:
    first, second = (
        Observation(frame, progress)
        for frame, progress in zip(entry["frames"], entry["progress"], strict=True)
    )
    answer = Answer(Verdict(int(entry["verdict"])), **entry["answer"])
    return entry["tag"], Query(first, second, entry["instruction"]), answer
