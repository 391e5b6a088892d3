"""update_json: writers that merge rows into one results file at the same moment each keep
theirs (real processes on a real file), and an empty or missing file reads as empty."""

from __future__ import annotations

import json
import multiprocessing
from pathlib import Path

from goalladder.runs import update_json

WRITERS, ROWS_EACH = 6, 30


def append_rows(path: Path, writer: int) -> None:
    for row in range(ROWS_EACH):
        update_json(path, lambda rows, row=row: [*rows, [writer, row]], [])


def test_writers_at_the_same_moment_lose_no_row(tmp_path: Path) -> None:
    path = tmp_path / "results" / "rows.json"
    context = multiprocessing.get_context("fork")
    writers = [context.Process(target=append_rows, args=(path, w)) for w in range(WRITERS)]
    for process in writers:
        process.start()
    for process in writers:
        process.join(timeout=120)
        assert process.exitcode == 0
    rows = json.loads(path.read_text())
    assert sorted(map(tuple, rows)) == [(w, r) for w in range(WRITERS) for r in range(ROWS_EACH)]
    assert [p.name for p in path.parent.iterdir()] == ["rows.json"]  # no lock or temporary file


def test_a_missing_or_empty_file_starts_from_empty(tmp_path: Path) -> None:
    path = tmp_path / "rows.json"
    assert update_json(path, lambda rows: {**rows, "a": 1}, {}, indent=1) == {"a": 1}
    assert path.read_text() == '{\n "a": 1\n}\n'
    path.write_text("")
    assert update_json(path, lambda rows: [*rows, 2], []) == [2]
