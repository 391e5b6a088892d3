"""The VLM query log: one JSON line per ordered pair asked, in ``<run_dir>/vlm_queries.jsonl``.

Each line holds the time, provider, model, both image hashes, the verdict, the raw answer,
latency, tokens, estimated cost, whether it came from the cache, attempts and error. It never
holds a key: nothing here sees one, and provider error messages are redacted before they
become an ``Answer.error``.
"""

from __future__ import annotations

import json
import threading
import time
from datetime import UTC, datetime
from pathlib import Path

from goalladder.judges.base import Answer, Judge, Query

QUERY_LOG_NAME = "vlm_queries.jsonl"


def query_record(judge_name: str, query: Query, answer: Answer, when: float) -> dict[str, object]:
    provider, _, model = judge_name.partition("/")
    return {
        "time": datetime.fromtimestamp(when, tz=UTC).isoformat(timespec="milliseconds"),
        "provider": provider,
        "model": model,
        "instruction": query.instruction,
        "first": query.first.content_hash(),
        "second": query.second.content_hash(),
        "verdict": answer.verdict.name,
        "raw": answer.raw,
        "latency_s": round(answer.latency_s, 4),
        "input_tokens": answer.input_tokens,
        "output_tokens": answer.output_tokens,
        "cost_usd": answer.cost_usd,
        "cached": answer.cached,
        "attempts": answer.extra.get("attempts"),
        "parsed_by": answer.extra.get("parsed_by"),
        "error": answer.error,
        "note": answer.extra.get("cost_note"),
    }


class QueryLogJudge:
    """Appends a :func:`query_record` line for every answer of ``inner`` (thread-safe)."""

    def __init__(self, inner: Judge, path: Path) -> None:
        self.inner = inner
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._lock = threading.Lock()
        self._file = self.path.open("a", encoding="utf-8")

    @property
    def name(self) -> str:
        return self.inner.name

    def judge(self, query: Query) -> Answer:
        answer = self.inner.judge(query)
        line = json.dumps(query_record(self.inner.name, query, answer, time.time()))
        with self._lock:
            if not self._file.closed:
                self._file.write(line + "\n")
                self._file.flush()
        return answer

    def close(self) -> None:
        with self._lock:
            self._file.close()
        self.inner.close()
