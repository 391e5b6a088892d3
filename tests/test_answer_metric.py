"""The metric learned from the judge's answers: the weights, the log of answers, and the
GoalLadder reward source that gathers and uses them."""

import numpy as np
import pytest
import torch
from test_goalladder_method import cartpole_frames, filled_replay, make_source

from goalladder.method.answer_metric import MIN_PAIRS, AnswerLog, fit_answer_weights
from goalladder.method.goal_metric import GoalMetric


def judged_pairs(n: int, features: int, decide, seed: int = 0):
    """Pairs of random features; the winner is the one ``decide`` finds nearer the goal."""
    g = torch.Generator().manual_seed(seed)
    a, b = torch.randn(n, features, generator=g), torch.randn(n, features, generator=g)
    a_wins = decide(a, b)
    return torch.where(a_wins[:, None], a, b), torch.where(a_wins[:, None], b, a)


def test_the_feature_that_decides_the_answers_gets_the_weight():
    # Feature 0 is the object (nearer 0 wins); the other 15 are the arm, which the judge ignores.
    winners, losers = judged_pairs(400, 16, lambda a, b: a[:, 0].abs() < b[:, 0].abs())
    weights = fit_answer_weights(winners, losers, torch.zeros(16))
    assert weights.mean().item() == pytest.approx(1.0)
    assert weights[0] > 5 * weights[1:].max()
    metric = GoalMetric(1)
    metric.fit(torch.zeros(1, 16), None)
    before = (metric.distances(losers) > metric.distances(winners)).float().mean()
    metric.weigh_by_answers(winners, losers)
    after = (metric.distances(losers) > metric.distances(winners)).float().mean()
    assert before < 0.7 and after > 0.9


def test_answers_that_follow_no_feature_leave_the_weights_near_equal():
    g = torch.Generator().manual_seed(1)
    coin = torch.rand(400, generator=g) < 0.5
    winners, losers = judged_pairs(400, 16, lambda a, b: coin)
    weights = fit_answer_weights(winners, losers, torch.zeros(16))
    assert weights.max() < 2.0 and weights.min() > 0.5


def test_bad_shapes_are_refused():
    with pytest.raises(ValueError, match="need winners and losers"):
        fit_answer_weights(torch.zeros(4, 3), torch.zeros(4, 2), torch.zeros(3))


def test_the_log_keeps_the_newest_answers_and_round_trips():
    log = AnswerLog(capacity=3)
    frames = [np.full((2, 2, 3), i, np.uint8) for i in range(5)]
    for i in range(4):
        log.add(frames[i], frames[i + 1])
    log.add(np.zeros((1, 1, 3), np.uint8), frames[0])  # a placeholder: not an answer
    winners, losers = log.frames()
    assert len(log) == 3 and [int(w[0, 0, 0]) for w in winners] == [1, 2, 3]
    assert [int(x[0, 0, 0]) for x in losers] == [2, 3, 4]
    copy = AnswerLog(capacity=1)
    copy.load_state_dict(log.state_dict())
    np.testing.assert_array_equal(copy.frames()[0], winners)
    assert copy.capacity == 3
    with pytest.raises(ValueError, match="capacity"):
        AnswerLog(capacity=0)


@pytest.fixture(scope="module")
def rows():
    torch.manual_seed(0)
    return cartpole_frames(120)


def test_goalladder_learns_the_metric_from_its_judges_answers_and_resumes_it(rows):
    source = make_source(metric_from_answers=True)
    replay = filled_replay(source, rows, capacity=120)
    source.on_episode_end(replay, np.arange(60, 120))
    for step in range(10, 200, 10):  # feedback every 10 steps, a target every 30
        source.after_step(step, replay)
    assert len(source.answers) >= MIN_PAIRS  # every decided comparison, winner first
    figures = source.metrics()
    assert figures["answers/pairs"] >= MIN_PAIRS
    assert 0.0 <= figures["answers/agree_before"] <= 1.0 and figures["answers/agree"] >= 0.5
    weights = source.metric.weights
    assert weights is not None and weights.mean().item() == pytest.approx(1.0, rel=1e-4)
    assert not torch.allclose(weights, torch.ones_like(weights))

    resumed = make_source(metric_from_answers=True)
    resumed.load_state_dict(source.state_dict())
    assert len(resumed.answers) == len(source.answers) and resumed.metrics() == figures
    torch.testing.assert_close(resumed.metric.weights, weights)
    source.update_target(step=210, replay=replay)  # refitted from the same answers
    resumed.update_target(step=210, replay=replay)
    torch.testing.assert_close(resumed.metric.weights, source.metric.weights)


def test_without_the_option_no_answers_are_kept(rows):
    source = make_source()
    replay = filled_replay(source, rows[:60], capacity=60)
    source.on_episode_end(replay, np.arange(60))
    for step in range(10, 70, 10):
        source.after_step(step, replay)
    assert source.answers is None and source.metric.weights is None
    assert not any(key.startswith("answers/") for key in source.metrics())
