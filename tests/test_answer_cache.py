"""The answer cache keys a query by its occurrence in the run: a comparison asked again is
fresh evidence from a noisy judge, while a rerun or a resume replays the same sequence from
the cache and pays nothing."""

from __future__ import annotations

import numpy as np

from goalladder.judges.base import Observation, Query, Verdict
from goalladder.judges.cache import CachingJudge
from goalladder.judges.simulated import SimulatedTeacher, TeacherConfig


def noisy() -> SimulatedTeacher:
    return SimulatedTeacher(TeacherConfig(preset="oracle", mistake_rate=0.4), seed=1)


def pair() -> Query:
    frames = [np.full((8, 8, 3), value, np.uint8) for value in (10, 200)]
    return Query(Observation(frames[0], 0.0), Observation(frames[1], 1.0), "reach the goal")


def ask(judge: CachingJudge, times: int) -> list:
    return [judge.judge(pair()) for _ in range(times)]


def test_a_repeated_comparison_is_asked_afresh(tmp_path):
    judge = CachingJudge(noisy(), tmp_path / "cache.sqlite")
    answers = ask(judge, 40)
    assert not any(a.cached for a in answers)  # 40 askings of one pair: 40 paid answers
    verdicts = {a.verdict for a in answers}
    assert verdicts == {Verdict.FIRST, Verdict.SECOND}  # the noise shows: no answer replayed
    judge.close()


def test_a_rerun_and_a_resume_replay_the_sequence_from_the_cache(tmp_path):
    first = CachingJudge(noisy(), tmp_path / "cache.sqlite")
    paid = [a.verdict for a in ask(first, 30)]
    first.close()

    rerun = CachingJudge(noisy(), tmp_path / "cache.sqlite")  # the same run from scratch
    replayed = ask(rerun, 30)
    assert all(a.cached for a in replayed) and [a.verdict for a in replayed] == paid
    rerun.close()

    resumed = CachingJudge(noisy(), tmp_path / "cache.sqlite")
    halfway = {"asked": {k: 12 for k in rerun.state_dict()["asked"]}}  # a checkpoint at 12
    resumed.load_state_dict(halfway)
    after = ask(resumed, 20)
    assert [a.cached for a in after] == [True] * 18 + [False] * 2  # 12 + 18 = 30 asked before
    assert [a.verdict for a in after[:18]] == paid[12:]
    resumed.close()
