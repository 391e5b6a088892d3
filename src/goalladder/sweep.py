"""`goalladder sweep EXPERIMENT.toml`: a grid of ordinary runs, on a local pool or on Ray.

An experiment file names tasks x methods x variants x seeds, the preset, and overrides of any
config field (written as the command line's flags, without the dashes)::

    name = "smoke"
    runs_root = "runs/sweeps/smoke"     # relative to the experiment file's folder's parent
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

Each run is an ordinary run directory, ``<runs_root>/<task>/<method>[-<variant>]/seed<k>``,
trained by the ``goalladder train`` command in a child process. So a rerun of the sweep
skips finished runs and resumes interrupted ones, a killed sweep loses only the steps since
each run's last checkpoint (a child dies with its sweep), and a failing run is reported with
its error without stopping the others. SIGTERM or Ctrl-C stops a local sweep as it stops a
run: its running runs stop at the end of their episode, checkpointed, and no new one starts
(a second signal stops them at once); the rerun resumes where each stopped.
"""

from __future__ import annotations

import contextlib
import ctypes
import functools
import io
import json
import os
import signal
import subprocess
import sys
import threading
import time
import tomllib
from collections.abc import Callable, Iterable
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

from tqdm import tqdm

from goalladder.config import usable_cores
from goalladder.errors import ConfigError
from goalladder.runs import has_checkpoint, last_checkpoint_step
from goalladder.stopping import SweepStop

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
    def label(self) -> str:
        method = self.method if self.variant is None else f"{self.method}-{self.variant}"
        return f"{self.task}/{method}/seed{self.seed}"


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
                    folder = method if variant is None else f"{method}-{variant}"
                    for seed in self.seeds:
                        run_dir = self.runs_root / task / folder / f"seed{seed}"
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
    """{"sac.batch-size": 128, "fresh": true} -> ["--sac.batch-size", "128", "--fresh"]."""
    flags: list[str] = []
    for key, value in overrides.items():
        name = "--" + key.lstrip("-").replace("_", "-")
        if value is True:
            flags.append(name)
        elif value is False:
            flags.append(name.replace("--", "--no-", 1))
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
    from goalladder.runner import validate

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


def train_command(run: RunSpec, torch_threads: int) -> list[str]:
    return [
        # The backend's thread count first: a --torch-threads in the experiment wins.
        sys.executable, "-m", "goalladder.cli", "train", "--torch-threads", str(torch_threads),
        *run.argv, "--no-progress-bar",
    ]  # fmt: skip


def _die_with_parent() -> None:
    """In the child: be killed when the sweep dies (Linux), so a killed sweep leaves no
    trainer running that a rerun would race with."""
    with contextlib.suppress(OSError):
        ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, signal.SIGKILL)  # PR_SET_PDEATHSIG


@dataclass(frozen=True)
class RunOutcome:
    """How one run of a sweep ended: ``done``, ``stopped`` (the sweep's stop cut it short or
    kept it from starting: a rerun resumes it) or ``failed``, with a one-line message."""

    status: Literal["done", "stopped", "failed"]
    message: str = ""


def run_one(run: RunSpec, torch_threads: int, stop: SweepStop | None = None) -> RunOutcome:
    """Train one run in a child process; its output goes to RUN_DIR/sweep.log. A failure's
    message is the last line the run wrote."""
    run.run_dir.mkdir(parents=True, exist_ok=True)
    env = {**os.environ, "OMP_NUM_THREADS": str(torch_threads)}
    stop = stop if stop is not None else SweepStop()  # a Ray task: Ray stops its workers
    with open(run.run_dir / "sweep.log", "ab") as log:
        child = stop.start(
            train_command(run, torch_threads),
            stdout=log,
            stderr=subprocess.STDOUT,
            env=env,
            preexec_fn=_die_with_parent if sys.platform == "linux" else None,
        )
        if child is None:
            return RunOutcome("stopped", "stopped before it started")
        try:
            returncode = child.wait()
        finally:
            stop.done(child)
    if returncode == 0:
        if run_status(run) == "done":
            return RunOutcome("done")
        kept = last_checkpoint_step(run.run_dir) or 0
        return RunOutcome("stopped", f"stopped at step {kept:,} of {requested_steps(run):,}")
    lines = (run.run_dir / "sweep.log").read_text(errors="replace").strip().splitlines()
    last = lines[-1] if lines else ""
    return RunOutcome("failed", f"exit {returncode}: {last}")


@dataclass
class SweepResult:
    done: list[RunSpec] = field(default_factory=list)
    skipped: list[RunSpec] = field(default_factory=list)
    failed: dict[str, str] = field(default_factory=dict)  # label -> error
    stopped: list[RunSpec] = field(default_factory=list)  # cut short or not started: rerun


class Progress:
    """A bar over runs: done / running / failed and the ETA."""

    def __init__(self, total: int, enabled: bool) -> None:
        self.bar = tqdm(total=total, unit="run", disable=not enabled, dynamic_ncols=True)
        self.running = self.failed = 0
        self._lock = threading.Lock()  # workers report from their own threads

    def start(self) -> None:
        with self._lock:
            self.running += 1
            self._show()

    def finish(self, outcome: RunOutcome) -> None:
        with self._lock:
            self.running -= 1
            self.failed += outcome.status == "failed"
            self.bar.update()
            self._show()

    def _show(self) -> None:
        self.bar.set_postfix(running=self.running, failed=self.failed)

    def close(self) -> None:
        self.bar.close()


def sweep_local(runs: list[RunSpec], workers: int, progress: Progress) -> dict[str, RunOutcome]:
    """A pool of ``workers`` child processes; each gets cores // workers torch threads, so
    the workers never oversubscribe the machine."""
    threads = max(1, usable_cores() // workers)
    outcomes: dict[str, RunOutcome] = {}
    stop = SweepStop()

    def work(run: RunSpec) -> None:
        progress.start()
        try:
            outcomes[run.label] = run_one(run, threads, stop)
        except Exception as error:  # a run's failure never stops the others
            outcomes[run.label] = RunOutcome("failed", f"{type(error).__name__}: {error}")
        progress.finish(outcomes[run.label])

    stop.install()
    try:
        with ThreadPoolExecutor(max_workers=workers) as pool:
            list(pool.map(work, runs))
    finally:
        stop.restore()
    return outcomes


def sweep_ray(
    runs: list[RunSpec],
    address: str | None,
    cpus_per_run: float,
    gpus_per_run: float,
    progress: Progress,
) -> dict[str, RunOutcome]:
    """One Ray task per run, with its CPU/GPU resources, so a cluster runs the grid. The
    run directories must be on storage every node sees (the runs root)."""
    try:
        import ray
    except ImportError:
        raise ConfigError("--backend ray needs ray: pip install 'goalladder[ray]'") from None
    started_here = not ray.is_initialized()
    if started_here:
        ray.init(address=address, include_dashboard=False, log_to_driver=False)
    threads = max(1, int(cpus_per_run))
    remote = ray.remote(num_cpus=cpus_per_run, num_gpus=gpus_per_run, max_retries=0)(run_one)
    pending = {}
    for run in runs:
        pending[remote.remote(run, threads)] = run
        progress.start()
    outcomes: dict[str, RunOutcome] = {}
    try:
        while pending:
            ready, _ = ray.wait(list(pending), num_returns=1)
            run = pending.pop(ready[0])
            try:
                outcomes[run.label] = ray.get(ready[0])
            except Exception as error:
                message = f"{type(error).__name__}: {str(error).splitlines()[0]}"
                outcomes[run.label] = RunOutcome("failed", message)
            progress.finish(outcomes[run.label])
    finally:
        if started_here:
            ray.shutdown()
    return outcomes


def run_sweep(
    experiment: Experiment,
    *,
    backend: Literal["local", "ray"] = "local",
    workers: int = 1,
    address: str | None = None,
    progress: bool = True,
    echo: Callable[[str], None] = print,
) -> SweepResult:
    runs = experiment.runs()
    result = SweepResult()
    todo: list[RunSpec] = []
    for run in runs:
        (result.skipped if run_status(run) == "done" else todo).append(run)
    echo(
        f"sweep {experiment.name}: {len(runs)} runs, {len(result.skipped)} done already, "
        f"{len(todo)} to run ({backend})"
    )
    bar = Progress(len(todo), progress)
    start = time.perf_counter()
    try:
        if backend == "ray":
            outcomes = sweep_ray(
                todo, address, experiment.cpus_per_run, experiment.gpus_per_run, bar
            )
        else:
            outcomes = sweep_local(todo, workers, bar)
    finally:
        bar.close()
    for run in todo:
        outcome = outcomes.get(run.label, RunOutcome("failed", "not run"))
        if outcome.status == "done":
            result.done.append(run)
        elif outcome.status == "stopped":
            result.stopped.append(run)
            echo(f"  {outcome.message}: {run.label}")
        else:
            result.failed[run.label] = outcome.message
    stopped = f", {len(result.stopped)} stopped (rerun to resume)" if result.stopped else ""
    echo(
        f"sweep {experiment.name}: {len(result.done)} finished, {len(result.skipped)} skipped, "
        f"{len(result.failed)} failed{stopped} in {time.perf_counter() - start:.0f} s"
    )
    for label, error in result.failed.items():
        echo(f"  failed {label}: {error}")
    return result
