"""Fault injection: a ``goalladder`` command with one crash planted at a chosen moment, as the
OOM killer or a pulled plug would strike, or a diverging update. The chaos harness
(``benchmarks/chaos.py``, ``tests/test_chaos.py``) kills a run this way again and again and
checks that the reruns end exactly where an uninterrupted run does::

    python -m goalladder.faults kill:checkpoint:2 -- train --env cartpole --preset debug ...

A plan is ``WHAT:WHERE:N`` (the N-th such moment since the process started):

- ``kill:checkpoint:N`` SIGKILL half-way through writing the N-th checkpoint
- ``kill:log:N``        SIGKILL half-way through writing the N-th metrics line
- ``kill:judge:N``      SIGKILL once the N-th judge answer is paid for (cached, logged), before
  the run has used it
- ``kill:relabel:N``    SIGKILL inside the N-th relabelling of the replay
- ``kill:eval:N``       SIGKILL inside the N-th evaluation, half of its episodes run
- ``kill:time:S``       SIGKILL S seconds after the start (S may be fractional)
- ``term:log:N``        SIGTERM once the N-th metrics line is written (a graceful stop: the
  run ends its episode, checkpoints and exits 0)
- ``term:time:S``       SIGTERM S seconds after the start
- ``nan:update:N``      the N-th SAC update diverges (its critic's weights become NaN)

Nothing here is imported by training; the hooks replace functions in this process only.
"""

from __future__ import annotations

import os
import signal
import sys
import threading
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

WHERE = ("checkpoint", "log", "judge", "relabel", "eval", "time")
_PLANTS = {"kill": WHERE, "nan": ("update",), "term": ("log", "time")}


@dataclass(frozen=True)
class Plan:
    what: str  # "kill", "term" or "nan"
    where: str
    at: float  # the N-th moment, or seconds for "time"

    @classmethod
    def parse(cls, text: str) -> Plan:
        what, _, rest = text.partition(":")
        where, _, at = rest.partition(":")
        if where not in _PLANTS.get(what, ()):
            plans = "; ".join(f"{w}: {', '.join(places)}" for w, places in _PLANTS.items())
            raise ValueError(f"bad fault plan {text!r}: WHAT:WHERE:N with WHAT:WHERE in {plans}")
        return cls(what, where, float(at))

    def __str__(self) -> str:
        at = f"{self.at:g}"
        return f"{self.what}:{self.where}:{at}"


def _die() -> None:
    sys.stderr.flush()
    os.kill(os.getpid(), signal.SIGKILL)


def _ask_to_stop() -> None:
    os.kill(os.getpid(), signal.SIGTERM)


class _Counter:
    def __init__(self, at: float) -> None:
        self.at, self.seen, self._lock = int(at), 0, threading.Lock()

    def hit(self) -> bool:
        with self._lock:
            self.seen += 1
            return self.seen == self.at


def install(plan: Plan) -> None:
    """Plant ``plan`` in this process (before the command runs)."""
    if plan.where == "time":
        timer = threading.Timer(plan.at, _ask_to_stop if plan.what == "term" else _die)
        timer.daemon = True
        timer.start()
        return
    if plan.what == "term":
        _plant_in_metrics_lines(_Counter(plan.at), "term")
        return
    plants = {
        "checkpoint": _plant_in_checkpoint_writes,
        "log": _plant_in_metrics_lines,
        "judge": _plant_in_judge_answers,
        "relabel": _plant_in_relabels,
        "eval": _plant_in_evaluations,
        "update": _plant_in_updates,
    }
    plants[plan.where](_Counter(plan.at))


def _plant_in_checkpoint_writes(counter: _Counter) -> None:
    import io

    import torch

    import goalladder.trainer as trainer
    from goalladder.runs import CHECKPOINT

    original = trainer.save_checkpoint

    def save(run_dir: Any, state: dict[str, Any], name: str = CHECKPOINT) -> None:
        if name == CHECKPOINT and counter.hit():
            buffer = io.BytesIO()
            torch.save(state, buffer)
            data = buffer.getvalue()
            (run_dir / f"{name}.tmp").write_bytes(data[: len(data) // 2])
            _die()
        original(run_dir, state, name)

    trainer.save_checkpoint = save


def _plant_in_metrics_lines(counter: _Counter, what: str = "kill") -> None:
    """kill: die half-way through writing the line; term: ask to stop once it is written."""
    import json

    from goalladder.monitor import MetricsLogger

    original = MetricsLogger.log

    def log(self: MetricsLogger, step: int, metrics: dict[str, Any]) -> dict[str, float]:
        if what == "term":
            logged = original(self, step, metrics)
            if counter.hit():
                _ask_to_stop()
            return logged
        if counter.hit():
            line = json.dumps({"step": step, **{k: str(v) for k, v in metrics.items()}})
            self._file.write(line[: len(line) // 2])
            self._file.flush()
            _die()
        return original(self, step, metrics)

    MetricsLogger.log = log  # type: ignore[method-assign]


def _plant_in_judge_answers(counter: _Counter) -> None:
    from goalladder.judges.pool import JudgePool

    original = JudgePool._run

    def run(self: JudgePool, query: Any) -> Any:
        answer = original(self, query)
        if counter.hit():
            _die()
        return answer

    JudgePool._run = run  # type: ignore[method-assign]


def _plant_in_relabels(counter: _Counter) -> None:
    from goalladder.rl.replay import ReplayBuffer

    original = ReplayBuffer.set_rewards

    def set_rewards(self: ReplayBuffer, rewards: Any) -> None:
        if counter.hit():
            _die()
        original(self, rewards)

    ReplayBuffer.set_rewards = set_rewards  # type: ignore[method-assign]


def _plant_in_evaluations(counter: _Counter) -> None:
    import goalladder.trainer as trainer

    original: Callable[..., Any] = trainer.evaluate

    def evaluate(agent: Any, env: Any, episodes: int, **kwargs: Any) -> Any:
        if counter.hit():
            original(agent, env, max(1, episodes // 2), **kwargs)
            _die()
        return original(agent, env, episodes, **kwargs)

    trainer.evaluate = evaluate


def _plant_in_updates(counter: _Counter) -> None:
    import torch

    from goalladder.rl.sac import SAC

    original = SAC.update

    def update(self: SAC, batch: Any) -> Any:
        if counter.hit():
            with torch.no_grad():
                for parameter in self.critic.parameters():
                    parameter.fill_(float("nan"))
        return original(self, batch)

    SAC.update = update  # type: ignore[method-assign]


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if "--" not in argv or argv.index("--") != 1:
        print("usage: python -m goalladder.faults PLAN -- COMMAND [ARGS]", file=sys.stderr)
        return 2
    try:
        plan = Plan.parse(argv[0])
    except ValueError as error:
        print(f"goalladder.faults: error: {error}", file=sys.stderr)
        return 2
    install(plan)
    from goalladder.cli import main as cli_main

    return cli_main(argv[2:])


if __name__ == "__main__":
    raise SystemExit(main())
