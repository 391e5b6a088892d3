"""Pictures of a run: the goal buffer by rating, ratings over time, learning curves."""

from __future__ import annotations

import bisect
import json
import textwrap
from collections import defaultdict
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

if TYPE_CHECKING:
    from types import ModuleType


def pyplot() -> ModuleType:
    """matplotlib's pyplot, imported when a picture is drawn: importing it writes a font
    cache into HOME, which a command refusing bad input must not."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def thousands() -> Any:
    """A tick formatter writing steps in thousands (100k, not 100000): full numbers of six
    digits run into each other along a small panel's axis."""
    from matplotlib.ticker import FuncFormatter

    return FuncFormatter(lambda x, _: f"{x / 1000:g}k" if x else "0")


def save_goal_buffer_picture(
    ranked: Sequence[Any], folder: Path, step: int, target_uid: int | None = None
) -> Path:
    """The buffer's frames ordered by rating (best first), as in the paper's buffer figure.
    Each tile shows rating and, for analysis, the ground-truth progress."""
    folder.mkdir(parents=True, exist_ok=True)
    count = max(len(ranked), 1)
    columns = min(count, 10)
    rows = (count + columns - 1) // columns
    plt = pyplot()
    fig, axes = plt.subplots(rows, columns, figsize=(1.6 * columns, 1.9 * rows), squeeze=False)
    for ax in axes.flat:
        ax.axis("off")
    for ax, candidate in zip(axes.flat, ranked, strict=False):
        ax.imshow(candidate.frame)
        marker = " (target)" if candidate.uid == target_uid else ""
        ax.set_title(
            f"#{candidate.uid}{marker}\nelo {candidate.rating:.0f}  p {candidate.progress:.2f}",
            fontsize=7,
        )
    fig.suptitle(f"goal buffer at step {step:,}", fontsize=9)
    fig.tight_layout()
    path = folder / f"buffer_{step:08d}.png"
    fig.savefig(path, dpi=110)
    fig.savefig(folder / "buffer_latest.png", dpi=110)
    plt.close(fig)
    return path


def save_target_strip(
    targets: Sequence[tuple[int, Any, float]], path: Path, columns: int = 12
) -> None:
    """The target goal over training, one tile per target update (the paper's Figure 2):
    (step, frame, ground-truth progress) triples, thinned to ``columns`` tiles evenly."""
    if not targets:
        return
    picks = sorted({round(i * (len(targets) - 1) / max(columns - 1, 1)) for i in range(columns)})
    shown = [targets[i] for i in picks]
    plt = pyplot()
    fig, axes = plt.subplots(1, len(shown), figsize=(1.4 * len(shown), 1.8), squeeze=False)
    for ax, (step, frame, progress) in zip(axes[0], shown, strict=True):
        ax.imshow(frame)
        ax.axis("off")
        ax.set_title(f"{step / 1000:g}k\np {progress:.2f}", fontsize=7)
    fig.suptitle("target goal over training", fontsize=9)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)


def save_rating_plot(history: Iterable[tuple[int, int, float]], path: Path) -> None:
    """Each candidate's rating over training steps (one line per candidate)."""
    lines: dict[int, list[tuple[int, float]]] = defaultdict(list)
    for step, uid, rating in history:
        lines[uid].append((step, rating))
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(6, 3.5))
    for uid, points in lines.items():
        steps, ratings = zip(*points, strict=True)
        ax.plot(steps, ratings, lw=1, drawstyle="steps-post", label=f"#{uid}")
    ax.set_xlabel("environment step")
    ax.xaxis.set_major_formatter(thousands())
    ax.set_ylabel("ELO rating")
    ax.set_title("candidate goal ratings")
    ax.grid(alpha=0.3)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)


def read_metrics(run_dir: Path) -> list[dict[str, Any]]:
    path = run_dir / "metrics.jsonl"
    if not path.exists():
        return []
    return [json.loads(line) for line in path.read_text().splitlines() if line.strip()]


@dataclass
class RunCurve:
    """What the plots draw of one run: (step, value) points per metric, and the step from
    which the reward is used (after seed and pre-training steps; None: not known)."""

    name: str
    series: dict[str, list[tuple[int, float]]]
    learning_from: int | None = None


def learning_start(config: Mapping[str, Any]) -> int:
    """The first step whose update uses the reward: after the seed and pre-training steps."""
    return int(config.get("seed_steps", 0)) + int(config.get("pretrain_steps", 0))


def run_curve(run_dir: Path, keys: Sequence[str]) -> RunCurve:
    """The curve of a run directory's metrics.jsonl (named after the directory)."""
    rows = read_metrics(run_dir)
    series = {key: [(r["step"], r[key]) for r in rows if r.get(key) is not None] for key in keys}
    config = run_dir / "config.json"
    learning_from = learning_start(json.loads(config.read_text())) if config.exists() else None
    return RunCurve(run_dir.name, series, learning_from)


def value_at(points: Sequence[tuple[int, float]], step: int) -> float:
    """The value of the last of the sorted (step, value) points at or before ``step``."""
    index = bisect.bisect_right([t for t, _ in points], step) - 1
    return points[max(index, 0)][1]


def bootstrap_ci(
    values: Sequence[float], level: float = 0.95, resamples: int = 2000, seed: int = 0
) -> tuple[float, float]:
    """Percentile bootstrap confidence interval of the mean over ``values`` (seeds)."""
    x = np.asarray(values, dtype=np.float64)
    if len(x) < 2:
        return float(x.mean()), float(x.mean())
    rng = np.random.default_rng(seed)
    means = x[rng.integers(0, len(x), (resamples, len(x)))].mean(axis=1)
    tail = 100 * (1 - level) / 2
    low, high = np.percentile(means, [tail, 100 - tail])
    return float(low), float(high)


def _colours(labels: Iterable[str]) -> dict[str, str]:
    """One colour per label, the same in every panel of a figure."""
    return {label: f"C{i % 10}" for i, label in enumerate(dict.fromkeys(labels))}


def _draw_mean_band(
    ax: Any, label: str, curves: Sequence[RunCurve], key: str, colour: str | None = None
) -> None:
    """The mean over runs of ``key`` and its 95% bootstrap band, one line on ``ax``."""
    series = [sorted(curve.series.get(key, [])) for curve in curves]
    series = [s for s in series if s]
    steps = sorted({t for s in series for t, _ in s})
    if not steps:
        return
    # A run logged more often than another is read at the others' steps by its last value
    # so far (evaluations hold until the next one).
    values = [[value_at(s, t) for s in series if s[0][0] <= t] for t in steps]
    mean = [sum(v) / len(v) for v in values]
    name = f"{label} ({len(series)} run{'s' if len(series) > 1 else ''})"
    ax.plot(steps, mean, label=name, color=colour)
    if len(series) > 1:
        bands = [bootstrap_ci(v) for v in values]
        low, high = [b[0] for b in bands], [b[1] for b in bands]
        ax.fill_between(steps, low, high, alpha=0.2, lw=0, color=colour)


def plot_learning_curves(
    runs: Mapping[str, Sequence[RunCurve]],
    path: Path,
    keys: Sequence[str] = ("eval/success",),
    title: str = "",
) -> None:
    """Mean over seeds of each key against env steps, one line per label, with a 95%
    bootstrap confidence band of the mean. A key no run logged gets no panel (runs kept
    only as result rows carry their success alone)."""
    keys = [k for k in keys if any(c.series.get(k) for cs in runs.values() for c in cs)] or [
        keys[0]
    ]
    colours = _colours(runs)
    plt = pyplot()
    fig, axes = plt.subplots(1, len(keys), figsize=(5 * len(keys), 3.5), squeeze=False)
    for ax, key in zip(axes[0], keys, strict=True):
        for label, curves in runs.items():
            _draw_mean_band(ax, label, curves, key, colours[label])
        ax.set_xlabel("environment step")
        ax.xaxis.set_major_formatter(thousands())
        ax.set_ylabel(key)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)


def plot_task_grid(
    tasks: Mapping[str, Mapping[str, Sequence[RunCurve]]],
    path: Path,
    key: str = "eval/success",
    title: str = "",
) -> None:
    """One panel per task, one line per method: the mean over seeds with its 95% bootstrap
    band (the paper's main figure)."""
    columns = min(len(tasks), 4) or 1
    rows = (len(tasks) + columns - 1) // columns or 1
    plt = pyplot()
    fig, axes = plt.subplots(rows, columns, figsize=(3.6 * columns, 2.8 * rows), squeeze=False)
    for ax in axes.flat[len(tasks) :]:
        ax.axis("off")
    colours = _colours(label for runs in tasks.values() for label in runs)
    for ax, (task, runs) in zip(axes.flat, tasks.items(), strict=False):
        for label, curves in runs.items():
            _draw_mean_band(ax, label, curves, key, colours[label])
        ax.set_title(task, fontsize=9)
        ax.set_ylim(-0.05, 1.05)
        ax.grid(alpha=0.3)
        ax.xaxis.set_major_formatter(thousands())
        ax.tick_params(labelsize=7)
        ax.legend(fontsize=6, loc="upper left")
    _save_grid(fig, axes, key, title, path)


def plot_runs_grid(
    runs: Mapping[str, Sequence[RunCurve]], path: Path, key: str = "eval/success", title: str = ""
) -> None:
    """One panel per label, one line per seed: many variants of a method stay readable. A
    dashed line marks where the reward starts to be used (after seed and pre-training steps)."""
    labels = [label for label, curves in runs.items() if curves]
    columns = min(4, max(len(labels), 1))
    rows = (len(labels) + columns - 1) // columns or 1
    plt = pyplot()
    fig, axes = plt.subplots(
        rows, columns, figsize=(3.4 * columns, 2.3 * rows), squeeze=False, sharex=True, sharey=True
    )
    for ax in axes.flat[len(labels) :]:
        ax.axis("off")
    for ax, label in zip(axes.flat, labels, strict=False):
        for curve in runs[label]:
            points = curve.series.get(key, [])
            if points:
                steps, values = zip(*points, strict=True)
                ax.plot(steps, values, lw=1.2, drawstyle="steps-post", label=curve.name)
            if curve.learning_from is not None:
                ax.axvline(curve.learning_from, color="grey", ls="--", lw=0.8)
        ax.set_title(label, fontsize=8)
        ax.grid(alpha=0.3)
        if len(runs[label]) > 1:
            ax.legend(fontsize=6, loc="lower right")
    for index, ax in enumerate(axes.flat[: len(labels)]):
        ax.xaxis.set_major_formatter(thousands())
        ax.tick_params(labelsize=7)
        if index + columns >= len(labels):  # nothing drawn below: this panel shows the axis
            ax.tick_params(labelbottom=True)
            ax.set_xlabel("environment step", fontsize=8)
    _save_grid(fig, axes, key, title, path)


def _save_grid(fig: Any, axes: Any, key: str, title: str, path: Path) -> None:
    """Label the grid's left column and write the figure."""
    for ax in axes[:, 0]:
        ax.set_ylabel(key, fontsize=8)
    if title:
        fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt = pyplot()
    plt.close(fig)


def _wrap(label: str, width: int) -> str:
    """A long label (a method and its differing settings) over several lines."""
    return textwrap.fill(label, width, break_on_hyphens=False)


def plot_curves_against(
    runs: Mapping[str, Sequence[RunCurve]],
    path: Path,
    xlabel: str,
    key: str = "eval/success",
    title: str = "",
    ylim: tuple[float, float] | None = (-0.05, 1.05),
) -> None:
    """One panel, one line per label: the mean over seeds of ``key`` and its 95% bootstrap
    band, against the curves' first coordinate (environment steps, VLM queries). The legend
    sits below the panel, long labels wrapped, so that it covers no curve."""
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(7, 4))
    for label, curves in runs.items():
        _draw_mean_band(ax, _wrap(label, 90), curves, key)
    ax.set_xlabel(xlabel)
    ax.set_ylabel(key)
    if ylim is not None:
        ax.set_ylim(*ylim)
    ax.grid(alpha=0.3)
    if ax.get_legend_handles_labels()[0]:
        ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(0, -0.15), frameon=False)
    if title:
        ax.set_title(title, fontsize=10)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110, bbox_inches="tight")
    plt.close(fig)


def plot_interval_estimates(
    estimates: Mapping[str, Mapping[str, tuple[float, float, float]]],
    path: Path,
    xlabel: str = "final success",
    title: str = "",
) -> None:
    """rliable's interval-estimate figure: a panel per statistic (e.g. mean, IQM), a row per
    label, the point estimate and its confidence interval. ``estimates`` is
    {label: {statistic: (estimate, low, high)}}."""
    labels = [_wrap(label, 50) for label in estimates]
    statistics = list(dict.fromkeys(s for by_stat in estimates.values() for s in by_stat))
    height = 0.2 * sum(label.count("\n") + 1 for label in labels) + 0.25 * len(labels) + 1.2
    plt = pyplot()
    fig, axes = plt.subplots(
        1,
        max(len(statistics), 1),
        figsize=(3.2 * max(len(statistics), 1), height),
        squeeze=False,
        sharey=True,
    )
    rows = np.arange(len(labels))
    for ax, statistic in zip(axes[0], statistics, strict=False):
        for row, by_stat in zip(rows, estimates.values(), strict=True):
            if statistic not in by_stat:
                continue
            estimate, low, high = by_stat[statistic]
            ax.plot([low, high], [row, row], lw=6, alpha=0.35, color=f"C{row % 10}")
            ax.plot([estimate], [row], "|", ms=14, mew=2, color=f"C{row % 10}")
        ax.set_title(statistic, fontsize=9)
        ax.set_xlabel(xlabel, fontsize=8)
        ax.set_xlim(-0.05, 1.05)
        ax.grid(alpha=0.3, axis="x")
        ax.tick_params(labelsize=7)
    axes[0, 0].set_yticks(rows, labels, fontsize=7)
    axes[0, 0].set_ylim(-0.6, len(labels) - 0.4)
    axes[0, 0].invert_yaxis()
    if title:
        fig.suptitle(title, fontsize=10)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110, bbox_inches="tight")
    plt.close(fig)
