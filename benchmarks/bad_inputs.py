"""Bad input, as a table: each case is a command a user could type across `train`, `eval`,
`calibrate`, `sweep` and `report`; each must end with exit status 2 and one line on stderr
naming the problem, before any compute, writing nothing (the case runs in an empty folder
with its own HOME and cache, which must stay empty but for what the case set up).

    python benchmarks/bad_inputs.py            # prints the table, writes results/bad_inputs.md

Exits 1 if any case is answered otherwise.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path

from goalladder.runs import git_commit

RESULTS = Path(__file__).resolve().parent / "results"
CLOSED_PORT_URL = "http://127.0.0.1:9/v1"  # discard port: nothing listens there


def foreign_run(folder: Path) -> None:
    """A run directory holding another method's run (config.json and a checkpoint)."""
    run = folder / "run"
    run.mkdir()
    (run / "config.json").write_text('{"method": "oracle", "seed": 0, "env": {"name": "cartpole"}}')
    (run / "checkpoint.pt").write_bytes(b"not read: the config already differs")


def run_of_other_settings(folder: Path) -> None:
    """A debug GoalLadder run of cartpole with another reward exponent, and its checkpoint."""
    import json

    from goalladder.methods import default_config
    from goalladder.runs import to_jsonable

    config = to_jsonable(default_config("cartpole", "goalladder", "debug"))
    config["goalladder"]["reward_gamma"] = 5.0
    run = folder / "run"
    run.mkdir()
    (run / "config.json").write_text(json.dumps(config))
    (run / "checkpoint.pt").write_bytes(b"not read: the settings already differ")


def garbage_run(folder: Path) -> None:
    run = folder / "run"
    run.mkdir()
    (run / "config.json").write_text('{"foo": 1}')
    (run / "checkpoint.pt").write_bytes(b"garbage")


def empty_run(folder: Path) -> None:
    (folder / "run").mkdir()


def experiment(text: str) -> Callable[[Path], None]:
    def write(folder: Path) -> None:
        (folder / "exp.toml").write_text(text)

    return write


GOOD_GRID = (
    'name = "x"\nruns_root = "runs"\ntasks = ["cartpole"]\nmethods = ["oracle"]\nseeds = [0]\n'
)


@dataclass(frozen=True)
class Case:
    what: str
    args: list[str]
    expect: str  # a fragment of the one line
    setup: Callable[[Path], None] | None = None
    env: dict[str, str] = field(default_factory=dict)


def train(*args: str) -> list[str]:
    return ["train", "--env", "cartpole", "--preset", "debug", "--run-dir", "run", *args]


CASES = [
    Case("unknown env", ["train", "--env", "no-such-task"], "unknown env"),
    Case("unknown method", train("--method", "telepathy"), "unknown method"),
    Case("unknown preset", ["train", "--env", "cartpole", "--preset", "fast"], "preset"),
    Case("empty instruction", train("--instruction", " "), "instruction is empty"),
    Case("steps not a number", train("--steps", "many"), "--steps"),
    Case("zero steps", train("--steps", "0"), "--steps must be positive"),
    Case("negative steps", train("--steps", "-5"), "--steps must be positive"),
    Case("negative seed", train("--seed", "-1"), "--seed must be >= 0"),
    Case("frame size 0", train("--env.frame-size", "0"), "power of two"),
    Case("frame size 1000", train("--env.frame-size", "1000"), "power of two"),
    Case("frame size 48", train("--env.frame-size", "48"), "power of two"),
    Case("negative batch size", train("--sac.batch-size", "-1"), "batch-size"),
    Case(
        "zero encoder freeze step",
        train("--goalladder.encoder-frozen-after", "0"),
        "encoder-frozen-after must be positive",
    ),
    Case("negative exploration bonus", train("--exploration-bonus", "-1"), "exploration-bonus"),
    Case(
        "bonus decay ending in the pre-training",
        train(
            "--exploration-bonus",
            "0.05",
            "--pretrain-steps",
            "100",
            "--exploration-bonus-until",
            "50",
        ),
        "exploration-bonus-until must be after the pre-training",
    ),
    Case(
        "bonus unit without a bonus",
        train("--exploration-bonus-scale", "reward"),
        "exploration-bonus-scale needs --exploration-bonus",
    ),
    Case(
        "start noise too large",
        ["train", "--env", "drawer-open", "--run-dir", "run", "--env.start-noise", "0.5"],
        "start-noise",
    ),
    Case(
        "more target goals than the buffer",
        train("--goalladder.target-goals", "11"),
        "cannot exceed --goalladder.buffer-capacity",
    ),
    Case(
        "answer metric on fixed goals",
        train("--method", "fixed-goal", "--goalladder.metric-from-answers"),
        "needs a judge",
    ),
    Case(
        "pixel cells with the VAE",
        train("--goalladder.pixel-cells", "16"),
        "needs --goalladder.reward-encoder pixels",
    ),
    Case(
        "negative target extrapolation",
        train("--goalladder.target-extrapolation", "-0.5"),
        "target-extrapolation must be 0 or more",
    ),
    Case("NaN in a config field", train("--goalladder.reward-gamma", "nan"), "reward-gamma"),
    Case("negative query budget", train("--judge.max-queries", "-1"), "max_queries must be"),
    Case("NaN cost budget", train("--judge.max-cost-usd", "nan"), "max_cost_usd must be"),
    Case("unknown flag", train("--no-such-flag", "1"), "Unrecognized"),
    Case(
        "malformed base URL",
        train("--judge", "openai", "--base-url", "localhost:8000/v1"),
        "invalid base URL",
    ),
    Case(
        "unreachable endpoint",
        train("--judge", "openai", "--base-url", CLOSED_PORT_URL, "--model", "m"),
        "cannot reach the endpoint",
    ),
    Case("missing API key", train("--judge", "gemini"), "no API key"),
    Case(
        "missing weights file",
        train("--method", "vlm-rm", "--vlm-rm.weights", "/no/such/clip"),
        "weights",
    ),
    Case(
        "run directory of another config", train(), "holds a run with method='oracle'", foreign_run
    ),
    Case(
        "resuming a run with other settings",
        train("--steps", "900"),
        "holds a run with other settings (goalladder.reward_gamma: 5.0 -> 20.0)",
        run_of_other_settings,
    ),
    Case(
        "unwritable run directory",
        ["train", "--env", "cartpole", "--run-dir", "/proc/forbidden/run"],
        "not writable",
    ),
    Case("eval: no checkpoint", ["eval", "run"], "holds no checkpoint", empty_run),
    Case("eval: no episodes", ["eval", "run", "--episodes", "0"], "--episodes must be positive"),
    Case(
        "eval: foreign run directory", ["eval", "run"], "not a GoalLadder run's config", garbage_run
    ),
    Case("calibrate: unknown env", ["calibrate", "--env", "nope", "--judge", "gemini"], "env"),
    Case(
        "calibrate: shaped progress on a classic task",
        ["calibrate", "--env", "cartpole", "--progress", "shaped"],
        "Metaworld tasks only",
    ),
    Case(
        "calibrate: missing API key",
        ["calibrate", "--env", "cartpole", "--judge", "gemini"],
        "no API key",
    ),
    Case("sweep: no such file", ["sweep", "missing.toml"], "missing.toml"),
    Case("sweep: malformed TOML", ["sweep", "exp.toml"], "exp.toml", experiment("name = [")),
    Case(
        "sweep: unknown method",
        ["sweep", "exp.toml"],
        "unknown method",
        experiment(GOOD_GRID.replace('"oracle"', '"telepathy"')),
    ),
    Case(
        "sweep: bad override",
        ["sweep", "exp.toml"],
        "steps",
        experiment(GOOD_GRID + "[overrides]\nsteps = -3\n"),
    ),
    Case(
        "sweep: zero workers",
        ["sweep", "exp.toml", "--workers", "0"],
        "workers",
        experiment(GOOD_GRID),
    ),
    Case("report: no runs there", ["report", "run", "--out", "out"], "no run", empty_run),
    Case("report: no such path", ["report", "nowhere", "--out", "out"], "nowhere"),
    Case("unknown command", ["frobnicate"], "unknown command"),
]


@dataclass
class Outcome:
    case: Case
    exit: int
    line: str
    lines: int
    written: list[str]

    @property
    def ok(self) -> bool:
        return (
            self.exit == 2
            and self.lines == 1
            and self.case.expect in self.line
            and not self.written
        )


def files_under(folder: Path) -> set[str]:
    return {str(p.relative_to(folder)) for p in folder.rglob("*")}


def run_case(case: Case) -> Outcome:
    with tempfile.TemporaryDirectory(prefix="bad_input_") as tmp:
        folder = Path(tmp)
        (folder / "home").mkdir()
        if case.setup:
            case.setup(folder)
        before = files_under(folder)
        keys = ("GEMINI_API_KEY", "GOOGLE_API_KEY", "OPENAI_API_KEY", "ANTHROPIC_API_KEY")
        env = {k: v for k, v in os.environ.items() if k not in keys}
        env.update({"HOME": str(folder / "home"), "GOALLADDER_CACHE_DIR": str(folder / "cache"),
                    "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl"), **case.env})  # fmt: skip
        result = subprocess.run(
            [sys.executable, "-m", "goalladder.cli", *case.args],
            capture_output=True,
            text=True,
            cwd=folder,
            env=env,
            timeout=120,
        )
        lines = [line for line in result.stderr.splitlines() if line.strip()]
        written = sorted(files_under(folder) - before)
        return Outcome(case, result.returncode, lines[0] if lines else "", len(lines), written)


def table(outcomes: list[Outcome]) -> str:
    rows = ["| input | command | exit | the one line | ok |", "|---|---|---|---|---|"]
    for o in outcomes:
        line = o.line.removeprefix("goalladder: error: ").replace("|", "\\|")
        extra = f" (+{o.lines - 1} lines)" if o.lines > 1 else ""
        extra += f" wrote {', '.join(o.written)}" if o.written else ""
        command = "goalladder " + " ".join(o.case.args)
        rows.append(f"| {o.case.what} | `{command}` | {o.exit} | {line}{extra} | "
                    f"{'yes' if o.ok else 'NO'} |")  # fmt: skip
    return "\n".join(rows)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--out", type=Path, default=RESULTS / "bad_inputs.md")
    parser.add_argument("--workers", type=int, default=2)
    args = parser.parse_args()
    with ThreadPoolExecutor(args.workers) as pool:
        outcomes = list(pool.map(run_case, CASES))
    answered = sum(o.ok for o in outcomes)
    text = table(outcomes)
    summary = f"{answered} of {len(outcomes)} bad inputs answered with one line and exit 2"
    print(text)
    print(summary)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(f"{text}\n\n{summary} (commit {git_commit()}).\n")
    raise SystemExit(0 if answered == len(outcomes) else 1)


if __name__ == "__main__":
    main()
