"""The learning-curve pictures are drawn from real run directories' files."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from goalladder.report.plots import (
    RunCurve,
    bootstrap_ci,
    plot_learning_curves,
    plot_runs_grid,
    run_curve,
    save_target_strip,
    thousands,
    value_at,
)


def _fake_run(folder: Path, successes: list[float], pretrain_steps: int) -> RunCurve:
    folder.mkdir(parents=True)
    rows = [{"step": 1000 * (i + 1), "eval/success": s} for i, s in enumerate(successes)]
    (folder / "metrics.jsonl").write_text("".join(json.dumps(r) + "\n" for r in rows))
    config = {"seed_steps": 1000, "pretrain_steps": pretrain_steps}
    (folder / "config.json").write_text(json.dumps(config))
    return run_curve(folder, ("eval/success",))


def test_run_curve_reads_the_metrics_and_where_learning_starts(tmp_path: Path) -> None:
    curve = _fake_run(tmp_path / "seed3", [0, 1], 2000)
    assert curve.name == "seed3" and curve.learning_from == 3000
    assert curve.series["eval/success"] == [(1000, 0), (2000, 1)]


def test_grid_has_a_panel_per_label_and_curves_write_pngs(tmp_path: Path) -> None:
    runs = {
        "oracle": [_fake_run(tmp_path / "oracle/seed0", [0, 1, 1], 0)],
        "goalladder": [
            _fake_run(tmp_path / "goalladder/seed0", [0, 0, 1], 2000),
            _fake_run(tmp_path / "goalladder/seed1", [0, 1, 0], 2000),
        ],
        "goalladder-variant": [_fake_run(tmp_path / "variant/seed0", [1, 0, 0], 0)],
        "empty": [],
    }
    grid = tmp_path / "grid.png"
    plot_runs_grid(runs, grid, title="every run")
    one_row = tmp_path / "one_row.png"
    plot_runs_grid({"oracle": runs["oracle"]}, one_row)
    with Image.open(grid) as big, Image.open(one_row) as small:
        # Three labels with runs: three panels side by side, wider than one panel alone.
        assert big.size[0] > 2.5 * small.size[0]
    curves = tmp_path / "curves.png"
    plot_learning_curves(runs, curves, keys=("eval/success",))
    assert curves.stat().st_size > 0


def test_a_curve_kept_only_in_the_results_is_drawn(tmp_path: Path) -> None:
    # learning.py draws a run whose directory is gone from the evaluations in its result row.
    kept = RunCurve("seed0", {"eval/success": [(1000, 0.0), (2000, 1.0), (3000, 1.0)]}, 1000)
    empty = RunCurve("seed0", {"eval/success": []}, 1000)
    drawn, blank = tmp_path / "drawn.png", tmp_path / "blank.png"
    plot_runs_grid({"goalladder": [kept]}, drawn)
    plot_runs_grid({"goalladder": [empty]}, blank)
    with Image.open(drawn) as a, Image.open(blank) as b:
        assert a.size == b.size and a.tobytes() != b.tobytes()


def test_step_ticks_read_in_thousands():
    label = thousands()
    assert [label(x, 0) for x in (0, 2500, 100_000, 150_000)] == ["0", "2.5k", "100k", "150k"]


def test_value_at_holds_the_last_value():
    points = [(1000, 0.0), (5000, 1.0)]
    assert value_at(points, 1000) == 0.0 and value_at(points, 4999) == 0.0
    assert value_at(points, 5000) == 1.0 and value_at(points, 9000) == 1.0


def test_bootstrap_ci_brackets_the_mean_and_narrows_with_more_seeds() -> None:
    assert bootstrap_ci([0.5]) == (0.5, 0.5)
    low, high = bootstrap_ci([0.0, 1.0, 1.0])
    assert 0.0 <= low < 2 / 3 < high <= 1.0
    rng = np.random.default_rng(0)
    few, many = rng.normal(0, 1, 4), rng.normal(0, 1, 400)
    width = [h - lo for lo, h in (bootstrap_ci(few), bootstrap_ci(many))]
    assert width[1] < width[0] / 2
    assert bootstrap_ci(many)[0] < many.mean() < bootstrap_ci(many)[1]
    assert bootstrap_ci([2.0, 2.0]) == pytest.approx((2.0, 2.0))


def test_target_strip_draws_one_tile_per_update_thinned(tmp_path: Path) -> None:
    frames = [np.full((8, 8, 3), 8 * i, np.uint8) for i in range(30)]
    path = tmp_path / "targets.png"
    save_target_strip([(1000 * i, f, -0.1 * i) for i, f in enumerate(frames)], path, columns=6)
    wide = Image.open(path).size
    save_target_strip([(0, frames[0], 0.0), (1000, frames[1], 0.0)], path, columns=6)
    assert Image.open(path).size[0] < wide[0]  # 2 tiles against 6


def test_a_key_no_run_logged_gets_no_panel(tmp_path: Path) -> None:
    # Rows kept without their run directory carry success alone: no empty return panel.
    success = {"eval/success": [(1000, 0.0), (2000, 1.0)]}
    both = {**success, "eval/return": [(1000, 3.0), (2000, 9.0)]}
    keys = ("eval/success", "eval/return")
    one, two = tmp_path / "one.png", tmp_path / "two.png"
    plot_learning_curves({"oracle": [RunCurve("seed0", success)]}, one, keys=keys)
    plot_learning_curves({"oracle": [RunCurve("seed0", both)]}, two, keys=keys)
    with Image.open(one) as a, Image.open(two) as b:
        assert a.size[0] < b.size[0] and a.size[1] == b.size[1]
