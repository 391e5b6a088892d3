"""The disk cache of model answers (SQLite, shared by threads and processes), keyed by the
query's images, instruction, judge identity and occurrence in the run; see
:class:`CachingJudge`."""

from __future__ import annotations

import hashlib
import json
import os
import sqlite3
import threading
import time
from pathlib import Path

from goalladder.judges.base import Answer, Judge, Query, Verdict
from goalladder.judges.prompt import PROMPT_VERSION
from goalladder.judges.wrappers import iter_judge_chain


def cache_identity(judge: Judge) -> str:
    """What makes answers of ``judge`` interchangeable: provider, model, endpoint, options."""
    for link in iter_judge_chain(judge):
        identity = getattr(link, "cache_identity", None)
        if isinstance(identity, str):
            return identity
    return judge.name


def default_cache_dir() -> Path:
    """$GOALLADDER_CACHE_DIR, else $XDG_CACHE_HOME/goalladder, else ~/.cache/goalladder."""
    if os.environ.get("GOALLADDER_CACHE_DIR"):
        return Path(os.environ["GOALLADDER_CACHE_DIR"])
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "goalladder"


def answer_cache_key(identity: str, query: Query) -> str:
    """Key of a query: judge identity, prompt version, instruction, both images in order."""
    parts = [
        identity,
        PROMPT_VERSION,
        query.instruction,
        query.first.content_hash(),
        query.second.content_hash(),
    ]
    return hashlib.sha256(json.dumps(parts).encode()).hexdigest()


_SCHEMA = """CREATE TABLE IF NOT EXISTS answers (
    key TEXT PRIMARY KEY, judge TEXT NOT NULL, verdict INTEGER NOT NULL, raw TEXT NOT NULL,
    error TEXT, input_tokens INTEGER NOT NULL, output_tokens INTEGER NOT NULL,
    cost_usd REAL NOT NULL, created REAL NOT NULL, payer TEXT)"""


def occurrence_key(key: str, occurrence: int) -> str:
    """The key of the ``occurrence``-th asking (0-based) of a query in a run; the first
    asking keeps the plain key."""
    return key if occurrence == 0 else hashlib.sha256(f"{key}#{occurrence}".encode()).hexdigest()


class CachingJudge:
    """SQLite cache (WAL, shared by threads and processes) of model answers. Transport errors
    are never stored; a hit is ``cached=True`` and asks the provider nothing.

    A query is keyed by its images, its instruction and its *occurrence* in the run: the
    n-th time a run asks the same pair is a different entry from the first. Ranking asks the
    same candidates again and again, and each asking must be fresh evidence (a replayed
    answer would count one mistake over and over in the ELO ratings); a rerun or a resume
    asks the same sequence, so it pays nothing for what was already asked. The occurrence
    counts are part of the run's checkpoint (``state_dict``).

    Each entry records the run that paid for it (``payer``, the run directory's id). A hit
    on an entry another run paid is free (no query, no cost); a hit on one this run paid
    before a crash replays that query with its tokens and price (``queries`` 1), so the
    run's counters and budget count each query it paid once, resumed or not."""

    def __init__(self, inner: Judge, path: Path, payer: str | None = None) -> None:
        self.inner = inner
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._identity = cache_identity(inner)
        self._lock = threading.Lock()
        self._db = sqlite3.connect(self.path, check_same_thread=False, timeout=30.0)
        self._db.execute("PRAGMA journal_mode=WAL")
        self._db.execute(_SCHEMA)
        columns = {row[1] for row in self._db.execute("PRAGMA table_info(answers)")}
        if "payer" not in columns:  # a cache from before entries recorded their payer
            self._db.execute("ALTER TABLE answers ADD COLUMN payer TEXT")
        self._db.commit()
        self.payer = payer
        self._asked: dict[str, int] = {}  # plain key -> times asked in this run

    @property
    def name(self) -> str:
        return self.inner.name

    def judge(self, query: Query) -> Answer:
        plain = answer_cache_key(self._identity, query)
        with self._lock:
            occurrence = self._asked.get(plain, 0)
            self._asked[plain] = occurrence + 1
        key = occurrence_key(plain, occurrence)
        hit = self._lookup(key)
        if hit is not None:
            return hit
        answer = self.inner.judge(query)
        if not answer.extra.get("transport_error"):
            self._store(key, answer)
        return answer

    def _lookup(self, key: str) -> Answer | None:
        with self._lock:
            row = self._db.execute(
                "SELECT verdict, raw, error, input_tokens, output_tokens, cost_usd, payer "
                "FROM answers WHERE key = ?",
                (key,),
            ).fetchone()
        if row is None:
            return None
        verdict, raw, error, input_tokens, output_tokens, cost_usd, payer = row
        paid = self.payer is not None and payer == self.payer  # by this run, before a crash
        return Answer(
            Verdict(verdict),
            raw=raw,
            cached=True,
            error=error,
            input_tokens=input_tokens if paid else 0,
            output_tokens=output_tokens if paid else 0,
            cost_usd=cost_usd if paid else 0.0,
            extra={"queries": 1, "replayed": True} if paid else {"queries": 0},
        )

    def _store(self, key: str, answer: Answer) -> None:
        row = (
            key,
            self._identity,
            int(answer.verdict),
            answer.raw,
            answer.error,
            answer.input_tokens,
            answer.output_tokens,
            answer.cost_usd,
            time.time(),
            self.payer,
        )
        with self._lock:
            self._db.execute("INSERT OR REPLACE INTO answers VALUES (?,?,?,?,?,?,?,?,?,?)", row)
            self._db.commit()

    def state_dict(self) -> dict[str, object]:
        with self._lock:
            return {"asked": dict(self._asked)}

    def load_state_dict(self, state: dict[str, object]) -> None:
        asked = state.get("asked", {})
        with self._lock:
            self._asked = {str(k): int(v) for k, v in dict(asked).items()}  # type: ignore[call-overload]

    def close(self) -> None:
        with self._lock:
            self._db.close()
        self.inner.close()
