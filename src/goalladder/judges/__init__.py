"""Judges: compare two observations under a language instruction.

The contract is in :mod:`goalladder.judges.base`. Implementations: the simulated teacher
(:mod:`~goalladder.judges.simulated`, ground-truth progress with VLM-like noise) and real VLMs
on their official SDKs (:mod:`~goalladder.judges.gemini`, :mod:`~goalladder.judges.openai_compat`,
:mod:`~goalladder.judges.anthropic_judge`, imported only when used). Wrappers add retries, rate
limits, a budget, a disk cache, swap-order debiasing and the query log; :class:`JudgePool` runs
queries concurrently. Start from :func:`probe_judge` and :func:`build_judge_pool`.
"""

from goalladder.judges.base import Answer, Judge, Observation, Query, Verdict
from goalladder.judges.cache import CachingJudge
from goalladder.judges.calibrate import CalibrationReport, run_calibration
from goalladder.judges.config import JudgeConfig
from goalladder.judges.errors import JudgeSetupError, ProviderFailure
from goalladder.judges.factory import build_judge, build_judge_pool, probe_judge
from goalladder.judges.parse import parse_answer
from goalladder.judges.pool import JudgePool
from goalladder.judges.prompt import PROMPT_VERSION, build_prompt
from goalladder.judges.simulated import SimulatedTeacher, TeacherConfig
from goalladder.judges.wrappers import (
    BudgetJudge,
    RateLimitedJudge,
    RetryingJudge,
    SwapDebiasJudge,
)

__all__ = [
    "PROMPT_VERSION",
    "Answer",
    "BudgetJudge",
    "CachingJudge",
    "CalibrationReport",
    "Judge",
    "JudgeConfig",
    "JudgePool",
    "JudgeSetupError",
    "Observation",
    "ProviderFailure",
    "Query",
    "RateLimitedJudge",
    "RetryingJudge",
    "SimulatedTeacher",
    "SwapDebiasJudge",
    "TeacherConfig",
    "Verdict",
    "build_judge",
    "build_judge_pool",
    "build_prompt",
    "parse_answer",
    "probe_judge",
    "run_calibration",
]
