import numpy as np
import pytest

from goalladder.judges.base import Observation, Verdict
from goalladder.judges.pool import JudgePool
from goalladder.judges.simulated import SimulatedTeacher, TeacherConfig
from goalladder.method.feedback import FeedbackSession
from goalladder.method.goal_buffer import GoalBuffer


def frame(value: int = 0) -> np.ndarray:
    return np.full((4, 4, 3), value, dtype=np.uint8)


def seeded(n: int = 5, **kwargs) -> GoalBuffer:
    buffer = GoalBuffer(**kwargs)
    buffer.seed_with([frame(i) for i in range(n)], [i / 10 for i in range(n)], step=0)
    return buffer


def test_seeded_candidates_share_the_initial_rating_and_top_is_earliest():
    buffer = seeded(5, initial_rating=1200.0)
    assert len(buffer) == 5
    assert set(buffer.ratings().values()) == {1200.0}
    assert buffer.top.uid == 0
    assert [c.uid for c in buffer] == [0, 1, 2, 3, 4]


def test_empty_buffer_has_no_top():
    with pytest.raises(LookupError):
        _ = GoalBuffer().top


def test_new_candidate_enters_at_mean_rating():
    buffer = seeded(2)
    buffer.apply_ranking(0, 1, Verdict.FIRST)  # 1016 / 984
    buffer.apply_ranking(0, 1, Verdict.FIRST)
    ratings = list(buffer.ratings().values())
    newcomer = buffer.add(frame(9), 0.9, step=10)
    assert newcomer.rating == pytest.approx(np.mean(ratings))
    assert newcomer.step_found == 10
    assert newcomer.uid == 2


@pytest.mark.parametrize("verdict", [Verdict.FIRST, Verdict.NO_DECISION])
def test_discovery_discards_unless_the_newcomer_wins(verdict):
    buffer = seeded(3)
    assert buffer.discovery_outcome(frame(7), 0.7, 100, verdict) is None
    assert len(buffer) == 3


def test_discovery_admits_a_winner_at_mean_rating_without_making_it_top():
    buffer = seeded(3)
    buffer.apply_ranking(1, 2, Verdict.FIRST)
    admitted = buffer.discovery_outcome(frame(7), 0.7, 100, Verdict.SECOND)
    assert admitted is not None and len(buffer) == 4
    assert admitted.rating == pytest.approx(1000.0)
    assert buffer.top.uid == 1


def test_top_entry_rates_a_winner_as_the_top_so_one_ranking_game_decides():
    buffer = seeded(3, entry_rating="top")
    buffer.apply_ranking(1, 2, Verdict.FIRST)  # top 1016
    admitted = buffer.discovery_outcome(frame(7), 0.7, 100, Verdict.SECOND)
    assert admitted is not None
    assert admitted.rating == pytest.approx(1016.0)
    assert buffer.top.uid == 1  # a tie keeps the earlier goal on top
    buffer.apply_ranking(admitted.uid, 0, Verdict.FIRST)
    assert buffer.top is admitted
    restored = GoalBuffer()
    restored.load_state_dict(buffer.state_dict())
    assert restored.entry_rating == "top"
    with pytest.raises(ValueError, match="entry_rating"):
        GoalBuffer(entry_rating="best")  # type: ignore[arg-type]


def test_greedy_winner_replaces_top_at_once_and_no_ranking_happens():
    buffer = seeded(3, greedy=True)
    winner = buffer.discovery_outcome(frame(7), 0.7, 100, Verdict.SECOND)
    assert winner is not None
    assert buffer.top is winner
    assert winner.rating == pytest.approx(1000.0 + 32.0)
    assert buffer.discovery_outcome(frame(8), 0.8, 200, Verdict.SECOND) is buffer.top
    assert buffer.sample_pairs(5) == []
    with pytest.raises(RuntimeError):
        buffer.apply_ranking(0, 1, Verdict.FIRST)


def test_ranking_first_means_a_won():
    buffer = seeded(2)
    assert buffer.apply_ranking(1, 0, Verdict.FIRST)
    assert buffer.ratings() == {0: 984.0, 1: 1016.0}
    assert buffer.apply_ranking(1, 0, Verdict.SECOND)
    assert buffer.ratings()[0] > 984.0
    assert [c.games for c in buffer] == [2, 2]


def test_no_decision_is_no_update_by_default_and_a_draw_when_asked():
    buffer = seeded(2)
    buffer.apply_ranking(0, 1, Verdict.FIRST)
    before = buffer.ratings()
    assert not buffer.apply_ranking(0, 1, Verdict.NO_DECISION)
    assert buffer.ratings() == before

    drawn = seeded(2, no_decision_as_draw=True)
    drawn.apply_ranking(0, 1, Verdict.FIRST)
    assert drawn.apply_ranking(0, 1, Verdict.NO_DECISION)
    ratings = drawn.ratings()
    assert before[1] < ratings[1] < ratings[0] < before[0]


def test_ranking_a_pruned_candidate_is_ignored():
    buffer = seeded(3, capacity=2)
    buffer.apply_ranking(0, 1, Verdict.FIRST)
    buffer.apply_ranking(2, 1, Verdict.FIRST)
    (removed,) = buffer.prune()
    assert removed.uid == 1
    assert not buffer.apply_ranking(0, 1, Verdict.FIRST)
    with pytest.raises(ValueError):
        buffer.apply_ranking(0, 0, Verdict.FIRST)


def test_prune_keeps_the_best_capacity_candidates():
    buffer = seeded(8, capacity=3)
    rng = np.random.default_rng(0)
    for _ in range(40):
        a, b = rng.choice(8, size=2, replace=False)
        buffer.apply_ranking(int(a), int(b), Verdict.FIRST if a > b else Verdict.SECOND)
    ratings = buffer.ratings()
    top = buffer.top
    removed = buffer.prune(step=5000)
    assert len(buffer) == 3
    assert len(removed) == 5
    assert buffer.top is top
    kept = sorted(ratings.values(), reverse=True)[:3]
    assert sorted(c.rating for c in buffer) == sorted(kept)
    assert max(c.rating for c in removed) <= min(c.rating for c in buffer)
    assert [c.rating for c in removed] == sorted(c.rating for c in removed)
    assert buffer.prune() == []


def test_uniform_pairs_sweep_all_pairs_before_repeating_in_both_orders():
    buffer = seeded(10)
    pairs = buffer.sample_pairs(45)
    unordered = {frozenset((a.uid, b.uid)) for a, b in pairs}
    assert len(unordered) == 45
    assert all(a.uid != b.uid for a, b in pairs)
    firsts = sum(a.uid < b.uid for a, b in pairs)
    assert 5 < firsts < 40  # the shown order is random
    assert len(buffer.sample_pairs(100)) == 100
    assert seeded(1).sample_pairs(5) == []


def test_top_rivals_compare_the_top_with_newcomers_then_closest_ratings():
    buffer = seeded(6, pair_selection="top-rivals", explore_rate=0.0)
    for uid in range(1, 5):  # everyone but uid 5 has played; ratings spread apart
        for _ in range(uid):
            buffer.apply_ranking(0, uid, Verdict.FIRST)
    top = buffer.top
    pairs = buffer.sample_pairs(3)
    assert all(top in pair for pair in pairs)
    rivals = [a.uid if b is top else b.uid for a, b in pairs]
    by_closeness = sorted(range(1, 5), key=lambda u: abs(buffer.ratings()[u] - top.rating))
    assert rivals == [5, *by_closeness[:2]]


def test_top_rivals_explore_uniformly_at_the_explore_rate():
    buffer = seeded(10, pair_selection="top-rivals", explore_rate=0.3, seed=1)
    pairs = buffer.sample_pairs(4000)
    without_top = sum(buffer.top not in pair for pair in pairs) / len(pairs)
    # a uniform pair misses the top with probability 36/45
    assert without_top == pytest.approx(0.3 * 36 / 45, abs=0.03)


def test_frames_are_copied_and_checked():
    buffer = GoalBuffer()
    image = frame(3)
    candidate = buffer.add(image, 0.3, step=0)
    image[:] = 200
    assert candidate.frame.max() == 3
    with pytest.raises(ValueError):
        buffer.add(np.zeros((4, 4), np.uint8), 0.0, step=0)
    with pytest.raises(ValueError):
        buffer.add(np.zeros((4, 4, 3), np.float32), 0.0, step=0)


def test_history_records_entries_and_rating_changes():
    buffer = seeded(2)
    buffer.apply_ranking(0, 1, Verdict.FIRST, step=2000)
    assert buffer.history() == [(0, 0, 1000.0), (0, 1, 1000.0), (2000, 0, 1016.0), (2000, 1, 984.0)]


def test_state_dict_round_trip_through_npz_restores_rng(tmp_path):
    buffer = seeded(7, capacity=4, pair_selection="top-rivals", seed=3)
    for a, b in buffer.sample_pairs(10):
        buffer.apply_ranking(a.uid, b.uid, Verdict.FIRST if a.uid > b.uid else Verdict.SECOND)
    buffer.prune(step=5000)
    np.savez(tmp_path / "buffer.npz", **buffer.state_dict())
    with np.load(tmp_path / "buffer.npz", allow_pickle=False) as data:
        restored = GoalBuffer(capacity=99, seed=123)
        restored.load_state_dict(dict(data))

    def uids(pairs):
        return [(a.uid, b.uid) for a, b in pairs]

    assert restored.ratings() == buffer.ratings()
    assert restored.history() == buffer.history()
    assert restored.capacity == 4 and restored.pair_selection == "top-rivals"
    assert [c.games for c in restored] == [c.games for c in buffer]
    np.testing.assert_array_equal(restored.top.frame, buffer.top.frame)
    assert uids(restored.sample_pairs(8)) == uids(buffer.sample_pairs(8))
    assert restored.add(frame(1), 0.1, 6000).uid == buffer.add(frame(1), 0.1, 6000).uid


def test_empty_state_dict_round_trip():
    restored = GoalBuffer(seed=5)
    restored.load_state_dict(GoalBuffer(seed=5).state_dict())
    assert len(restored) == 0


def test_feedback_sessions_with_an_oracle_climb_to_the_best_state():
    pool = JudgePool(SimulatedTeacher(TeacherConfig(preset="oracle")), max_concurrency=0)
    buffer = seeded(3)
    session = FeedbackSession(buffer, pool, "reach the goal", ranking_pairs=5)
    rng = np.random.default_rng(0)
    for k in range(30):
        progress = rng.uniform(0, 1 + k, size=5)  # an agent that keeps improving
        observations = [Observation(frame(i), float(p)) for i, p in enumerate(progress)]
        asked = pool.stats["answers"]
        session.run(observations, step=k * 2000)
        assert pool.stats["answers"] - asked == 10  # 5 discovery + 5 ranking, all answered
        buffer.prune(step=k * 2000)
    for _ in range(10):  # let the ratings settle on the last newcomers
        session.run([], step=60000)
    assert buffer.top.progress == max(c.progress for c in buffer)
    assert buffer.top.progress > 25
