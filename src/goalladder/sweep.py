"""`goalladder sweep EXPERIMENT.toml`: the grid of an experiment file
(`goalladder.experiment`) trained on a local pool or on Ray.

Each run is trained by the ``goalladder train`` command in a child process, in its own run
directory. So a rerun of the sweep skips finished runs and resumes interrupted ones, a killed
sweep loses only the steps since each run's last checkpoint (a child dies with its sweep),
and a failing run is reported with its error without stopping the others. SIGTERM or Ctrl-C
stops a local sweep as it stops a run: its running runs stop at the end of their episode,
checkpointed, and no new one starts (a second signal stops them at once); the rerun resumes
where each stopped.
"""

from __future__ import annotations

import contextlib
import ctypes
import os
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from typing import Literal

from tqdm import tqdm

from goalladder.config import usable_cores
from goalladder.errors import ConfigError
from goalladder.experiment import Experiment, RunSpec, requested_steps, run_status
from goalladder.runs import last_checkpoint_step
from goalladder.stopping import SweepStop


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
