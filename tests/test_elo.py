import math

import numpy as np
import pytest

from goalladder.judges.base import Verdict
from goalladder.method.elo import (
    DRAW,
    ELO_SCALE,
    ELO_STEP,
    LOSS,
    WIN,
    elo_update,
    expected_score,
    outcome_of_first,
)


def test_paper_constants():
    assert ELO_SCALE == 400.0
    assert ELO_STEP == 32.0


def test_expected_score_by_hand():
    assert expected_score(1000, 1000) == 0.5
    # 1 / (1 + 10 ** (-200 / 400)) = 1 / (1 + 0.316228) = 0.759747
    assert expected_score(1200, 1000) == pytest.approx(0.759747, abs=1e-6)
    assert expected_score(1000, 1200) == pytest.approx(0.240253, abs=1e-6)
    # a 400-point lead is 10:1 odds
    assert expected_score(1400, 1000) == pytest.approx(10 / 11)


def test_expected_score_scale_controls_sensitivity():
    assert expected_score(1200, 1000, scale=200) == pytest.approx(1 / 1.1)


def test_expected_score_saturates_without_overflow():
    assert expected_score(1e9, 0) == 1.0
    assert expected_score(0, 1e9) < 1e-200


def test_equal_ratings_win_moves_sixteen_points():
    assert elo_update(1000, 1000, WIN) == (1016.0, 984.0)
    assert elo_update(1000, 1000, LOSS) == (984.0, 1016.0)
    assert elo_update(1000, 1000, DRAW) == (1000.0, 1000.0)


def test_upset_moves_more_than_expected_win():
    # favourite 1200 beats 1000: gains 32 * (1 - 0.759747) = 7.688
    fav, under = elo_update(1200, 1000, WIN)
    assert fav == pytest.approx(1207.688, abs=1e-3)
    assert under == pytest.approx(992.312, abs=1e-3)
    # underdog wins: gains 32 * 0.759747 = 24.312
    under, fav = elo_update(1000, 1200, WIN)
    assert under == pytest.approx(1024.312, abs=1e-3)
    assert fav == pytest.approx(1175.688, abs=1e-3)


def test_draw_pulls_unequal_ratings_together():
    high, low = elo_update(1200, 1000, DRAW)
    assert 1000 < low < high < 1200
    assert high == pytest.approx(1200 - 32 * 0.259747, abs=1e-3)


def test_update_is_zero_sum():
    rng = np.random.default_rng(0)
    for _ in range(200):
        a, b = rng.uniform(500, 1500, size=2)
        outcome = float(rng.choice([WIN, DRAW, LOSS]))
        new_a, new_b = elo_update(a, b, outcome, step=float(rng.uniform(1, 64)))
        assert math.isclose(new_a + new_b, a + b, rel_tol=0, abs_tol=1e-9)


@pytest.mark.parametrize("outcome", [-1.0, 1.5])
def test_outcome_outside_unit_interval_is_rejected(outcome):
    with pytest.raises(ValueError, match="outcome_a"):
        elo_update(1000, 1000, outcome)


def test_verdict_to_outcome():
    assert outcome_of_first(Verdict.FIRST) == WIN
    assert outcome_of_first(Verdict.SECOND) == LOSS
    assert outcome_of_first(Verdict.NO_DECISION) is None
    assert outcome_of_first(Verdict.NO_DECISION, no_decision_as_draw=True) == DRAW
