"""Run directories found on disk, loaded, and grouped by the configuration they learned with.

A run directory (see `goalladder.runs`) is a folder holding ``config.json`` and
``metrics.jsonl``. Runs are grouped by the settings that decide what they learn (see
`goalladder.learned`: the resolved configuration minus the seed and the settings that only
change how a run is carried out). Seeds of one group are averaged; runs of two groups never
are.
"""

from __future__ import annotations

import functools
import json
import os
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from goalladder.learned import learned_config, shown

UNSET = "unset"  # a field missing from a config.json, in labels


class ReportError(Exception):
    """The report cannot be made from these paths (one-line message)."""


@dataclass(frozen=True)
class Run:
    """One run directory's files, as read."""

    path: Path
    config: dict[str, Any]
    rows: list[dict[str, Any]]
    summary: dict[str, Any] | None
    commit: str | None

    @property
    def task(self) -> str:
        return str(self.config.get("env", {}).get("name", "unknown"))

    @property
    def method(self) -> str:
        return str(self.config.get("method", "unknown"))

    @property
    def seed(self) -> int:
        return int(self.config.get("seed", 0))


@dataclass
class Group:
    """The runs of one configuration (its seeds), and its label among the other groups."""

    key: str
    config: dict[str, Any]
    runs: list[Run]
    label: str = ""

    @property
    def task(self) -> str:
        return self.runs[0].task

    @property
    def method(self) -> str:
        return self.runs[0].method

    @property
    def commits(self) -> list[str]:
        return sorted({run.commit for run in self.runs if run.commit})


def is_run_dir(path: Path) -> bool:
    return (path / "config.json").is_file() and (path / "metrics.jsonl").is_file()


def find_run_dirs(paths: Iterable[Path]) -> list[Path]:
    """The run directories among ``paths`` and below them, sorted, each once (however it
    was spelt)."""
    found: dict[Path, Path] = {}  # resolved: as found
    for path in paths:
        if not path.exists():
            raise ReportError(f"no such file or directory: {path}")
        if not path.is_dir():
            raise ReportError(f"not a directory: {path}")
        if is_run_dir(path):
            found.setdefault(path.resolve(), path)
            continue
        for root, dirs, files in os.walk(path, onerror=_raise):
            if "config.json" in files and "metrics.jsonl" in files:
                found.setdefault(Path(root).resolve(), Path(root))
                dirs[:] = []  # a run's own folders (tb/, goals/) hold no runs
            else:
                dirs[:] = sorted(d for d in dirs if not d.startswith("."))
    return sorted(found.values())


def _raise(error: OSError) -> None:
    raise ReportError(f"cannot read {error.filename}: {error.strerror}")


def _read_json(path: Path) -> Any:
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError) as error:
        raise ReportError(f"cannot read {path}: {error}") from error


def read_rows(path: Path) -> list[dict[str, Any]]:
    """metrics.jsonl's rows by step. A last line cut short (a run still writing it) is left
    out; any other line that is not a JSON object with a step is an error."""
    try:
        lines = [line for line in path.read_text().splitlines() if line.strip()]
    except OSError as error:
        raise ReportError(f"cannot read {path}: {error.strerror}") from error
    rows = []
    for number, line in enumerate(lines, 1):
        try:
            row = json.loads(line)
            rows.append({**row, "step": int(row["step"])})
        except (ValueError, KeyError, TypeError) as error:
            if number < len(lines):
                raise ReportError(f"{path}, line {number}: not a metrics row ({error})") from error
    return sorted(rows, key=lambda row: row["step"])


def load_run(path: Path) -> Run:
    config = _read_json(path / "config.json")
    if not isinstance(config, dict):
        raise ReportError(f"cannot read {path / 'config.json'}: not a JSON object")
    summary_path, meta_path = path / "summary.json", path / "meta.json"
    summary = _read_json(summary_path) if summary_path.exists() else None
    meta = _read_json(meta_path) if meta_path.exists() else {}
    return Run(path, config, read_rows(path / "metrics.jsonl"), summary, meta.get("git_commit"))


def group_key(config: Mapping[str, Any]) -> str:
    """Equal for two runs exactly when they differ only in seed and ignored fields
    (`goalladder.learned.IGNORED`)."""
    return json.dumps(learned_config(config), sort_keys=True, default=str)


@functools.cache
def _preset_defaults(task: str, method: str, preset: str) -> dict[str, Any] | None:
    from goalladder.errors import ConfigError
    from goalladder.methods import default_config
    from goalladder.runs import to_jsonable

    try:
        return learned_config(to_jsonable(default_config(task, method, preset)))
    except (ConfigError, KeyError, ValueError):  # a task or method this version lacks
        return None


def across_tasks(fields: Mapping[str, Any]) -> dict[str, Any]:
    """A configuration's fields as it is carried from task to task: the method, the preset,
    and the fields set apart from the preset's value for the task (a preset sizes its runs
    and networks by the task's suite, and the teacher's scale is the task's)."""
    method, preset = str(fields.get("method")), str(fields.get("preset"))
    base = _preset_defaults(str(fields.get("env.name")), method, preset)
    kept = {
        name: value
        for name, value in fields.items()
        if name != "env.name" and (base is None or shown(base.get(name, UNSET)) != shown(value))
    }
    return {"method": method, "preset": preset, **kept}


def method_key(config: Mapping[str, Any]) -> str:
    """A group's key without its task: equal for one configuration run on several tasks."""
    return json.dumps(across_tasks(learned_config(config)), sort_keys=True, default=str)


def diff_labels(base: str, configs: Sequence[Mapping[str, Any]]) -> list[str]:
    """``base`` for each of ``configs`` (flat), followed by its values of the fields in which
    they differ: ``goalladder[goalladder.buffer_capacity=25]``."""
    names = sorted({name for config in configs for name in config})
    differing = [n for n in names if len({shown(c.get(n, UNSET)) for c in configs}) > 1]
    if not differing:
        return [base] * len(configs)
    return [
        f"{base}[{', '.join(f'{n}={shown(c.get(n, UNSET))}' for n in differing)}]" for c in configs
    ]


def group_runs(runs: Iterable[Run]) -> list[Group]:
    """Runs by `group_key`, seeds sorted; labelled against the groups of the same task and
    method; ordered by task, method and label."""
    groups: dict[str, Group] = {}
    for run in runs:
        key = group_key(run.config)
        if key not in groups:
            groups[key] = Group(key, learned_config(run.config), [])
        groups[key].runs.append(run)
    by_task_method: dict[tuple[str, str], list[Group]] = {}
    for group in groups.values():
        group.runs.sort(key=lambda run: (run.seed, str(run.path)))
        by_task_method.setdefault((group.task, group.method), []).append(group)
    for (_, method), family in by_task_method.items():
        family.sort(key=lambda g: g.key)
        for group, label in zip(
            family, diff_labels(method, [g.config for g in family]), strict=True
        ):
            group.label = label
    return sorted(groups.values(), key=lambda g: (g.task, g.method, g.label))


def method_labels(groups: Sequence[Group]) -> dict[str, str]:
    """Each group's label across tasks (keyed by group key): the method, and the fields in
    which configurations of that method differ other than the task. Groups of several tasks
    with one method label ran one configuration, and are aggregated together."""
    by_method: dict[str, dict[str, Group]] = {}
    for group in groups:
        by_method.setdefault(group.method, {})[method_key(group.runs[0].config)] = group
    label_of_key: dict[str, str] = {}
    for method, family in by_method.items():
        keys = sorted(family)
        # The fields some configuration sets apart from its preset, with each one's value.
        names = {name for key in keys for name in across_tasks(family[key].config)}
        configs = [{n: family[k].config.get(n, UNSET) for n in sorted(names)} for k in keys]
        label_of_key.update(zip(keys, diff_labels(method, configs), strict=True))
    return {group.key: label_of_key[method_key(group.runs[0].config)] for group in groups}


def collect(paths: Iterable[Path]) -> list[Group]:
    """The groups of the runs found under ``paths``; ReportError when there are none."""
    paths = list(paths)
    run_dirs = find_run_dirs(paths)
    if not run_dirs:
        where = ", ".join(str(p) for p in paths) or "(no paths given)"
        raise ReportError(f"no run directories (config.json and metrics.jsonl) under {where}")
    return group_runs(load_run(path) for path in run_dirs)
