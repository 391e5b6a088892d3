import pytest
import torch

from goalladder.method.latent_reward import LatentReward, latent_distances

torch.set_num_threads(1)


def test_latent_distances_are_euclidean():
    latents = torch.tensor([[0.0, 0.0], [3.0, 4.0], [1.0, 1.0]])
    goal = torch.tensor([0.0, 0.0])
    torch.testing.assert_close(latent_distances(latents, goal), torch.tensor([0.0, 5.0, 2**0.5]))
    with pytest.raises(ValueError):
        latent_distances(latents, torch.zeros(3))


def test_reward_by_hand():
    reward = LatentReward(gamma=2.0)
    reward.fit(torch.tensor([1.0, 3.0, 5.0]))
    # ((5 - d) / 4) ** 2
    torch.testing.assert_close(
        reward(torch.tensor([1.0, 3.0, 5.0, 0.0, 9.0])), torch.tensor([1.0, 0.25, 0.0, 1.0, 0.0])
    )


def test_reward_is_in_unit_interval_and_non_increasing_in_distance():
    torch.manual_seed(0)
    distances = torch.rand(1000) * 7 + 0.5
    reward = LatentReward()
    assert reward.gamma == 20.0
    reward.fit(distances)
    probe = torch.linspace(0.0, 10.0, 2001)  # beyond the fitted range on both sides
    values = reward(probe)
    assert float(values.min()) >= 0.0 and float(values.max()) <= 1.0
    assert bool((values[1:] <= values[:-1]).all())
    assert float(reward(distances.min().unsqueeze(0))) == 1.0
    assert float(reward(distances.max().unsqueeze(0))) == 0.0


def test_gamma_concentrates_reward_near_the_goal():
    sharp, flat = LatentReward(gamma=20.0), LatentReward(gamma=1.0)
    distances = torch.tensor([0.0, 1.0])
    sharp.fit(distances)
    flat.fit(distances)
    halfway = torch.tensor([0.5])
    assert float(flat(halfway)) == pytest.approx(0.5)
    assert float(sharp(halfway)) == pytest.approx(0.5**20)


def test_equal_distances_give_ones_and_unfitted_raises():
    reward = LatentReward()
    with pytest.raises(RuntimeError):
        reward(torch.tensor([1.0]))
    with pytest.raises(ValueError):
        reward.fit(torch.tensor([]))
    reward.fit(torch.full((5,), 2.0))
    torch.testing.assert_close(reward(torch.tensor([1.0, 2.0, 3.0])), torch.ones(3))


def test_state_dict_round_trip():
    reward = LatentReward(gamma=5.0)
    reward.fit(torch.tensor([0.5, 2.5]))
    restored = LatentReward()
    restored.load_state_dict(reward.state_dict())
    probe = torch.tensor([0.7, 1.9])
    torch.testing.assert_close(restored(probe), reward(probe))
    assert restored.gamma == 5.0
    empty = LatentReward()
    empty.load_state_dict(LatentReward().state_dict())
    assert not empty.fitted


def test_rank_closeness_by_hand():
    reward = LatentReward(gamma=1.0, normalisation="rank")
    reward.fit(torch.tensor([4.0, 1.0, 3.0, 2.0]))
    # The share of fitted distances at least as far: 1 -> 4/4, 2.5 -> 2/4, 4 -> 1/4, 9 -> 0.
    torch.testing.assert_close(
        reward(torch.tensor([0.5, 1.0, 2.5, 4.0, 9.0])), torch.tensor([1.0, 1.0, 0.5, 0.25, 0.0])
    )


def test_rank_reward_keeps_its_scale_when_the_encoder_changes():
    """A refreshed encoder that stretches or squashes the distances, keeping their order,
    leaves every rank reward as it was; min-max rewards move (here their mean)."""
    torch.manual_seed(0)
    distances = torch.rand(5000) + 0.1
    reshaped = 4.0 * distances**3  # the same order, another geometry
    means = {}
    for normalisation in ("rank", "min-max"):
        before, after = (LatentReward(20.0, normalisation) for _ in range(2))  # type: ignore[arg-type]
        before.fit(distances)
        after.fit(reshaped)
        means[normalisation] = (float(before(distances).mean()), float(after(reshaped).mean()))
        if normalisation == "rank":
            torch.testing.assert_close(before(distances), after(reshaped))
    assert means["rank"][0] == pytest.approx(1 / 21, rel=0.01)
    assert abs(means["min-max"][0] - means["min-max"][1]) > 0.01


def test_rank_state_round_trip_scores_new_distances_alike():
    reward = LatentReward(gamma=5.0, normalisation="rank")
    reward.fit(torch.rand(100))
    restored = LatentReward(gamma=1.0)
    restored.load_state_dict(reward.state_dict())
    probe = torch.linspace(-0.1, 1.1, 50)
    torch.testing.assert_close(restored(probe), reward(probe))
    with pytest.raises(ValueError):
        LatentReward(normalisation="z-score")  # type: ignore[arg-type]
