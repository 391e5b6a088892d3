"""The distance to the target: the paper's plain one, and the consensus of several goals."""

import numpy as np
import pytest
import torch

from goalladder.method.goal_metric import GoalMetric, PixelFeatures


def test_one_goal_is_the_plain_euclidean_distance():
    metric = GoalMetric(goals=1)
    metric.fit(torch.tensor([[1.0, 2.0]]), None)
    features = torch.tensor([[1.0, 2.0], [4.0, 6.0]])
    torch.testing.assert_close(metric.distances(features), torch.tensor([0.0, 5.0]))


def test_consensus_weights_by_hand():
    # Two goals agree on feature 0 (both 1) and disagree on feature 1 (0 and 2); the replay
    # has feature 0 at 0 and feature 1 spread around 1.
    goals = torch.tensor([[1.0, 0.0], [1.0, 2.0]])
    replay = torch.tensor([[0.0, 0.0], [0.0, 2.0], [0.0, 1.0], [0.0, 1.0]])
    metric = GoalMetric(goals=2, eps=0.5)
    metric.fit(goals, replay)
    # centre (1, 1); raw weights: (1 - 0)^2 / (0 + 0 + 0.5) = 2 and (1 - 1)^2 / (...) = 0
    torch.testing.assert_close(metric.center, torch.tensor([1.0, 1.0]))
    torch.testing.assert_close(metric.weights, torch.tensor([2.0, 0.0]) / 1.0)
    # only the shared feature counts: sqrt(2 * (x0 - 1)^2)
    far = metric.distances(torch.tensor([[0.0, 1.0], [1.0, 7.0]]))
    torch.testing.assert_close(far, torch.tensor([2**0.5, 0.0]))


def test_what_equally_good_goals_disagree_on_counts_less():
    rng = np.random.default_rng(0)
    # feature 0: the task (1 in goals, 0 in most frames); feature 1: the arm, anywhere.
    goals = torch.tensor([[1.0, a] for a in rng.uniform(-3, 3, 5)], dtype=torch.float32)
    replay = torch.tensor(
        np.stack([rng.random(500) < 0.1, rng.uniform(-3, 3, 500)], axis=1), dtype=torch.float32
    )
    plain, consensus = GoalMetric(1), GoalMetric(5)
    plain.fit(goals[:1], None)
    consensus.fit(goals, replay)
    done_elsewhere = torch.tensor([[1.0, goals[0, 1] + 2.5]])
    undone_at_the_pose = torch.tensor([[0.0, goals[0, 1]]])
    # the plain distance prefers the undone task at the goal's arm pose; the consensus not
    assert plain.distances(undone_at_the_pose) < plain.distances(done_elsewhere)
    assert consensus.distances(done_elsewhere) < consensus.distances(undone_at_the_pose)


def test_pushed_past_the_target_a_frame_beyond_it_is_nearer_than_the_target():
    metric = GoalMetric(goals=1)
    target, below = torch.tensor([1.0, 1.0]), torch.tensor([0.0, 1.0])
    metric.fit(target[None], None)
    metric.push_past(below, share=0.5)
    torch.testing.assert_close(metric.center, torch.tensor([1.5, 1.0]))
    beyond, at_target, at_below = metric.distances(torch.tensor([[1.5, 1.0], [1, 1], [0, 1]]))
    assert beyond < at_target < at_below  # ordered along the climb, the top goal no longer best
    with pytest.raises(ValueError, match="features"):
        metric.push_past(torch.zeros(3), share=0.5)
    with pytest.raises(RuntimeError, match="fit"):
        GoalMetric(1).push_past(below, share=0.5)


def test_bad_use_is_refused():
    with pytest.raises(ValueError, match="at least 1"):
        GoalMetric(0)
    metric = GoalMetric(3)
    with pytest.raises(RuntimeError, match="fit"):
        metric.distances(torch.zeros(1, 2))
    with pytest.raises(ValueError, match="sample of the replay"):
        metric.fit(torch.zeros(3, 2), None)
    metric.fit(torch.rand(3, 2), torch.rand(10, 2))
    with pytest.raises(ValueError, match="features"):
        metric.distances(torch.zeros(4, 3))


def test_state_round_trip():
    metric = GoalMetric(2)
    metric.fit(torch.rand(2, 6), torch.rand(20, 6))
    other = GoalMetric(1)
    other.load_state_dict(metric.state_dict())
    x = torch.rand(7, 6)
    torch.testing.assert_close(other.distances(x), metric.distances(x))


def test_pixel_features_are_the_frame_in_unit_range():
    frames = np.zeros((2, 4, 4, 3), dtype=np.uint8)
    frames[1, 0, 0, 2] = 255
    features = PixelFeatures()(frames)
    assert features.shape == (2, 48) and features.dtype == torch.float32
    assert features[1, 2] == 1.0 and features.sum() == 1.0


def test_pixel_cells_are_the_means_of_the_frame_over_a_grid():
    frames = np.zeros((1, 4, 4, 3), dtype=np.uint8)
    frames[0, :2, :2, 0] = 255  # the top-left cell's red, fully on
    frames[0, 3, 3, 1] = 255  # one pixel of the bottom-right cell's green
    features = PixelFeatures(cells=2)(frames)
    assert features.shape == (1, 12)  # channel-major: 3 channels x 2 x 2 cells
    np.testing.assert_allclose(features[0].numpy(), [1, 0, 0, 0, 0, 0, 0, 0.25, 0, 0, 0, 0])
    with pytest.raises(ValueError, match="cells"):
        PixelFeatures(cells=0)
