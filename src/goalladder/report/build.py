"""``goalladder report``: run directories in; plots, tables and one report.md out.

    goalladder report runs/bench --out report [--threshold 0.9]

Writes into ``--out``: ``success_<task>.png`` (success against environment steps, a line per
configuration with its seeds' 95% bootstrap band), ``success_vs_queries_<task>.png`` (the
same against VLM queries, configurations that ask a judge), ``aggregate.png`` (mean and IQM
of final success across tasks), copies of the runs' goal pictures under ``goals/``,
``report.md`` (the tables; the pictures by relative links, readable on GitHub) and
``report.json`` (every number, each group's configuration and commits).
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import re
import shutil
import sys
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import tyro

from goalladder.learned import IGNORED
from goalladder.report.aggregate import (
    GroupStats,
    Interval,
    MethodAggregate,
    RunStats,
    Spread,
    aggregate_methods,
    evaluations,
    group_stats,
    run_stats,
)
from goalladder.report.collect import Group, ReportError, collect, method_labels
from goalladder.report.plots import (
    RunCurve,
    learning_start,
    plot_curves_against,
    plot_interval_estimates,
)

GOAL_PICTURES = ("targets", "ratings")
GoalPictures = tuple[str, int, dict[str, str]]  # label, seed, {picture: path in the report}


@dataclass
class ReportArgs:
    paths: tyro.conf.Positional[list[Path]]
    """Run directories, or folders searched for them."""
    out: Path
    """Folder the report is written to (created; files of an earlier report are replaced)."""
    threshold: float = 0.9
    """Evaluation success that counts as solving the task (steps, queries, wall time to it)."""


@dataclass
class Entry:
    """A group and its numbers."""

    group: Group
    method_label: str
    runs: list[RunStats]
    stats: GroupStats


def main(argv: list[str]) -> int:
    from goalladder.cli import fail, flag_value, parse_dataclass

    if flag_value(argv, "--out") is None and not {"-h", "--help"} & set(argv):
        fail("--out DIR is required (the folder the report is written to)")
    default = ReportArgs(paths=tyro.MISSING, out=tyro.MISSING)
    args = parse_dataclass(ReportArgs, default, argv, "goalladder report")
    try:
        path = write_report(args.paths, args.out, args.threshold)
    except (ReportError, OSError) as error:
        print(f"goalladder: error: {error}", file=sys.stderr)
        return 2
    print(path)
    return 0


def write_report(paths: list[Path], out: Path, threshold: float = 0.9) -> Path:
    """Read the run directories under ``paths``, write the report into ``out``; returns the
    path of report.md."""
    groups = collect(paths)
    labels = method_labels(groups)
    entries = []
    for group in groups:
        stats = [run_stats(run.config, run.rows, threshold) for run in group.runs]
        entries.append(Entry(group, labels[group.key], stats, group_stats(stats)))
    out.mkdir(parents=True, exist_ok=True)
    tasks = sorted({entry.group.task for entry in entries})
    pictures = {
        task: _plot_task(task, [e for e in entries if e.group.task == task], out) for task in tasks
    }
    aggregates = _aggregate(entries)
    if aggregates:
        plot_interval_estimates(
            {a.label: {"mean": _triple(a.mean), "IQM": _triple(a.iqm)} for a in aggregates},
            out / "aggregate.png",
            title="final success across tasks (95% stratified bootstrap CIs)",
        )
    goals = _copy_goal_pictures(entries, out)
    markdown = _markdown(paths, entries, aggregates, pictures, goals, threshold)
    (out / "report.md").write_text(markdown)
    (out / "report.json").write_text(
        json.dumps(_json(paths, entries, aggregates, threshold), indent=2, default=str) + "\n"
    )
    return out / "report.md"


def slug(text: str, limit: int = 80) -> str:
    """A file-name part of ``text``: letters, digits, '.', '-' and '_' only; a long one cut,
    with a hash of the whole so that two long labels still name two files."""
    name = re.sub(r"[^A-Za-z0-9.-]+", "_", text).strip("_") or "_"
    if len(name) <= limit:
        return name
    return f"{name[: limit - 9]}-{hashlib.sha1(text.encode()).hexdigest()[:8]}"


def _plot_task(task: str, entries: list[Entry], out: Path) -> list[str]:
    """The task's figures; returns their file names."""
    by_steps, by_queries = {}, {}
    for entry in entries:
        steps, queries = [], []
        for run in entry.group.runs:
            evals = evaluations(run.config, run.rows)
            name, start = f"seed{run.seed}", learning_start(run.config)
            steps.append(
                RunCurve(name, {"eval/success": [(e.step, e.success) for e in evals]}, start)
            )
            asked = [(int(e.queries), e.success) for e in evals if e.queries is not None]
            if asked:
                queries.append(RunCurve(name, {"eval/success": asked}, None))
        by_steps[entry.group.label] = steps
        if queries:
            by_queries[entry.group.label] = queries
    names = [f"success_{slug(task)}.png"]
    band = "mean over seeds, 95% bootstrap band"
    plot_curves_against(
        by_steps, out / names[0], "environment step", title=f"{task}: evaluation success ({band})"
    )
    if by_queries:
        names.append(f"success_vs_queries_{slug(task)}.png")
        plot_curves_against(
            by_queries, out / names[1], "VLM queries", title=f"{task}: success by queries ({band})"
        )
    return names


def _aggregate(entries: list[Entry]) -> list[MethodAggregate]:
    final: dict[str, dict[str, list[float]]] = {}
    for entry in entries:
        scores = [r.final for r in entry.runs if r.final is not None]
        final.setdefault(entry.method_label, {}).setdefault(entry.group.task, []).extend(scores)
    return sorted(aggregate_methods(final), key=lambda a: a.label)


def _triple(interval: Interval) -> tuple[float, float, float]:
    return interval.estimate, interval.low, interval.high


def _copy_goal_pictures(entries: list[Entry], out: Path) -> dict[str, list[GoalPictures]]:
    """Each run's goal pictures as goals/<task>_<label>_seed<k>_<picture>.png; per task,
    (label, seed, {picture: relative path}) of the runs that have any."""
    copied: dict[str, list[GoalPictures]] = {}
    used: set[str] = set()
    for entry in entries:
        group = entry.group
        for run in group.runs:
            stem = f"{slug(group.task)}_{slug(group.label)}_seed{run.seed}"
            while stem in used:  # two runs of one seed in a group: keep both
                stem += "_"
            found = {}
            for picture in GOAL_PICTURES:
                source = run.path / "goals" / f"{picture}.png"
                if source.is_file():
                    name = f"goals/{stem}_{picture}.png"
                    (out / "goals").mkdir(exist_ok=True)
                    shutil.copyfile(source, out / name)
                    found[picture] = name
            if found:
                used.add(stem)
                copied.setdefault(group.task, []).append((group.label, run.seed, found))
    return copied


# -- report.md ---------------------------------------------------------------------------------


def _cell(text: str) -> str:
    """A table cell's code span (pipes would end the cell)."""
    return "`" + text.replace("|", "\\|") + "`"


def _number(value: float | None, spec: str = ".2f") -> str:
    return "-" if value is None else format(value, spec)


def _spread(s: Spread, spec: str = ".2f") -> str:
    if s.mean is None or s.std is None:
        return "-"
    return format(s.mean, spec) + (f" ± {format(s.std, spec)}" if s.n > 1 else "")


def _duration(seconds: float | None) -> str:
    if seconds is None:
        return "-"
    if seconds < 120:
        return f"{seconds:.0f} s"
    return f"{seconds / 60:.0f} min" if seconds < 7200 else f"{seconds / 3600:.1f} h"


def _steps(entry: Entry) -> str:
    reached = sorted(r.steps for r in entry.runs)
    text = f"{reached[0]:,}" if reached[0] == reached[-1] else f"{reached[0]:,}–{reached[-1]:,}"
    planned = int(entry.group.runs[0].config.get("steps", reached[-1]))
    return text if reached[0] >= planned else f"{text} of {planned:,}"


def _markdown(
    paths: Sequence[Path],
    entries: list[Entry],
    aggregates: list[MethodAggregate],
    pictures: dict[str, list[str]],
    goals: dict[str, list[GoalPictures]],
    threshold: float,
) -> str:
    runs = sum(len(e.runs) for e in entries)
    lines = [
        "# Results",
        "",
        f"{runs} run{'s' * (runs != 1)} in {len(entries)} configuration"
        f"{'s' * (len(entries) != 1)} over {len(pictures)} task{'s' * (len(pictures) != 1)}, "
        f"read from {', '.join(f'`{p}`' for p in paths)} by `goalladder report`. "
        "Seeds are averaged only within one configuration; a label lists the fields in which "
        "configurations of the same method differ. Numbers are mean ± std over seeds.",
        "",
    ]
    if aggregates:
        lines += [
            "## Across tasks",
            "",
            "![final success across tasks](aggregate.png)",
            "",
            "| method | tasks | runs | mean final success [95% CI] | IQM [95% CI] |",
            "|---|---|---|---|---|",
        ]
        for a in aggregates:
            lines.append(
                f"| {_cell(a.label)} | {a.tasks} | {a.runs} "
                f"| {a.mean.estimate:.2f} [{a.mean.low:.2f}, {a.mean.high:.2f}] "
                f"| {a.iqm.estimate:.2f} [{a.iqm.low:.2f}, {a.iqm.high:.2f}] |"
            )
        lines += [""]
    lines += [
        "## Per task",
        "",
        f"| task | method | seeds | steps | final success | average success | max success "
        f"| reached {threshold:g} | steps to first | queries to first | wall to first "
        "| queries | wall time |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for e in entries:
        s = e.stats
        lines.append(
            f"| {e.group.task} | {_cell(e.group.label)} | {s.seeds} | {_steps(e)} "
            f"| {_spread(s.final)} | {_spread(s.average)} | {_spread(s.max)} "
            f"| {s.reached}/{s.seeds} | {_spread(s.first_step, ',.0f')} "
            f"| {_spread(s.queries_at_first, ',.0f')} | {_duration(s.wall_s_at_first.mean)} "
            f"| {_spread(s.queries, ',.0f')} | {_duration(s.wall_s.mean)} |"
        )
    for task in sorted(pictures):
        lines += ["", f"## {task}", ""]
        lines += [f"![{name.removesuffix('.png')}]({name})" for name in pictures[task]]
        lines += _run_table([e for e in entries if e.group.task == task])
        if task in goals:
            lines += ["", "Goal pictures (the target over training, the candidates' ratings):", ""]
            for label, seed, found in goals[task]:
                links = ", ".join(f"[{p}]({path})" for p, path in found.items())
                lines.append(f"- {_cell(label)} seed {seed}: {links}")
    lines += ["", "## Configurations", ""]
    for e in entries:
        lines.append(
            f"- {e.group.task} {_cell(e.group.label)}: seeds "
            f"{', '.join(str(run.seed) for run in e.group.runs)}; commits "
            f"{', '.join(f'`{c[:10]}`' for c in e.group.commits) or 'unknown'}; "
            f"{', '.join(f'`{run.path}`' for run in e.group.runs)}"
        )
    lines += ["", *_definitions(threshold)]
    return "\n".join(lines) + "\n"


def _run_table(entries: list[Entry]) -> list[str]:
    lines = [
        "",
        "<details><summary>every run</summary>",
        "",
        "| method | seed | evaluations | final | average | max | first success "
        "| steps | wall time | commit |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for e in entries:
        for run, r in zip(e.group.runs, e.runs, strict=True):
            first = "-" if r.first_step is None else f"{r.first_step:,}"
            lines.append(
                f"| {_cell(e.group.label)} | {run.seed} | {r.evaluations} | {_number(r.final)} "
                f"| {_number(r.average)} | {_number(r.max)} | {first} | {r.steps:,} "
                f"| {_duration(r.wall_s)} | `{(run.commit or '-')[:10]}` |"
            )
    return [*lines, "", "</details>"]


def _definitions(threshold: float) -> list[str]:
    return [
        "## Definitions",
        "",
        "- *final success*: a run's mean of its last 3 evaluations (fewer if it has fewer).",
        "- *average* and *max success*: over the evaluations after the seed and pre-training "
        "steps (success before the reward is used is not learned).",
        f"- *first*: the first evaluation after them with success ≥ {threshold:g}; its steps, "
        "VLM queries and wall time are averaged over the seeds that reached it.",
        "- *wall time*: the logged intervals' steps over their measured steps/s (evaluations "
        "included).",
        "- *across tasks*: mean and interquartile mean (IQM) of all runs' final success; 95% "
        "percentile intervals of a stratified bootstrap (seeds resampled within each task, "
        "2000 resamples, fixed seed).",
        "- runs are grouped by their config.json less the seed and the fields that do not "
        f"change what is learned: {', '.join(f'`{n}`' for n in sorted(IGNORED - {'seed'}))}.",
        "- *steps* `a of b`: the runs logged up to `a` of the `b` steps they were set to run.",
    ]


# -- report.json -------------------------------------------------------------------------------


def _json(
    paths: Sequence[Path], entries: list[Entry], aggregates: list[MethodAggregate], threshold: float
) -> dict[str, Any]:
    return {
        "paths": [str(p) for p in paths],
        "threshold": threshold,
        "ignored_config_fields": sorted(IGNORED),
        "groups": [
            {
                "task": e.group.task,
                "method": e.group.method,
                "label": e.group.label,
                "method_label": e.method_label,
                "commits": e.group.commits,
                "config": e.group.config,
                "stats": dataclasses.asdict(e.stats),
                "runs": [
                    {
                        "path": str(run.path),
                        "seed": run.seed,
                        "commit": run.commit,
                        "stats": dataclasses.asdict(r),
                        "evaluations": [
                            dataclasses.astuple(x) for x in evaluations(run.config, run.rows)
                        ],
                        "summary": run.summary,
                    }
                    for run, r in zip(e.group.runs, e.runs, strict=True)
                ],
            }
            for e in entries
        ],
        "aggregate": [dataclasses.asdict(a) for a in aggregates],
    }
