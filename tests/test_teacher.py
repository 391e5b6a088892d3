import math
from typing import get_args

import numpy as np
import pytest

from goalladder.judges.base import Judge, Observation, Query, Verdict
from goalladder.judges.simulated import PRESETS, SimulatedTeacher, TeacherConfig, TeacherPreset

N = 20_000
FRAME = np.zeros((2, 2, 3), dtype=np.uint8)


def ask(teacher: SimulatedTeacher, first: float, second: float) -> Verdict:
    query = Query(Observation(FRAME, first), Observation(FRAME, second), "open the drawer")
    return teacher.judge(query).verdict


def random_pairs(n: int = N, seed: int = 0) -> np.ndarray:
    return np.random.default_rng(seed).uniform(0.0, 1.0, size=(n, 2))


def assert_rate(count: int, n: int, p: float) -> None:
    """Within 4 binomial standard deviations."""
    sigma = math.sqrt(p * (1 - p) / n)
    assert abs(count / n - p) <= 4 * sigma + 1e-12, f"{count}/{n} = {count / n:.4f}, expected {p}"


def right_answer(first: float, second: float) -> Verdict:
    return Verdict.SECOND if second > first else Verdict.FIRST


def tally(teacher: SimulatedTeacher, pairs: np.ndarray) -> dict[str, int]:
    counts = {"right": 0, "wrong": 0, "undecided": 0, "first": 0, "second": 0}
    for first, second in pairs:
        verdict = ask(teacher, first, second)
        if verdict == Verdict.NO_DECISION:
            counts["undecided"] += 1
            continue
        counts["first" if verdict == Verdict.FIRST else "second"] += 1
        counts["right" if verdict == right_answer(first, second) else "wrong"] += 1
    return counts


def test_is_a_judge_with_readable_answers():
    teacher = SimulatedTeacher(TeacherConfig(preset="oracle"))
    assert isinstance(teacher, Judge)
    assert teacher.name == "simulated/oracle"
    answer = teacher.judge(Query(Observation(FRAME, 0.1), Observation(FRAME, 0.9), "x"))
    assert answer.verdict == Verdict.SECOND
    assert answer.raw == "simulated: second"
    assert SimulatedTeacher().name == "simulated/vlm-like"
    mistaken = SimulatedTeacher(TeacherConfig(preset="mistake", mistake_rate=0.25))
    assert mistaken.name == "simulated/mistake(mistake_rate=0.25)"


def test_oracle_is_always_right_and_undecided_on_ties():
    teacher = SimulatedTeacher(TeacherConfig(preset="oracle"))
    counts = tally(teacher, random_pairs(2000))
    assert counts["right"] == 2000
    assert ask(teacher, 0.5, 0.5) == Verdict.NO_DECISION


def test_nan_progress_is_no_decision_even_for_a_biased_teacher():
    teacher = SimulatedTeacher(TeacherConfig(preset="vlm-like", position_bias=1.0))
    for _ in range(100):
        assert ask(teacher, float("nan"), 0.3) == Verdict.NO_DECISION
        assert ask(teacher, 0.3, float("nan")) == Verdict.NO_DECISION


@pytest.mark.parametrize("rate", [0.1, 0.25, 0.4])
def test_mistake_rate(rate):
    teacher = SimulatedTeacher(TeacherConfig(preset="mistake", mistake_rate=rate), seed=1)
    counts = tally(teacher, random_pairs())
    assert counts["undecided"] == 0
    assert_rate(counts["wrong"], N, rate)


def test_skip_rate_and_decisions_stay_right():
    teacher = SimulatedTeacher(TeacherConfig(preset="skip"), seed=2)
    counts = tally(teacher, random_pairs())
    assert_rate(counts["undecided"], N, 0.1)
    assert counts["wrong"] == 0


def test_equal_margin_is_in_units_of_the_progress_scale():
    teacher = SimulatedTeacher(TeacherConfig(preset="equal", progress_scale=10.0))
    assert ask(teacher, 3.0, 3.9) == Verdict.NO_DECISION  # 0.09 of the scale
    assert ask(teacher, 3.0, 2.1) == Verdict.NO_DECISION
    assert ask(teacher, 3.0, 4.1) == Verdict.SECOND
    pairs = random_pairs(2000)
    counts = tally(SimulatedTeacher(TeacherConfig(preset="equal")), pairs)
    assert counts["undecided"] == int(np.sum(np.abs(pairs[:, 0] - pairs[:, 1]) <= 0.1))
    assert counts["wrong"] == 0


def test_noisy_teacher_follows_bradley_terry():
    teacher = SimulatedTeacher(TeacherConfig(preset="noisy"), seed=3)
    for d in (0.5, 2.0):
        seconds = sum(ask(teacher, 0.0, d) == Verdict.SECOND for _ in range(N))
        assert_rate(seconds, N, 1 / (1 + math.exp(-d)))  # beta = 1


@pytest.mark.parametrize("bias", [0.4, -0.4])
def test_position_bias_when_unsure(bias):
    # every pair is "equal": the teacher answers its favoured side with probability |bias|
    config = TeacherConfig(preset="equal", equal_margin=1.0, position_bias=bias)
    counts = tally(SimulatedTeacher(config, seed=4), random_pairs())
    favoured, other = ("first", "second") if bias > 0 else ("second", "first")
    assert counts[other] == 0
    assert_rate(counts[favoured], N, abs(bias))


def test_position_bias_shifts_bradley_terry_at_no_evidence():
    config = TeacherConfig(preset="noisy", position_bias=0.4)
    teacher = SimulatedTeacher(config, seed=5)
    firsts = sum(ask(teacher, 0.5, 0.5 + 1e-9) == Verdict.FIRST for _ in range(N))
    assert_rate(firsts, N, (1 + 0.4) / 2)


def test_position_bias_does_not_touch_a_rational_decision():
    config = TeacherConfig(preset="oracle", position_bias=-1.0)
    counts = tally(SimulatedTeacher(config), random_pairs(2000))
    assert counts["right"] == 2000


def test_vlm_like_preset_is_wrong_or_undecided_about_a_quarter_of_the_time():
    values = TeacherConfig().resolved()
    assert values == {**PRESETS["vlm-like"], "progress_scale": 1.0}
    assert values["position_bias"] < 0  # leans to the second image
    counts = tally(SimulatedTeacher(seed=6), random_pairs())
    assert 0.2 < (counts["wrong"] + counts["undecided"]) / N < 0.3
    assert counts["second"] > counts["first"]


def test_overrides_replace_the_preset_values():
    values = TeacherConfig(preset="skip", mistake_rate=0.2, rationality=3.0).resolved()
    assert values["no_decision_rate"] == 0.1
    assert values["mistake_rate"] == 0.2
    assert values["rationality"] == 3.0


@pytest.mark.parametrize(
    "kwargs",
    [
        {"preset": "bogus"},
        {"mistake_rate": 1.5},
        {"no_decision_rate": -0.1},
        {"position_bias": 2.0},
        {"rationality": 0.0},
        {"equal_margin": -1.0},
        {"progress_scale": 0.0},
    ],
)
def test_invalid_settings_are_rejected(kwargs):
    with pytest.raises(ValueError):
        TeacherConfig(**kwargs)


def test_unknown_preset_error_names_every_preset():
    assert tuple(PRESETS) == get_args(TeacherPreset)  # the check reads the Literal
    expected = r"preset must be one of oracle, mistake, .*, vlm-like, got 'bogus'"
    with pytest.raises(ValueError, match=expected):
        TeacherConfig(preset="bogus")  # type: ignore[arg-type]


def test_same_seed_same_answers_and_state_round_trip():
    pairs = random_pairs(500)
    a, b = SimulatedTeacher(seed=7), SimulatedTeacher(seed=7)
    assert [ask(a, *p) for p in pairs] == [ask(b, *p) for p in pairs]
    restored = SimulatedTeacher(seed=99)
    restored.load_state_dict(a.state_dict())
    assert [ask(restored, *p) for p in pairs] == [ask(a, *p) for p in pairs]
