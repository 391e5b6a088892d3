"""A simulated teacher: a stand-in for a VLM that answers from ground-truth task progress.

It never looks at the images. It reads ``Observation.progress`` (which every environment
exposes, higher is closer to done) and answers as a VLM might, with the noise models of B-Pref
(mistakes, skipped and "equal" queries, Bradley-Terry rationality) plus the position bias VLMs
show. It exists for tests, ablations and trying the method offline without paying for a VLM;
results obtained with it say how the method copes with this kind of noise, not how a VLM
performs. ``goalladder calibrate`` measures a real VLM so the teacher can be set to match it.

How one query (first: progress p1, second: p2) is answered, in this order:

1. If p1 or p2 is NaN: NO_DECISION.
2. d = (p2 - p1) / progress_scale, the difference in units of a scale the caller chooses
   (default 1: raw progress units; set it to the task's progress range to make ``equal_margin``
   and ``rationality`` fractions of that range, as B-Pref's thresholds are).
3. The teacher is *unsure* if |d| <= equal_margin ("equal") or, with probability
   no_decision_rate, at random ("skip"). An unsure teacher answers its favoured position with
   probability |position_bias| (FIRST for a positive bias, SECOND for a negative one) and
   NO_DECISION otherwise.
4. Otherwise it decides: the better observation if rationality is infinite, else SECOND with
   the Bradley-Terry probability sigmoid(rationality * d + s), where the shift s makes the
   probability of FIRST at d = 0 equal to (1 + position_bias) / 2. The shift matters most when
   the two are close, as a VLM's bias does.
5. A decided answer is flipped with probability mistake_rate.

``position_bias`` is therefore, in both places, the excess probability of the favoured position
over the other one when the teacher has no evidence (steps 3 and 4 at d = 0).
"""

from __future__ import annotations

import json
import math
import threading
from dataclasses import dataclass, fields
from typing import Any, Literal

import numpy as np

from goalladder.errors import check_choice
from goalladder.judges.base import Answer, Query, Verdict

TeacherPreset = Literal["oracle", "mistake", "noisy", "equal", "skip", "vlm-like"]

_RATIONAL = math.inf
_PERFECT = {
    "mistake_rate": 0.0,
    "no_decision_rate": 0.0,
    "equal_margin": 0.0,
    "rationality": _RATIONAL,
    "position_bias": 0.0,
}
# B-Pref's teachers (myopia has no meaning for single observations), and a VLM-like default:
# about a quarter of its answers are wrong or undecided, and it leans to the second image.
PRESETS: dict[str, dict[str, float]] = {
    "oracle": _PERFECT,
    "mistake": {**_PERFECT, "mistake_rate": 0.1},
    "noisy": {**_PERFECT, "rationality": 1.0},
    "equal": {**_PERFECT, "equal_margin": 0.1},
    "skip": {**_PERFECT, "no_decision_rate": 0.1},
    "vlm-like": {
        "mistake_rate": 0.15,
        "no_decision_rate": 0.10,
        "equal_margin": 0.02,
        "rationality": _RATIONAL,
        "position_bias": -0.3,
    },
}
_NOISE_FIELDS = tuple(_PERFECT)


@dataclass
class TeacherConfig:
    preset: TeacherPreset = "vlm-like"
    """Noise model to start from: B-Pref's oracle/mistake/noisy/equal/skip, or vlm-like."""
    mistake_rate: float | None = None
    """Probability that a decided answer is flipped (None: the preset's value)."""
    no_decision_rate: float | None = None
    """Probability of being unsure at random, B-Pref's 'skip' (None: the preset's value)."""
    equal_margin: float | None = None
    """Unsure when |progress difference| / progress_scale <= this (None: the preset's value)."""
    rationality: float | None = None
    """Bradley-Terry beta on the scaled progress difference; inf is perfectly rational."""
    position_bias: float | None = None
    """In [-1, 1]: lean to FIRST (> 0) or SECOND (< 0) when unsure (None: the preset's)."""
    progress_scale: float | None = None
    """Progress differences are divided by this before the margin and rationality apply
    (None: the task's typical progress span when the trainer sets the teacher up, else 1)."""

    def __post_init__(self) -> None:
        check_choice("preset", self.preset, TeacherPreset)
        if self.progress_scale is not None and not self.progress_scale > 0:
            raise ValueError(f"progress_scale must be positive, got {self.progress_scale}")
        values = self.resolved()
        for name in ("mistake_rate", "no_decision_rate"):
            if not 0.0 <= values[name] <= 1.0:
                raise ValueError(f"{name} must be in [0, 1], got {values[name]}")
        if not values["equal_margin"] >= 0.0:
            raise ValueError(f"equal_margin must be >= 0, got {values['equal_margin']}")
        if not values["rationality"] > 0.0:
            raise ValueError(f"rationality must be positive, got {values['rationality']}")
        if not -1.0 <= values["position_bias"] <= 1.0:
            raise ValueError(f"position_bias must be in [-1, 1], got {values['position_bias']}")

    def overrides(self) -> dict[str, float]:
        """The noise settings given explicitly, over the preset's."""
        return {
            f.name: float(getattr(self, f.name))
            for f in fields(self)
            if f.name in _NOISE_FIELDS and getattr(self, f.name) is not None
        }

    def resolved(self) -> dict[str, float]:
        """Concrete numbers after applying the preset."""
        scale = 1.0 if self.progress_scale is None else self.progress_scale
        return {**PRESETS[self.preset], **self.overrides(), "progress_scale": scale}


def _sigmoid(x: float) -> float:
    if x >= 0:
        return 1.0 / (1.0 + math.exp(-x))
    e = math.exp(x)
    return e / (1.0 + e)


def _logit(p: float) -> float:
    if p <= 0.0:
        return -math.inf
    if p >= 1.0:
        return math.inf
    return math.log(p / (1.0 - p))


_WORDS = {Verdict.FIRST: "first", Verdict.SECOND: "second", Verdict.NO_DECISION: "no decision"}


class SimulatedTeacher:
    """Implements ``goalladder.judges.base.Judge`` from ground-truth progress; see module doc."""

    def __init__(self, config: TeacherConfig | None = None, seed: int = 0) -> None:
        self.config = config if config is not None else TeacherConfig()
        values = self.config.resolved()
        self._mistake_rate = values["mistake_rate"]
        self._no_decision_rate = values["no_decision_rate"]
        self._equal_margin = values["equal_margin"]
        self._rationality = values["rationality"]
        self._bias = values["position_bias"]
        self._scale = values["progress_scale"]
        # Bradley-Terry shift so that P(SECOND | d = 0) = (1 - bias) / 2.
        self._bias_logit = _logit((1.0 - self._bias) / 2.0)
        self._rng = np.random.default_rng(seed)
        self._lock = threading.Lock()  # wrappers may call judge() from several threads

    @property
    def name(self) -> str:
        """``simulated/<preset>``, with explicit overrides appended so caches keep them apart."""
        overrides = self.config.overrides()
        if self._scale != 1.0:
            overrides["progress_scale"] = self._scale
        if not overrides:
            return f"simulated/{self.config.preset}"
        settings = ",".join(f"{k}={v:g}" for k, v in sorted(overrides.items()))
        return f"simulated/{self.config.preset}({settings})"

    def judge(self, query: Query) -> Answer:
        with self._lock:
            verdict, reason = self._decide(query.first.progress, query.second.progress)
        return Answer(
            verdict=verdict, raw=f"simulated: {_WORDS[verdict]}", extra={"reason": reason}
        )

    def _decide(self, p_first: float, p_second: float) -> tuple[Verdict, str]:
        if math.isnan(p_first) or math.isnan(p_second):
            return Verdict.NO_DECISION, "unknown progress"
        d = (p_second - p_first) / self._scale
        if abs(d) <= self._equal_margin:
            return self._unsure("equal")
        if self._rng.random() < self._no_decision_rate:
            return self._unsure("skip")
        if math.isinf(self._rationality):
            second = d > 0
        else:
            second = bool(self._rng.random() < _sigmoid(self._rationality * d + self._bias_logit))
        reason = "decided"
        if self._rng.random() < self._mistake_rate:
            second, reason = not second, "mistake"
        return (Verdict.SECOND if second else Verdict.FIRST), reason

    def _unsure(self, reason: str) -> tuple[Verdict, str]:
        if self._bias != 0.0 and self._rng.random() < abs(self._bias):
            return (Verdict.FIRST if self._bias > 0 else Verdict.SECOND), f"{reason}, biased"
        return Verdict.NO_DECISION, reason

    def close(self) -> None:
        """Nothing to release."""

    def state_dict(self) -> dict[str, Any]:
        return {"rng_state": json.dumps(self._rng.bit_generator.state)}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self._rng.bit_generator.state = json.loads(str(state["rng_state"]))
