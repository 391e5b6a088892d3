"""The judge contract: compare two observations under an instruction.

A judge answers the paper's y in {-1, 0, 1}: the first observation is closer to the goal
(``Verdict.FIRST`` = 0), the second is (``Verdict.SECOND`` = 1), or no decision
(``Verdict.NO_DECISION`` = -1). Real VLMs look at the frames; the simulated teacher reads the
ground-truth ``progress`` instead. Everything else (cache, retries, limits, budget, logging,
concurrency) is a wrapper around this one method.
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass, field
from enum import IntEnum
from typing import Protocol, runtime_checkable

import numpy as np


class Verdict(IntEnum):
    NO_DECISION = -1
    FIRST = 0
    SECOND = 1


@dataclass(frozen=True)
class Observation:
    """One rendered state as a judge sees it.

    ``progress`` is the environment's ground-truth task progress (higher is closer to done).
    Only the simulated teacher and analysis code may read it; a VLM judge must not.
    """

    frame: np.ndarray  # (H, W, 3) uint8
    progress: float = float("nan")

    def content_hash(self) -> str:
        """Hash of the pixels (and shape), the identity of an image in caches and logs."""
        frame = np.ascontiguousarray(self.frame)
        digest = hashlib.blake2b(digest_size=16)
        digest.update(str(frame.shape).encode())
        digest.update(frame.tobytes())
        return digest.hexdigest()


@dataclass(frozen=True)
class Query:
    first: Observation
    second: Observation
    instruction: str


@dataclass
class Answer:
    verdict: Verdict
    raw: str = ""
    latency_s: float = 0.0
    input_tokens: int = 0
    output_tokens: int = 0
    cost_usd: float = 0.0
    cached: bool = False
    error: str | None = None
    extra: dict[str, object] = field(default_factory=dict)


@runtime_checkable
class Judge(Protocol):
    """Anything that can compare two observations under an instruction."""

    @property
    def name(self) -> str:
        """Stable identity, e.g. ``"gemini/gemini-2.0-flash"``; part of cache keys."""
        ...

    def judge(self, query: Query) -> Answer:
        """Compare ``query.first`` with ``query.second``. Must not raise for a bad answer:
        anything unclear is ``Verdict.NO_DECISION`` with ``error`` set."""
        ...

    def close(self) -> None:
        """Release clients, threads and files."""
        ...
