import copy
import math

import numpy as np
import pytest
import torch

from goalladder.rl.pretrain import RunningStd, knn_distance, scaled_bonus, state_entropy_reward
from goalladder.rl.replay import ReplayBuffer, whole_episodes
from goalladder.rl.sac import SAC, Batch, EnsembleLinear
from goalladder.rl.sac_config import SACConfig

OBS, ACT, B = 5, 2, 32


def small_cfg(**kw):
    return SACConfig(hidden_dim=32, hidden_depth=2, batch_size=B, **kw)


def random_batch(generator=None):
    g = torch.Generator().manual_seed(0) if generator is None else generator
    return Batch(
        obs=torch.randn(B, OBS, generator=g),
        action=torch.rand(B, ACT, generator=g) * 2 - 1,
        reward=torch.randn(B, 1, generator=g),
        next_obs=torch.randn(B, OBS, generator=g),
        not_done=(torch.rand(B, 1, generator=g) > 0.1).float(),
    )


def test_shapes_and_bounds():
    agent = SAC(OBS, ACT, small_cfg())
    obs = torch.randn(7, OBS)
    mu, log_std = agent.actor(obs)
    assert mu.shape == (7, ACT) and log_std.shape == (7, ACT)
    assert (log_std >= -5).all() and (log_std <= 2).all()
    action, log_prob = agent.actor.sample(obs)
    assert action.shape == (7, ACT) and log_prob.shape == (7, 1)
    assert action.abs().max() <= 1
    assert agent.critic(obs, action).shape == (2, 7, 1)
    assert math.isclose(float(agent.alpha.detach()), 0.1, rel_tol=1e-6)
    assert agent.target_entropy == -ACT


def test_tanh_log_prob_matches_change_of_variables():
    agent = SAC(1, 1, small_cfg())
    torch.manual_seed(0)
    obs = torch.zeros(20000, 1)
    action, log_prob = agent.actor.sample(obs)
    mu, log_std = agent.actor(obs[:1])
    normal = torch.distributions.Normal(mu, log_std.exp())
    u = torch.atanh(action.clamp(-0.999999, 0.999999))
    expected = normal.log_prob(u) - torch.log(1 - action.pow(2) + 1e-12)
    assert torch.allclose(log_prob, expected, atol=1e-2)


def test_ensemble_linear_equals_two_linears():
    layer = EnsembleLinear(2, 3, 4)
    x = torch.randn(5, 3)
    out = layer(x)
    for m in range(2):
        assert torch.allclose(out[m], x @ layer.weight[m] + layer.bias[m])


def test_update_changes_parameters_and_target_follows_slowly():
    agent = SAC(OBS, ACT, small_cfg())
    before = [p.detach().clone() for p in agent.critic.parameters()]
    target_before = [p.detach().clone() for p in agent.critic_target.parameters()]
    metrics = agent.update(random_batch())
    assert set(metrics) >= {"train/critic_loss", "train/actor_loss", "train/alpha"}
    assert all(
        not torch.equal(a, b) for a, b in zip(before, agent.critic.parameters(), strict=False)
    )
    # update 0 refreshes the target: it moves by tau of the gap, not to the online weights
    for t0, t1, online in zip(
        target_before, agent.critic_target.parameters(), agent.critic.parameters(), strict=False
    ):
        expected = t0 + 0.005 * (online.detach() - t0)
        assert torch.allclose(t1, expected, atol=1e-6)


def test_absorbing_terminal_target():
    agent = SAC(OBS, ACT, small_cfg())
    agent.absorbing_terminals = True
    batch = random_batch()
    batch.not_done[:] = 0
    with torch.no_grad():
        q = agent.critic(batch.obs, batch.action)
    loss = agent._update_critic(batch)["train/critic_loss"]
    expected = ((q - (batch.reward / 0.01).unsqueeze(0)) ** 2).mean(dim=(1, 2)).sum()
    assert torch.allclose(loss, expected, rtol=1e-4)


def test_save_load_round_trip_gives_identical_updates():
    torch.manual_seed(1)
    a = SAC(OBS, ACT, small_cfg())
    a.update(random_batch())
    b = SAC(OBS, ACT, small_cfg())
    # a deep copy, as a checkpoint file gives: optimiser state must not be shared
    b.load_state_dict(copy.deepcopy(a.state_dict()))
    torch.manual_seed(5)
    ma = a.update(random_batch())
    torch.manual_seed(5)
    mb = b.update(random_batch())
    for key in ma:
        assert torch.equal(ma[key], mb[key]), key


def test_replay_wraps_and_samples_stored_rows():
    replay = ReplayBuffer(10, OBS, ACT)
    for i in range(25):
        replay.add(np.full(OBS, i), np.zeros(ACT), float(i), np.full(OBS, i + 1), i == 24)
    assert len(replay) == 10 and replay.total_added == 25
    assert sorted(replay.obs[:, 0].tolist()) == list(range(15, 25))
    assert replay.stored_indices()[0] == 5  # the oldest row
    batch = replay.sample(64, generator=torch.Generator().manual_seed(0))
    assert torch.all(batch.reward[:, 0] == batch.obs[:, 0])
    assert torch.all(batch.next_obs[:, 0] == batch.obs[:, 0] + 1)
    replay.set_rewards(np.full(10, 7.0, dtype=np.float32))
    assert torch.all(replay.sample(16).reward == 7.0)


def test_replay_state_round_trip_with_memmapped_frames(tmp_path):
    replay = ReplayBuffer(
        8, OBS, ACT, frame_shape=(4, 4, 3), frame_path=tmp_path / "f.u8", latent_dim=3
    )
    for i in range(5):
        replay.add(
            np.full(OBS, i),
            np.zeros(ACT),
            0.0,
            np.zeros(OBS),
            False,
            frame=np.full((4, 4, 3), i, dtype=np.uint8),
            latent=np.full(3, i),
        )
    state = replay.state_dict()
    assert state["frames"]["frames"] is None  # the memmap is its own file
    again = ReplayBuffer(
        8, OBS, ACT, frame_shape=(4, 4, 3), frame_path=tmp_path / "f.u8", latent_dim=3
    )
    again.load_state_dict(state)
    assert again.total_added == 5
    assert np.array_equal(again.frames[:5], replay.frames[:5])
    assert np.array_equal(again.latents[:5], replay.latents[:5])
    assert replay.bytes_per_transition() < 200  # frames are not in RAM


def test_resumed_replay_with_a_larger_ring_keeps_its_frames_and_a_wrapped_one_refuses(
    tmp_path,
):
    def filled(capacity: int, count: int) -> ReplayBuffer:
        replay = ReplayBuffer(capacity, OBS, ACT, frame_shape=(4, 4, 3), frame_path=path)
        for i in range(count):
            frame = np.full((4, 4, 3), i + 1, dtype=np.uint8)
            replay.add(np.full(OBS, i), np.zeros(ACT), 0.0, np.zeros(OBS), False, frame=frame)
        return replay

    path = tmp_path / "frames.u8"
    state = filled(8, 6).state_dict()
    # A run resumed with more steps: the ring grows, the stored frames stay where they were.
    larger = ReplayBuffer(16, OBS, ACT, frame_shape=(4, 4, 3), frame_path=path)
    larger.load_state_dict(state)
    assert path.stat().st_size == 16 * 48
    assert [int(larger.frames[i].max()) for i in range(6)] == [1, 2, 3, 4, 5, 6]
    assert np.array_equal(larger.obs[:6, 0], np.arange(6))

    wrapped = filled(16, 20).state_dict()  # 20 added to a ring of 16: the order is the ring's
    with pytest.raises(ValueError, match="--replay-capacity 16"):
        ReplayBuffer(32, OBS, ACT, frame_shape=(4, 4, 3), frame_path=path).load_state_dict(wrapped)


def test_whole_episodes_of_a_saved_replay_leave_out_the_running_one():
    replay = ReplayBuffer(8, OBS, ACT)
    for episode in (0, 0, 0, 1, 1, 2):
        replay.add(np.zeros(OBS), np.zeros(ACT), 0.0, np.zeros(OBS), False, episode=episode)
    episodes = whole_episodes(replay.state_dict())
    assert [e.tolist() for e in episodes] == [[0, 1, 2], [3, 4]]
    for episode in (2, 2, 3):  # 9 added to a ring of 8: the first episode is gone
        replay.add(np.zeros(OBS), np.zeros(ACT), 0.0, np.zeros(OBS), False, episode=episode)
    with pytest.raises(ValueError, match="wrapped"):
        whole_episodes(replay.state_dict())


def test_knn_distance_matches_bruteforce():
    g = torch.Generator().manual_seed(0)
    points, reference = torch.randn(6, 3, generator=g), torch.randn(50, 3, generator=g)
    got = knn_distance(points, reference, k=5, chunk=7)
    brute = torch.cdist(points, reference).sort(dim=1).values[:, 5]
    assert torch.allclose(got, brute)


def test_per_dimension_entropy_finds_the_object_moved_where_raw_finds_the_hand():
    """Stored states: a hand that sweeps 40 cm and an object moved 2 mm in 5 of 500 states.
    Raw distances call a hand 5 cm past its range more novel than the object moved 1 cm;
    per dimension, moving the object is the novelty."""
    g = torch.Generator().manual_seed(0)
    hand = torch.rand(500, generator=g) * 0.4 - 0.2
    thing = torch.randn(500, generator=g) * 1e-6
    thing[:5] += 0.002
    stored = torch.stack([hand, thing], dim=1)
    object_moved = torch.tensor([[0.0, 0.01]])
    hand_beyond = torch.tensor([[0.25, 0.0]])
    candidates = torch.cat([object_moved, hand_beyond])

    def novelty(per_dimension: bool) -> torch.Tensor:
        return state_entropy_reward(candidates, stored, 5, RunningStd(), per_dimension)[:, 0]

    raw, scaled = novelty(False), novelty(True)
    assert raw[1] > 2 * raw[0]
    assert scaled[0] > 5 * scaled[1]


def test_a_bonus_in_the_rewards_unit_averages_its_weight_times_the_reward():
    """Novelty of two very different sizes (as on window-open and drawer-open) pays the same
    share of the reward in the `reward` unit, and keeps the novelty's order within a batch."""
    g = torch.Generator().manual_seed(0)
    reward = torch.rand(64, 1, generator=g) * 0.1
    for size in (5.0, 0.05):
        novelty = torch.rand(64, 1, generator=g) * size
        bonus = scaled_bonus(novelty, reward, 0.25, "reward")
        assert torch.isclose(bonus.mean(), 0.25 * reward.mean())
        assert torch.equal(bonus.argsort(dim=0), novelty.argsort(dim=0))
        assert torch.allclose(scaled_bonus(novelty, reward, 0.25, "novelty"), 0.25 * novelty)
    # the reward's magnitude sets the unit, so a negative reward still pays a positive bonus
    assert scaled_bonus(novelty, -reward, 0.25, "reward").min() >= 0


@pytest.mark.parametrize("bad", [0])
def test_config_presets_exist(bad):
    from goalladder.config import preset_config

    for env in ("cartpole", "drawer-open"):
        for preset in ("debug", "cpu", "paper"):
            cfg = preset_config(env, "goalladder", preset)
            assert cfg.steps > bad
    paper = preset_config("drawer-open", "oracle", "paper")
    assert (paper.sac.hidden_dim, paper.sac.hidden_depth, paper.sac.batch_size) == (256, 3, 512)
    assert paper.goalladder.feedback_every == 500 and paper.env.frame_size == 256
    gym = preset_config("cartpole", "oracle", "paper")
    assert (gym.sac.hidden_dim, gym.sac.hidden_depth, gym.sac.batch_size) == (1024, 2, 1024)
    assert gym.sac.actor_lr == 5e-4 and gym.goalladder.feedback_every == 2000
    # PEBBLE's state-entropy pre-training on Metaworld in the cpu preset as in the paper's.
    assert preset_config("drawer-close", "goalladder", "cpu").pretrain_steps == 9000
    assert preset_config("cartpole", "goalladder", "cpu").pretrain_steps == 0
    # The cpu preset's reward on Metaworld is beyond the paper; the paper preset keeps the
    # paper's (the VAE latent, equal weights, min-max), and so do the classic tasks.
    cpu = preset_config("drawer-close", "goalladder", "cpu").goalladder
    assert (cpu.reward_encoder, cpu.pixel_cells) == ("pixels", 16)
    assert cpu.metric_from_answers and cpu.reward_normalisation == "rank"
    for kept in (
        preset_config("drawer-close", "goalladder", "paper").goalladder,
        preset_config("cartpole", "goalladder", "cpu").goalladder,
    ):
        assert (kept.reward_encoder, kept.pixel_cells) == ("vae", None)
        assert not kept.metric_from_answers and kept.reward_normalisation == "min-max"
