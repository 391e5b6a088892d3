"""Measure a judge's noise on pairs of frames whose progress order is known.

``goalladder calibrate --env ENV --judge.kind K`` rolls the scripted expert, random actions and
a half-random expert in the environment, samples pairs of their frames, asks the judge about
each pair in both orders and reports accuracy, position bias, no-decision rate, latency, tokens
and cost per query, and the simulated teacher's settings that reproduce what it saw.

The teacher's model of an answer (see :mod:`goalladder.judges.simulated`): unsure with
probability q (then the favoured position with probability |b|, else no decision), else right,
flipped with probability m. On pairs with a clear progress gap asked in both orders, that gives
no-decision rate ND = q (1 - |b|), position bias B = P(FIRST) - P(SECOND) = q b and
P(right) = (1 - q)(1 - m) + q |b| / 2, so q = ND + |B|, b = B / q and
m = 1 - (P(right) - |B| / 2) / (1 - q).
"""

from __future__ import annotations

import json
import math
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from goalladder.envs.registry import Progress
from goalladder.judges.base import Answer, Observation, Query, Verdict
from goalladder.judges.pool import JudgePool
from goalladder.judges.wrappers import provider_queries

# Pairs closer than this fraction of the frames' progress range are left out of accuracy.
DEFAULT_MIN_GAP_FRACTION = 0.05


@dataclass(frozen=True)
class PairAnswer:
    """One answer to one ordered pair."""

    first_progress: float
    second_progress: float
    answer: Answer


@dataclass
class CalibrationReport:
    env: str
    judge: str
    instruction: str
    pairs: int
    answers: int
    """Answers with a model reply (transport errors excluded)."""
    clear_answers: int
    """Answers on pairs whose progress gap is at least ``min_progress_gap``."""
    min_progress_gap: float
    accuracy: float
    """Right answers among FIRST/SECOND answers on clear pairs."""
    accuracy_better_first: float
    accuracy_better_second: float
    no_decision_rate: float
    """Over all answers."""
    position_bias: float
    """P(FIRST) - P(SECOND) over all answers (> 0: leans to Image 1)."""
    position_bias_better_first: float
    position_bias_better_second: float
    order_agreement: float
    """Pairs whose two orders gave the same (swapped-back) verdict."""
    errors: int
    """Answers with an error (unparseable, refusal, blocked, transport)."""
    transport_errors: int
    cached: int
    latency_s_mean: float
    latency_s_p95: float
    input_tokens_per_query: float
    output_tokens_per_query: float
    cost_usd_per_query: float
    cost_usd_total: float
    teacher: dict[str, float] = field(default_factory=dict)
    """TeacherConfig values that reproduce the measured noise."""

    def to_json(self) -> dict[str, object]:
        """The report as JSON-ready values (an undefined rate, NaN, becomes None)."""
        return {key: _finite_or_none(value) for key, value in asdict(self).items()}

    def teacher_flags(self) -> str:
        """The command-line flags that set the simulated teacher to this noise."""
        return " ".join(
            f"--judge.teacher.{name.replace('_', '-')} {value:.3f}"
            for name, value in self.teacher.items()
        )

    def table(self) -> str:
        rows = [
            ("judge", self.judge),
            ("environment", self.env),
            ("pairs (both orders)", f"{self.pairs} ({self.answers} answers)"),
            ("accuracy (clear pairs)", _pct(self.accuracy)),
            ("  better image first", _pct(self.accuracy_better_first)),
            ("  better image second", _pct(self.accuracy_better_second)),
            ("no-decision rate", _pct(self.no_decision_rate)),
            ("position bias P(1)-P(2)", f"{self.position_bias:+.3f}"),
            (
                "  better first / second",
                f"{self.position_bias_better_first:+.3f} / {self.position_bias_better_second:+.3f}",
            ),
            ("order agreement", _pct(self.order_agreement)),
            ("errors (transport)", f"{self.errors} ({self.transport_errors})"),
            ("cached answers", str(self.cached)),
            ("latency mean / p95", f"{self.latency_s_mean:.2f} s / {self.latency_s_p95:.2f} s"),
            (
                "tokens per query in / out",
                f"{self.input_tokens_per_query:.0f} / {self.output_tokens_per_query:.0f}",
            ),
            (
                "cost per query / total",
                f"${self.cost_usd_per_query:.5f} / ${self.cost_usd_total:.4f}",
            ),
            ("matching teacher", self.teacher_flags()),
        ]
        width = max(len(name) for name, _ in rows)
        return "\n".join(f"{name:<{width}}  {value}" for name, value in rows)


def _finite_or_none(value: object) -> object:
    return None if isinstance(value, float) and math.isnan(value) else value


def _pct(value: float) -> str:
    return "n/a" if math.isnan(value) else f"{100 * value:.1f}%"


def collect_observations(
    env_name: str,
    *,
    seed: int,
    frame_size: int,
    progress: Progress = "distance",
    per_episode: int = 20,
    max_steps: int = 200,
) -> list[Observation]:
    """Frames with their progress from expert, random and half-random episodes."""
    from goalladder.envs import expert_policy, make_env

    env = make_env(env_name, seed=seed, frame_size=frame_size, progress=progress)
    expert = expert_policy(env)
    rng = np.random.default_rng(seed)

    def random_action(_: np.ndarray) -> np.ndarray:
        return np.asarray(env.action_space.sample(), dtype=np.float32)

    def half_random(obs: np.ndarray) -> np.ndarray:
        return random_action(obs) if rng.random() < 0.5 else expert(obs)

    policies: list[Callable[[np.ndarray], np.ndarray]] = [expert, random_action, half_random]
    observations: list[Observation] = []
    steps = min(env.get_wrapper_attr("task").max_episode_steps, max_steps)
    stride = max(1, steps // per_episode)
    try:
        for episode, policy in enumerate(policies * 2):
            obs, info = env.reset(seed=seed + episode)
            for step in range(steps):
                if step % stride == 0:
                    frame = np.array(env.render(), dtype=np.uint8)
                    observations.append(Observation(frame, float(info["progress"])))
                obs, _, terminated, truncated, info = env.step(policy(obs))
                if terminated or truncated:
                    break
    finally:
        env.close()
    return observations


def sample_pairs(
    progress: np.ndarray, pairs: int, min_gap: float, rng: np.random.Generator, tries: int = 20
) -> list[tuple[int, int]]:
    """Index pairs, preferring (up to ``tries`` draws) pairs at least ``min_gap`` apart."""
    chosen: list[tuple[int, int]] = []
    for _ in range(pairs):
        i, j = rng.choice(len(progress), size=2, replace=False)
        for _ in range(tries - 1):
            if abs(progress[i] - progress[j]) >= min_gap:
                break
            i, j = rng.choice(len(progress), size=2, replace=False)
        chosen.append((int(i), int(j)))
    return chosen


def run_calibration(
    env_name: str,
    pool: JudgePool,
    instruction: str,
    *,
    pairs: int = 50,
    seed: int = 0,
    frame_size: int = 64,
    progress: Progress = "distance",
    out_dir: Path | None = None,
) -> CalibrationReport:
    """Ask ``pool``'s judge about ``pairs`` frame pairs of ``env_name`` in both orders,
    the pairs ordered by ground-truth ``progress`` of that kind."""
    observations = collect_observations(
        env_name, seed=seed, frame_size=frame_size, progress=progress
    )
    measured = np.array([obs.progress for obs in observations])
    min_gap = DEFAULT_MIN_GAP_FRACTION * float(measured.max() - measured.min())
    rng = np.random.default_rng(seed)
    tags = []
    for index, (i, j) in enumerate(sample_pairs(measured, pairs, min_gap, rng)):
        a, b = observations[i], observations[j]
        for order, query in enumerate((Query(a, b, instruction), Query(b, a, instruction))):
            tags.append(("calibration", index, order))
            pool.submit(query, tag=tags[-1])
    by_tag = {tag: (query, answer) for tag, query, answer in pool.wait_all()}
    answers = [
        PairAnswer(query.first.progress, query.second.progress, answer)
        for query, answer in (by_tag[tag] for tag in tags)
    ]
    report = summarize(
        answers, env=env_name, judge=pool.judge.name, instruction=instruction, min_gap=min_gap
    )
    if out_dir is not None:
        write_outputs(Path(out_dir), report, answers)
    return report


def summarize(
    answers: Sequence[PairAnswer], *, env: str, judge: str, instruction: str, min_gap: float
) -> CalibrationReport:
    """The report of answers listed pair by pair, each pair's two orders next to each other."""
    replied = [a for a in answers if not a.answer.extra.get("transport_error")]
    clear = [a for a in replied if abs(a.first_progress - a.second_progress) >= min_gap]
    better_first = [a for a in clear if a.first_progress > a.second_progress]
    better_second = [a for a in clear if a.first_progress < a.second_progress]
    asked = [a.answer for a in answers if not a.answer.cached]
    queries = max(1, sum(provider_queries(answer) for answer in asked))
    latencies = np.array([answer.latency_s for answer in asked]) if asked else np.zeros(1)
    return CalibrationReport(
        env=env,
        judge=judge,
        instruction=instruction,
        pairs=len(answers) // 2,
        answers=len(replied),
        clear_answers=len(clear),
        min_progress_gap=min_gap,
        accuracy=_accuracy(clear),
        accuracy_better_first=_accuracy(better_first),
        accuracy_better_second=_accuracy(better_second),
        no_decision_rate=_rate(replied, lambda v: v == Verdict.NO_DECISION),
        position_bias=_bias(replied),
        position_bias_better_first=_bias(better_first),
        position_bias_better_second=_bias(better_second),
        order_agreement=_order_agreement(answers),
        errors=sum(a.answer.error is not None for a in answers),
        transport_errors=len(answers) - len(replied),
        cached=sum(a.answer.cached for a in answers),
        latency_s_mean=float(latencies.mean()),
        latency_s_p95=float(np.percentile(latencies, 95)),
        input_tokens_per_query=sum(a.input_tokens for a in asked) / queries,
        output_tokens_per_query=sum(a.output_tokens for a in asked) / queries,
        cost_usd_per_query=sum(a.cost_usd for a in asked) / queries,
        cost_usd_total=sum(a.answer.cost_usd for a in answers),
        teacher=matching_teacher(clear),
    )


def _right(pair: PairAnswer) -> Verdict:
    return Verdict.FIRST if pair.first_progress > pair.second_progress else Verdict.SECOND


def _accuracy(pairs: Sequence[PairAnswer]) -> float:
    decided = [p for p in pairs if p.answer.verdict != Verdict.NO_DECISION]
    if not decided:
        return math.nan
    return sum(p.answer.verdict == _right(p) for p in decided) / len(decided)


def _rate(pairs: Sequence[PairAnswer], predicate: Callable[[Verdict], bool]) -> float:
    return sum(predicate(p.answer.verdict) for p in pairs) / len(pairs) if pairs else math.nan


def _bias(pairs: Sequence[PairAnswer]) -> float:
    first = _rate(pairs, lambda v: v == Verdict.FIRST)
    second = _rate(pairs, lambda v: v == Verdict.SECOND)
    return first - second


def _order_agreement(answers: Sequence[PairAnswer]) -> float:
    """Share of pairs whose second order, read back, gives the first order's verdict."""
    swap = {Verdict.FIRST: Verdict.SECOND, Verdict.SECOND: Verdict.FIRST}
    together = list(zip(answers[0::2], answers[1::2], strict=True))
    if not together:
        return math.nan
    agree = sum(
        swap.get(b.answer.verdict, Verdict.NO_DECISION) == a.answer.verdict for a, b in together
    )
    return agree / len(together)


def matching_teacher(clear: Sequence[PairAnswer]) -> dict[str, float]:
    """mistake_rate, no_decision_rate and position_bias of the teacher that answers like
    ``clear`` (see the module docstring for the algebra)."""
    if not clear:
        return {}
    right = sum(p.answer.verdict == _right(p) for p in clear) / len(clear)
    no_decision = _rate(clear, lambda v: v == Verdict.NO_DECISION)
    bias = _bias(clear)
    unsure = min(1.0, no_decision + abs(bias))
    lean = bias / unsure if unsure > 0 else 0.0
    mistake = 1.0 - (right - abs(bias) / 2) / (1.0 - unsure) if unsure < 1 else 0.0
    return {
        "mistake_rate": float(np.clip(mistake, 0.0, 1.0)),
        "no_decision_rate": unsure,
        "position_bias": float(np.clip(lean, -1.0, 1.0)),
    }


def write_outputs(out_dir: Path, report: CalibrationReport, answers: Sequence[PairAnswer]) -> None:
    """``calibration.json``, ``calibration.txt`` and one line per answer in
    ``calibration_answers.jsonl``."""
    out_dir.mkdir(parents=True, exist_ok=True)
    (out_dir / "calibration.json").write_text(json.dumps(report.to_json(), indent=2) + "\n")
    (out_dir / "calibration.txt").write_text(report.table() + "\n")
    with (out_dir / "calibration_answers.jsonl").open("w") as lines:
        for pair in answers:
            row = {
                "first_progress": pair.first_progress,
                "second_progress": pair.second_progress,
                "verdict": pair.answer.verdict.name,
                "error": pair.answer.error,
                "cached": pair.answer.cached,
                "raw": pair.answer.raw,
            }
            lines.write(json.dumps(row) + "\n")
