"""An experiment file: a grid of ordinary runs (tasks x methods x variants x seeds), read,
checked and described; `goalladder.sweep` runs it.

The file names the preset and overrides of any config field (written as the command line's
flags, without the dashes)::

    name = "smoke"
    runs_root = "runs/sweeps/smoke"     # a relative path is taken from the current folder
    tasks = ["cartpole", "mountaincar"]
    methods = ["goalladder", "oracle"]
    seeds = [0, 1]
    preset = "debug"
    [overrides]                         # every run
    steps = 600
    [method_overrides.goalladder]       # runs of one method
    "goalladder.buffer-capacity" = 10
    [[variants]]                        # optional: each variant is a copy of the grid
    name = "gamma5"
    overrides = { "goalladder.reward-gamma" = 5 }
    skip = ["cartpole/oracle"]          # optional: task/method pairs left out

Each run is an ordinary run directory, ``<runs_root>/<task>/<method>[-<variant>]/seed<k>``;
its status (done, partial, new) is read from that directory alone, so a rerun of the sweep
knows what is left.
"""

from __future__ import annotations

import contextlib
import functools
import io
import json
import tomllib
from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

from goalladder.errors import ConfigError
from goalladder.runs import has_checkpoint

Status = Literal["done", "partial", "new"]


@dataclass(frozen=True)
class RunSpec:
    task: str
    method: str
    variant: str | None
    seed: int
    run_dir: Path
    argv: tuple[str, ...]
    """The `goalladder train` arguments of this run (no thread count: the backend sets it)."""

    @property
    def folder(self) -> str:
        """The folder of this method and variant under the task's: ``<method>[-<variant>]``."""
        return run_folder(self.method, self.variant)

    @property
    def label(self) -> str:
        return f"{self.task}/{self.folder}/seed{self.seed}"


def run_folder(method: str, variant: str | None) -> str:
    return method if variant is None else f"{method}-{variant}"


@dataclass
class Experiment:
    name: str
    runs_root: Path
    tasks: list[str]
    methods: list[str]
    seeds: list[int]
    preset: str = "cpu"
    overrides: dict[str, Any] = field(default_factory=dict)
    method_overrides: dict[str, dict[str, Any]] = field(default_factory=dict)
    variants: list[tuple[str | None, dict[str, Any]]] = field(default_factory=lambda: [(None, {})])
    skip: list[str] = field(default_factory=list)
    """"task/method" pairs left out of the grid (e.g. RoboCLIP on the Gym tasks)."""
    cpus_per_run: float = 1.0
    gpus_per_run: float = 0.0

    def runs(self) -> list[RunSpec]:
        out = []
        for task in self.tasks:
            for method in self.methods:
                if f"{task}/{method}" in self.skip:
                    continue
                for variant, variant_overrides in self.variants:
                    folder = self.runs_root / task / run_folder(method, variant)
                    for seed in self.seeds:
                        run_dir = folder / f"seed{seed}"
                        flags = {
                            **self.overrides,
                            **self.method_overrides.get(method, {}),
                            **variant_overrides,
                        }
                        argv = [
                            "--env", task, "--method", method, "--preset", self.preset,
                            "--seed", str(seed), "--run-dir", str(run_dir),
                            *as_flags(flags),
                        ]  # fmt: skip
                        out.append(RunSpec(task, method, variant, seed, run_dir, tuple(argv)))
        return out


def as_flags(overrides: dict[str, Any]) -> list[str]:
    """{"sac.batch-size": 128, "fresh": true, "goalladder.metric-from-answers": false} ->
    ["--sac.batch-size", "128", "--fresh", "--goalladder.no-metric-from-answers"]."""
    flags: list[str] = []
    for key, value in overrides.items():
        name = "--" + key.lstrip("-").replace("_", "-")
        if value is True:
            flags.append(name)
        elif value is False:  # tyro's negation goes on the field, not its group
            group, dot, field = name[2:].rpartition(".")
            flags.append(f"--{group}{dot}no-{field}")
        elif isinstance(value, list):
            flags += [name, *(str(v) for v in value)]
        else:
            flags += [name, str(value)]
    return flags


def load_experiment(path: Path) -> Experiment:
    """Read and check an experiment file; every problem is one line (ConfigError)."""
    try:
        data = tomllib.loads(path.read_text())
    except FileNotFoundError:
        raise ConfigError(f"no experiment file {path}") from None
    except (OSError, tomllib.TOMLDecodeError) as error:
        raise ConfigError(f"cannot read {path}: {error}") from None
    known = {
        "name", "runs_root", "tasks", "methods", "seeds", "preset", "overrides",
        "method_overrides", "variants", "skip", "cpus_per_run", "gpus_per_run",
    }  # fmt: skip
    unknown = sorted(set(data) - known)
    if unknown:
        raise ConfigError(f"{path}: unknown keys {', '.join(unknown)}")
    for key in ("tasks", "methods", "seeds"):
        if not isinstance(data.get(key), list) or not data[key]:
            raise ConfigError(f"{path}: {key} must be a non-empty list")
    variants: list[tuple[str | None, dict[str, Any]]] = [
        (str(v["name"]), dict(v.get("overrides", {}))) for v in data.get("variants", [])
    ] or [(None, {})]
    # A relative runs root is taken from the folder the command runs in, as run dirs are.
    experiment = Experiment(
        name=str(data.get("name", path.stem)),
        runs_root=Path(data.get("runs_root", Path("runs") / "sweeps" / path.stem)),
        tasks=[str(t) for t in data["tasks"]],
        methods=[str(m) for m in data["methods"]],
        seeds=[int(s) for s in data["seeds"]],
        preset=str(data.get("preset", "cpu")),
        overrides=dict(data.get("overrides", {})),
        method_overrides={k: dict(v) for k, v in data.get("method_overrides", {}).items()},
        variants=variants,
        skip=[str(pair) for pair in data.get("skip", [])],
        cpus_per_run=float(data.get("cpus_per_run", 1.0)),
        gpus_per_run=float(data.get("gpus_per_run", 0.0)),
    )
    check_runs(experiment.runs())
    return experiment


def check_runs(runs: Iterable[RunSpec]) -> None:
    """Parse and validate every run's configuration before any compute (no judge probe)."""
    from goalladder.cli import train_config_from_argv
    from goalladder.preflight import validate

    for run in runs:
        captured = io.StringIO()
        try:
            with contextlib.redirect_stderr(captured):
                cfg = train_config_from_argv(list(run.argv))
            validate(cfg)
        except SystemExit:  # the parser's one line, without its "goalladder: error: "
            message = captured.getvalue().strip().splitlines()[-1:] or ["invalid options"]
            raise ConfigError(f"{run.label}: {message[0].split('error: ', 1)[-1]}") from None
        except ConfigError as error:
            raise ConfigError(f"{run.label}: {error}") from None


def requested_steps(run: RunSpec) -> int:
    """The steps the experiment asks of the run (its preset's, or its overrides')."""
    return _steps_of(run.argv)


@functools.cache
def _steps_of(argv: tuple[str, ...]) -> int:  # parsed once: run_status is polled
    from goalladder.cli import train_config_from_argv

    with contextlib.redirect_stderr(io.StringIO()):
        return int(train_config_from_argv(list(argv)).steps)


def run_status(run: RunSpec) -> Status:
    """done: trained as far as the experiment asks (a run finished at fewer steps, then asked
    for more, is partial: the rerun resumes it); partial: a checkpoint; new: nothing yet."""
    summary = run.run_dir / "summary.json"
    if summary.exists():
        try:
            done = json.loads(summary.read_text())["steps"]
        except (OSError, ValueError, KeyError):
            return "partial"
        if done >= requested_steps(run):
            return "done"
    return "partial" if has_checkpoint(run.run_dir) else "new"
