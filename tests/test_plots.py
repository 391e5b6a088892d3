"""The learning-curve pictures are drawn from real run directories' files."""

from __future__ import annotations

import json
from pathlib import Path

from PIL import Image

from goalladder.report.plots import plot_learning_curves, plot_runs_grid


def _fake_run(folder: Path, successes: list[float], pretrain_steps: int) -> Path:
    folder.mkdir(parents=True)
    rows = [{"step": 1000 * (i + 1), "eval/success": s} for i, s in enumerate(successes)]
    (folder / "metrics.jsonl").write_text("".join(json.dumps(r) + "\n" for r in rows))
    config = {"seed_steps": 1000, "pretrain_steps": pretrain_steps}
    (folder / "config.json").write_text(json.dumps(config))
    return folder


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
