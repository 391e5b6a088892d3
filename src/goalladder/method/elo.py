"""ELO ratings of candidate goals (paper section 3.2.2, appendix A.3).

Scoring convention. The paper writes the observed result as S in {-1, 1, 0}, but its expected
score E = 1 / (1 + 10 ** ((e_j - e_i) / C)) lies in [0, 1], and the update e += T (S - E) is
only zero-sum and unbiased when S is on the same scale. With S = -1 for a loss, a loss between
equal ratings would cost 48 points while a win gains 16, and every rating would drift down.
We therefore use the standard chess scoring the paper cites: win 1, draw 0.5, loss 0.
"""

from __future__ import annotations

from goalladder.judges.base import Verdict

ELO_SCALE = 400.0  # C: a 400-point lead means 10:1 odds of winning
ELO_STEP = 32.0  # T: the largest change one game can make

WIN = 1.0
DRAW = 0.5
LOSS = 0.0

# Beyond this exponent 10 ** x overflows a float; the expected score is then 0 or 1 anyway.
_MAX_EXPONENT = 300.0


def expected_score(rating: float, opponent: float, scale: float = ELO_SCALE) -> float:
    """Probability-like score of ``rating`` against ``opponent``: E = 1 / (1 + 10^((o - r) / C))."""
    exponent = max(-_MAX_EXPONENT, min(_MAX_EXPONENT, (opponent - rating) / scale))
    return 1.0 / (1.0 + 10.0**exponent)


def elo_update(
    rating_a: float,
    rating_b: float,
    outcome_a: float,
    *,
    scale: float = ELO_SCALE,
    step: float = ELO_STEP,
) -> tuple[float, float]:
    """New ratings of A and B after one game; ``outcome_a`` is 1 (A won), 0.5 (draw) or 0.

    Zero-sum: whatever A gains, B loses.
    """
    if not 0.0 <= outcome_a <= 1.0:
        raise ValueError(f"outcome_a must be in [0, 1] (1 win, 0.5 draw, 0 loss), got {outcome_a}")
    delta = step * (outcome_a - expected_score(rating_a, rating_b, scale))
    return rating_a + delta, rating_b - delta


def outcome_of_first(verdict: Verdict, *, no_decision_as_draw: bool = False) -> float | None:
    """Score of the query's first observation, or None when the verdict carries no evidence.

    A judge's "no decision" is by default not a draw: an unsure VLM says nothing about the two
    states being equally good, and counting it as a draw would pull ratings together.
    """
    if verdict == Verdict.FIRST:
        return WIN
    if verdict == Verdict.SECOND:
        return LOSS
    return DRAW if no_decision_as_draw else None
