"""The GoalLadder reward source on real frames: relabelling, rewards, feedback rounds."""

import json

import numpy as np
import pytest
import torch
from scipy import stats

from goalladder.cli import train_config_from_argv
from goalladder.config import GoalLadderConfig
from goalladder.envs import make_env
from goalladder.judges.config import JudgeConfig
from goalladder.judges.factory import build_judge_pool
from goalladder.judges.simulated import TeacherConfig
from goalladder.method.diagnostics import RelabelDiagnostics, rank_correlation
from goalladder.method.goalladder import GoalLadderReward
from goalladder.method.latent_reward import latent_distances
from goalladder.method.vae import encode_mean
from goalladder.preflight import prepare
from goalladder.rl.replay import ReplayBuffer
from goalladder.runner import run_training

SIZE = 32


def cartpole_frames(n: int, seed: int = 0):
    env = make_env("cartpole", seed=seed, frame_size=SIZE)
    rng = np.random.default_rng(seed)
    obs, info = env.reset(seed=seed)
    rows = []
    for _ in range(n):
        action = rng.uniform(-1, 1, size=1).astype(np.float32)
        next_obs, reward, terminated, truncated, info = env.step(action)
        rows.append((obs, action, float(reward), next_obs, env.render(), info["progress"]))
        obs = next_obs
        if terminated or truncated:
            obs, info = env.reset()
    return rows


def make_source(teacher="oracle", **overrides):
    cfg = GoalLadderConfig(
        feedback_every=10,
        queries_per_feedback=4,
        target_update_every=30,
        vae_batch_size=8,
        vae_update_every=1,
        relabel_batch_size=16,
        **overrides,
    )
    pool = build_judge_pool(
        JudgeConfig(kind="simulated", teacher=TeacherConfig(preset=teacher)), run_dir=None, seed=0
    )
    return GoalLadderReward(
        cfg,
        frame_size=SIZE,
        instruction="is pole balanced upright",
        pool=pool,
        device=torch.device("cpu"),
        seed=0,
        observers=[RelabelDiagnostics()],
    )


def filled_replay(source, rows, capacity):
    replay = ReplayBuffer(capacity, 4, 1, frame_shape=(SIZE, SIZE, 3), latent_dim=16)
    for obs, action, reward, next_obs, frame, progress in rows:
        r, latent = source.reward_of_new(reward, frame)
        replay.add(obs, action, r, next_obs, False, frame=frame, latent=latent, progress=progress)
    return replay


@pytest.fixture(scope="module")
def rows():
    torch.manual_seed(0)
    return cartpole_frames(120)


def test_relabel_rewrites_every_reward_after_the_buffer_wraps(rows):
    source = make_source()
    replay = filled_replay(source, rows, capacity=50)  # 120 transitions: wrapped twice
    source.on_episode_end(replay, np.arange(50))
    for _ in range(20):  # give the VAE something to distinguish frames by
        source.vae.train_step(replay.frames[np.arange(0, 50, 2)])
    replay.reward[:] = -1.0  # a sentinel no relabelled reward can take
    source.update_target(step=30, replay=replay)
    assert (replay.reward[:, 0] >= 0).all() and (replay.reward[:, 0] <= 1).all()
    # every stored reward is the reward of its own frame under the new target
    latents = encode_mean(source.encoder, replay.frames[:50])
    distances = latent_distances(latents, source.features(source.target.frame[None])[0])
    expected = source.closeness(distances).numpy()
    np.testing.assert_allclose(replay.reward[:, 0], expected, rtol=1e-3, atol=1e-4)
    np.testing.assert_allclose(replay.latents, latents.numpy(), rtol=1e-4, atol=1e-5)
    # the frame nearest the target gets 1, the farthest 0
    assert replay.reward.max() == pytest.approx(1.0) and replay.reward.min() == pytest.approx(0.0)


def test_a_new_target_changes_the_rewards(rows):
    source = make_source(reward_gamma=1.0)  # gamma 20 would squash most rewards to ~0 in both
    replay = filled_replay(source, rows[:60], capacity=60)
    for _ in range(20):
        source.vae.train_step(replay.frames[np.arange(0, 60, 3)])
    source.goals.seed_with(
        [replay.frames[0], replay.frames[59]], [replay.progress[0], replay.progress[59]], step=0
    )
    source.update_target(step=30, replay=replay)
    first = replay.reward[:, 0].copy()
    other = next(c for c in source.goals if c.uid != source.target.uid)
    other.rating = source.target.rating + 100  # the other candidate is now the top goal
    source.update_target(step=60, replay=replay)
    assert source.target.uid == other.uid
    changed = np.abs(replay.reward[:, 0] - first) > 1e-6
    assert changed.mean() > 0.9


@pytest.mark.parametrize("normalisation", ["min-max", "rank"])
def test_a_new_transition_gets_the_relabel_reward_of_its_frame(rows, normalisation):
    source = make_source(reward_normalisation=normalisation, reward_gamma=2.0)
    replay = filled_replay(source, rows[:40], capacity=40)
    source.on_episode_end(replay, np.arange(40))
    source.update_target(step=30, replay=replay)
    _obs, _action, reward, _next_obs, frame, _progress = rows[5]
    new_reward, latent = source.reward_of_new(reward, frame)
    # Encoded alone or in a batch, a frame's distance differs in the last bits: under rank
    # normalisation that can move it past one neighbour, a 1/40 step of closeness.
    tolerance = 1e-3 if normalisation == "min-max" else 2.0 / 40 + 1e-3
    assert new_reward == pytest.approx(float(replay.reward[5, 0]), abs=tolerance)
    np.testing.assert_allclose(latent, replay.latents[5], atol=1e-5)


def test_rank_correlation_by_hand():
    a = torch.tensor([0.1, 0.5, 0.2, 0.9])
    assert rank_correlation(a, a * 10 + 3) == pytest.approx(1.0)
    assert rank_correlation(a, -a) == pytest.approx(-1.0)
    # ranks (0, 2, 1, 3) against (0, 1, 2, 3): 1 - 6 * 2 / (4 * 15) = 0.8
    assert rank_correlation(a, torch.arange(4.0)) == pytest.approx(0.8)
    assert np.isnan(rank_correlation(torch.zeros(4), a))


def test_rank_correlation_gives_ties_their_mean_rank():
    # Four states tied at the object's start: ranks 1.5 each against 0-3 of the reward,
    # corr((1.5, 1.5, 1.5, 1.5, 4), (0, 2, 1, 3, 4)) = 5 / sqrt(5 * 10).
    progress = torch.tensor([0.0, 0.0, 0.0, 0.0, 1.0])
    reward = torch.tensor([0.1, 0.3, 0.2, 0.4, 1.0])
    assert rank_correlation(reward, progress) == pytest.approx(0.5**0.5)
    # A big tied block, as on Metaworld: the same as scipy's Spearman, whatever the order.
    rng = np.random.default_rng(0)
    progress = np.where(rng.random(5000) < 0.7, -0.2, rng.uniform(-0.2, 0.0, 5000))
    reward = progress + 0.002 * rng.standard_normal(5000)  # the tied block spread by noise
    expected = stats.spearmanr(reward, progress).statistic
    got = rank_correlation(torch.from_numpy(reward), torch.from_numpy(progress))
    assert got == pytest.approx(expected, abs=1e-9) and got > 0.8


def test_a_frozen_encoder_stops_the_vae_and_keeps_the_frames_order(rows):
    source = make_source(encoder_frozen_after=30)  # target updates every 30 steps
    replay = filled_replay(source, rows[:60], capacity=60)
    source.on_episode_end(replay, np.arange(60))
    for step in range(1, 31):
        source.after_step(step, replay)  # trains the VAE, then refreshes the encoder at 30
    trained = source.vae.steps
    assert trained > 0
    frozen = {k: v.clone() for k, v in source.encoder.state_dict().items()}
    for step in range(31, 61):
        source.after_step(step, replay)  # the target update at 60 keeps the encoder
    assert source.vae.steps == trained
    for name, value in source.encoder.state_dict().items():
        assert torch.equal(value, frozen[name]), name
    metrics = source.metrics()
    assert metrics["reward/encoder_rank_corr"] > 0.99  # the stored latents are its own
    assert "goals/target_changed" in metrics and "reward/rank_corr_previous" in metrics


def test_a_refreshed_encoder_reports_how_it_reorders_the_frames(rows):
    torch.manual_seed(0)  # the VAE's initial weights (0.64-0.96 over seeds 0-5)
    source = make_source()
    replay = filled_replay(source, rows[:60], capacity=60)
    source.on_episode_end(replay, np.arange(60))
    source.update_target(step=30, replay=replay)
    for _ in range(30):
        source.vae.train_step(replay.frames[np.arange(0, 60, 2)])
    source.update_target(step=60, replay=replay)
    corr = source.metrics()["reward/encoder_rank_corr"]
    assert -1.0 <= corr < 0.99  # a VAE trained 30 steps orders the frames otherwise


def test_feedback_rounds_climb_with_an_oracle_teacher(rows):
    source = make_source()
    replay = filled_replay(source, rows, capacity=120)
    source.on_episode_end(replay, np.arange(0, 20))  # seeds the buffer from an early episode
    start_top = source.goals.top.progress
    for step in range(1, 121):
        if step % 20 == 0:
            source.on_episode_end(replay, np.arange(step - 20, step))
        source.after_step(step, replay)
    metrics = source.metrics()
    assert metrics["vlm/queries"] > 0 and metrics["goals/admitted"] >= 1
    assert metrics["goals/top_progress"] >= start_top
    assert source.target is not None and len(source.goals) <= source.cfg.buffer_capacity + 4


def train_cartpole_debug(run_dir, steps, *extra):
    """A debug-preset GoalLadder run on CartPole; returns its summary and last log line."""
    cfg = train_config_from_argv(
        [
            "--env",
            "cartpole",
            "--preset",
            "debug",
            "--no-progress-bar",
            "--steps",
            str(steps),
            "--run-dir",
            str(run_dir),
            *extra,
        ]
    )
    summary = run_training(cfg, prepare(cfg))
    last = json.loads((run_dir / "metrics.jsonl").read_text().splitlines()[-1])
    return summary, last


def train_with_and_without(tmp_path, flags, *variant, steps=300):
    """Two debug runs, alike but for the `variant` flags: each one's last log line, and the
    variant's run directory (its config.json and metrics.jsonl)."""
    _, plain = train_cartpole_debug(tmp_path / "plain", steps, *flags)
    _, changed = train_cartpole_debug(tmp_path / "variant", steps, *flags, *variant)
    return plain, changed, tmp_path / "variant"


def test_train_end_to_end_writes_the_method_metrics_and_pictures(tmp_path):
    summary, last = train_cartpole_debug(tmp_path, 400)
    assert summary["steps"] == 400
    for key in (
        "goals/top_progress",
        "goals/top_rating",
        "vlm/queries",
        "vlm/no_decision",
        "reward/mean",
        "reward/progress_corr",
        "eval/success",
        "time/steps_per_s",
    ):
        assert key in last, key
    assert (tmp_path / "goals" / "ratings.png").stat().st_size > 1000
    assert (tmp_path / "goals" / "targets.png").stat().st_size > 1000
    assert any((tmp_path / "goals").glob("buffer_*.png"))


def test_greedy_and_capacity_ablations_run(tmp_path):
    for extra in (
        ["--method", "greedy"],
        ["--goalladder.buffer-capacity", "1"],
        ["--goalladder.pair-selection", "top-rivals"],
        ["--reward.terminal-rule", "absorbing"],
    ):
        summary, _ = train_cartpole_debug(tmp_path / extra[-1], 250, *extra)
        assert summary["steps"] == 250


def test_the_buffer_takes_its_ranking_options_from_the_config():
    source = make_source(pair_selection="top-rivals", entry_rating="top")
    assert source.goals.pair_selection == "top-rivals"
    assert source.goals.entry_rating == "top"
    assert make_source().goals.entry_rating == "mean"  # the paper's


def test_a_spent_budget_stops_queries_and_training_goes_on(tmp_path, capsys):
    summary, last = train_cartpole_debug(tmp_path, 400, "--judge.max-queries", "5")
    assert summary["steps"] == 400
    assert last["vlm/queries"] == 5 and last["vlm/budget_exhausted"] == 1
    assert last["vlm/budget_skipped"] > 0
    assert "budget is spent" in capsys.readouterr().err


@pytest.mark.parametrize("encoder", ["vae", "pixels"])
def test_a_consensus_target_relabels_every_frame_with_its_own_distance(rows, encoder):
    source = make_source(reward_encoder=encoder, target_goals=3, reward_gamma=1.0)
    replay = filled_replay(source, rows[:60], capacity=60)
    if encoder == "pixels":
        assert source.vae is None and replay.latents is not None  # the helper's replay
    source.goals.seed_with(
        [replay.frames[i] for i in (0, 20, 40, 59)],
        [replay.progress[i] for i in (0, 20, 40, 59)],
        step=0,
    )
    source.update_target(step=30, replay=replay)
    assert source.metric.weights is not None and source.metric.center is not None
    # the centre is the mean of the target and the next two goals by rating
    ranked = [source.target] + [c for c in source.goals.ranked() if c is not source.target]
    goal_features = source.features(np.stack([c.frame for c in ranked[:3]]))
    torch.testing.assert_close(source.metric.center, goal_features.mean(dim=0))
    expected = source.closeness(source.metric.distances(source.features(replay.frames[:60])))
    np.testing.assert_allclose(replay.reward[:, 0], expected.numpy(), rtol=1e-4, atol=1e-5)
    new_reward, latent = source.reward_of_new(0.0, replay.frames[7])
    assert new_reward == pytest.approx(float(replay.reward[7, 0]), abs=1e-4)
    assert (latent is None) == (encoder == "pixels")


def test_an_extrapolated_target_is_pushed_past_the_top_goal_away_from_the_rung_below(rows):
    source = make_source(reward_encoder="pixels", target_extrapolation=1.0, reward_gamma=1.0)
    replay = filled_replay(source, rows[:60], capacity=60)
    source.goals.seed_with(
        [replay.frames[0], replay.frames[59]], [replay.progress[0], replay.progress[59]], step=0
    )
    source.update_target(step=30, replay=replay)
    first = source.target
    # no rung below the first target yet: the centre is the top goal itself
    torch.testing.assert_close(source.metric.center, source.features(first.frame[None])[0])
    other = next(c for c in source.goals if c.uid != first.uid)
    other.rating = first.rating + 100
    source.update_target(step=60, replay=replay)
    np.testing.assert_array_equal(source.rung_below, first.frame)
    top, below = source.features(np.stack([other.frame, first.frame]))
    torch.testing.assert_close(source.metric.center, 2 * top - below)
    expected = source.closeness(source.metric.distances(source.features(replay.frames[:60])))
    np.testing.assert_allclose(replay.reward[:, 0], expected.numpy(), rtol=1e-4, atol=1e-5)
    # the same top goal at the next update keeps its rung below; a checkpoint keeps it too
    source.update_target(step=90, replay=replay)
    np.testing.assert_array_equal(source.rung_below, first.frame)
    resumed = make_source(reward_encoder="pixels", target_extrapolation=1.0, reward_gamma=1.0)
    resumed.load_state_dict(source.state_dict())
    np.testing.assert_array_equal(resumed.rung_below, first.frame)


def test_the_rung_beaten_in_discovery_stays_when_the_top_goals_alternate(rows, tmp_path):
    """--goalladder.target-rung beaten: each admitted goal is pushed away from the top goal it
    beat in discovery, whichever target it replaced; a checkpoint keeps the rungs."""
    from goalladder.judges.base import Observation

    def make():
        return make_source(reward_encoder="pixels", target_extrapolation=1.0, target_rung="beaten")

    source = make()
    replay = filled_replay(source, rows[:60], capacity=60)
    low, mid, high = np.argsort(replay.progress[:60])[[0, 30, 59]]

    def seen(i):
        return Observation(frame=replay.frames[i], progress=float(replay.progress[i]))

    source.goals.seed_with([replay.frames[low]], [replay.progress[low]], step=0)
    (seeded,) = list(source.goals)

    def make_top(candidate):
        candidate.rating = max(g.rating for g in source.goals) + 100

    source.feedback.run([seen(mid)], step=10)  # the oracle admits it over the seeded goal
    b = next(c for c in source.goals if c.uid != seeded.uid)
    make_top(b)
    source.feedback.run([seen(high)], step=20)  # and this one over b
    c = next(c for c in source.goals if c.uid not in (seeded.uid, b.uid))
    beaten = source.feedback.beaten
    np.testing.assert_array_equal(beaten[b.uid], seeded.frame)
    np.testing.assert_array_equal(beaten[c.uid], b.frame)
    assert seeded.uid not in beaten  # a seeded goal climbed over nothing: no push

    make_top(seeded)
    source.update_target(step=30, replay=replay)
    assert source.rung_below is None
    torch.testing.assert_close(source.metric.center, source.features(seeded.frame[None])[0])
    make_top(c)
    source.update_target(step=60, replay=replay)
    make_top(b)  # b takes the top back from c: pushed away from what it beat, not from c
    source.update_target(step=90, replay=replay)
    np.testing.assert_array_equal(source.rung_below, seeded.frame)
    top_features, below = source.features(np.stack([b.frame, seeded.frame]))
    torch.testing.assert_close(source.metric.center, 2 * top_features - below)
    from goalladder.runs import load_checkpoint, save_checkpoint

    save_checkpoint(tmp_path, {"step": 90, "reward_source": source.state_dict()})
    resumed = make()
    resumed.load_state_dict(load_checkpoint(tmp_path)["reward_source"])
    assert resumed.feedback.beaten.keys() == beaten.keys()
    np.testing.assert_array_equal(resumed.rung_below, seeded.frame)
    # a candidate the buffer no longer holds leaves the rungs at the next session
    c.rating, source.goals.capacity = -1e9, 2
    source.goals.prune(step=100)
    source.feedback.run([], step=100)
    assert c.uid not in source.feedback.beaten


def test_pixels_with_a_consensus_train_and_resume(tmp_path):
    flags = ("--goalladder.reward-encoder", "pixels", "--goalladder.target-goals", "3")
    summary, last = train_cartpole_debug(tmp_path, 300, *flags)
    assert summary["steps"] == 300 and "reward/mean" in last and "vae/loss" not in last
    summary, _ = train_cartpole_debug(tmp_path, 500, *flags)  # resumes from the checkpoint
    assert summary["steps"] == 500


def test_the_exploration_bonus_raises_the_rewards_sac_trains_on(tmp_path):
    flags = ("--pretrain-steps", "50", "--goalladder.reward-encoder", "pixels")
    plain, bonus, _ = train_with_and_without(tmp_path, flags, "--exploration-bonus", "5")
    # the critic learns the bonus as value: its Q estimates grow with the added reward
    assert bonus["train/q"] > plain["train/q"] + 1.0


def test_the_exploration_bonus_falls_to_zero_by_its_last_step(tmp_path):
    flags = ("--pretrain-steps", "50", "--goalladder.reward-encoder", "pixels",
             "--exploration-bonus", "5", "--log-every", "100")  # fmt: skip
    constant, decayed, run_dir = train_with_and_without(
        tmp_path, flags, "--exploration-bonus-until", "250"
    )
    assert constant["train/exploration_bonus"] > 0
    assert "train/exploration_bonus" not in decayed  # past step 250: the learned reward alone
    lines = [json.loads(x) for x in (run_dir / "metrics.jsonl").read_text().splitlines()]
    paid = [line["train/exploration_bonus"] for line in lines if "train/exploration_bonus" in line]
    assert paid and all(b > 0 for b in paid)


def test_a_bonus_in_the_rewards_unit_pays_its_weight_beside_the_learned_reward(tmp_path):
    flags = ("--pretrain-steps", "50", "--goalladder.reward-encoder", "pixels",
             "--goalladder.reward-normalisation", "rank", "--exploration-bonus", "0.5")  # fmt: skip
    novelty, reward, run_dir = train_with_and_without(
        tmp_path, flags, "--exploration-bonus-scale", "reward"
    )
    config = json.loads((run_dir / "config.json").read_text())
    assert config["exploration_bonus_scale"] == "reward"
    # rank rewards average ~0.05 over the replay; half of that on the sampled batches
    assert 0.25 < reward["train/exploration_bonus"] / (0.5 * reward["reward/mean"]) < 4
    assert reward["train/exploration_bonus"] != novelty["train/exploration_bonus"]


def test_per_dimension_entropy_changes_what_the_pretraining_rewards(tmp_path):
    flags = ("--pretrain-steps", "200", "--goalladder.reward-encoder", "pixels")
    raw, scaled, run_dir = train_with_and_without(
        tmp_path, flags, "--entropy-scale", "per-dimension"
    )
    config = json.loads((run_dir / "config.json").read_text())
    assert config["entropy_scale"] == "per-dimension"
    # the same seed and steps; only the intrinsic reward differs, so the critic does too
    assert np.isfinite(scaled["train/q"]) and scaled["train/q"] != raw["train/q"]


def test_a_run_with_the_exploration_bonus_resumes_where_it_would_have_been(tmp_path, monkeypatch):
    """The bonus's draw of stored states (renewed every so many steps) survives a graceful
    stop in the middle of its period: the resumed run ends where the uninterrupted one ends."""
    import goalladder.trainer
    from goalladder.faults import Plan, install
    from goalladder.monitor import MetricsLogger
    from goalladder.runs import last_checkpoint_step

    monkeypatch.setattr(goalladder.trainer, "ENTROPY_REFERENCE_SIZE", 100)
    monkeypatch.setattr(goalladder.trainer, "ENTROPY_REFERENCE_EVERY", 250)
    flags = ("--pretrain-steps", "50", "--goalladder.reward-encoder", "pixels",
             "--exploration-bonus", "1")  # fmt: skip
    _, whole = train_cartpole_debug(tmp_path / "whole", 700, *flags)
    with pytest.MonkeyPatch.context() as planted:  # the fault, for the first run only
        planted.setattr(MetricsLogger, "log", MetricsLogger.log)
        install(Plan.parse("term:log:3"))  # SIGTERM after step 300's line: stop at episode end
        train_cartpole_debug(tmp_path / "split", 700, *flags)
    stopped_at = last_checkpoint_step(tmp_path / "split")
    assert stopped_at is not None and 300 <= stopped_at < 700 and stopped_at % 250 != 0
    _, resumed = train_cartpole_debug(tmp_path / "split", 700, *flags)

    def learned(line: dict) -> dict:  # timings left out
        return {
            k: v for k, v in line.items() if "time" not in k and not k.endswith(("_s", "per_s"))
        }

    assert learned(resumed) == learned(whole)
