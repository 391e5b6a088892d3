"""The ``goalladder`` command line.

    goalladder train --env cartpole [--method M|list] [--preset P] [--steps N] [--seed S]
                     [--run-dir DIR] [--fresh] [--judge J] [--base-url URL] [--model NAME]
                     [--any.nested.field VALUE ...]
    goalladder eval RUN_DIR [--episodes N] [--no-video]
    goalladder calibrate --env ENV --judge J [--pairs N]
    goalladder sweep EXPERIMENT.toml [--workers N] [--backend local|ray] [--dry-run]
    goalladder report RUN_DIRS_OR_ROOT... --out DIR
    goalladder envs

Every field of the configuration is a flag (``goalladder train --help`` lists them with
their documentation). Bad input is one line on stderr and exit status 2, before any compute.
"""

from __future__ import annotations

import contextlib
import io
import json
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal, NoReturn, TypeVar

import tyro

from goalladder.config import TrainConfig, read_run_config
from goalladder.envs.registry import Progress
from goalladder.errors import ConfigError
from goalladder.judges.config import JudgeConfig
from goalladder.judges.errors import JudgeSetupError

T = TypeVar("T")

# Short flags of the paper's command line, spelt out to the nested fields they set.
ALIASES = {
    "--env": "--env.name",
    "--judge": "--judge.kind",
    "--base-url": "--judge.base-url",
    "--model": "--judge.model",
}
USAGE = __doc__.split("\n\n")[1] if __doc__ else ""


def fail(message: str) -> NoReturn:
    print(f"goalladder: error: {message}", file=sys.stderr)
    raise SystemExit(2)


def require_positive(flag: str, value: int) -> None:
    if value <= 0:
        fail(f"{flag} must be positive, got {value}")


def expand_aliases(argv: list[str]) -> list[str]:
    out = []
    for arg in argv:
        name, eq, value = arg.partition("=")
        if name in ALIASES:
            out.append(ALIASES[name] + eq + value)
        else:
            out.append(arg)
    return out


def flag_value(argv: list[str], flag: str) -> str | None:
    """The value of ``flag`` in ``argv`` (``--flag v`` or ``--flag=v``), last one wins."""
    value = None
    for i, arg in enumerate(argv):
        if arg == flag and i + 1 < len(argv):
            value = argv[i + 1]
        elif arg.startswith(flag + "="):
            value = arg.split("=", 1)[1]
    return value


def parse_dataclass(cls: type[T], default: T, argv: list[str], prog: str) -> T:
    """tyro, with its error panel condensed to one line (help still prints in full)."""
    if "-h" in argv or "--help" in argv:
        return tyro.cli(cls, default=default, args=argv, prog=prog)
    captured = io.StringIO()
    try:
        with contextlib.redirect_stderr(captured), contextlib.redirect_stdout(captured):
            return tyro.cli(cls, default=default, args=argv, prog=prog)
    except (ValueError, JudgeSetupError) as error:  # a config's own check refused the values
        fail(str(error).splitlines()[0])
    except SystemExit as exit_:
        lines = [ln.strip() for ln in captured.getvalue().splitlines()]
        lines = [ln for ln in lines if ln and set(ln) != {"-"} and not ln.startswith("For full")]
        if len(lines) >= 2 and lines[1].startswith(lines[0]):
            lines = lines[1:]  # the panel's title repeats the message's start
        fail(": ".join(lines[:2]) if lines else f"invalid arguments (exit {exit_.code})")


def train_config_from_argv(argv: list[str]) -> TrainConfig:
    argv = expand_aliases(argv)
    env = flag_value(argv, "--env.name") or "cartpole"
    method = flag_value(argv, "--method") or "goalladder"
    preset = flag_value(argv, "--preset") or "cpu"
    from goalladder.methods import default_config, method_table

    if method == "list":
        print(method_table())
        raise SystemExit(0)
    try:
        default = default_config(env, method, preset)
    except ConfigError as error:
        fail(str(error))
    return parse_dataclass(TrainConfig, default, argv, "goalladder train")


def cmd_train(argv: list[str]) -> int:
    from goalladder.errors import RunHalted
    from goalladder.judges.errors import JudgeSetupError
    from goalladder.preflight import prepare
    from goalladder.runs import CheckpointError, RunDirError

    cfg = train_config_from_argv(argv)
    try:
        run_dir = prepare(cfg)
    except (ConfigError, JudgeSetupError, RunDirError) as error:
        fail(str(error))
    from goalladder.runner import run_training  # torch and the environments load here

    try:
        summary = run_training(cfg, run_dir)
    except CheckpointError as error:  # raised before any compute: the resume's first step
        fail(f"{error}; use --fresh to start over")
    except (ConfigError, RunDirError) as error:  # e.g. a stored replay the new settings cannot take
        fail(str(error))
    except RunHalted as error:  # mid-run: a full disk, a diverged update
        print(f"goalladder: error: {error}", file=sys.stderr)
        return 1
    print(human_summary(cfg, run_dir, summary), file=sys.stderr)
    print(json.dumps({"run_dir": str(run_dir), **summary}, default=str))
    return 0


def human_summary(cfg: TrainConfig, run_dir: Path, summary: dict[str, Any]) -> str:
    """One line a person reads at the end of `train` (the JSON after it is for scripts)."""

    def rate(value: float | None) -> str:
        return "-" if value is None else f"{value:.2f}"

    minutes, seconds = divmod(int(summary.get("wall_time_s") or 0), 60)
    queries = summary.get("reward", {}).get("vlm/queries")
    asked = "" if queries is None else f", {int(queries):,} VLM queries"
    return (
        f"{cfg.env.name}/{cfg.method} seed {cfg.seed}: {summary['steps']:,} steps in "
        f"{minutes}m{seconds:02d}s, final success {rate(summary.get('final_eval_success'))} "
        f"(best {rate(summary.get('best_eval_success'))}){asked}; {run_dir}"
    )


@dataclass
class EvalConfig:
    run_dir: tyro.conf.Positional[Path]
    """Run directory holding a checkpoint."""
    episodes: int = 5
    video: bool = True
    """Write a GIF of the first episode to RUN_DIR/eval.gif."""
    seed: int = 12345


def cmd_eval(argv: list[str]) -> int:
    from goalladder.envs import ENV_SPECS
    from goalladder.runs import CheckpointError, has_checkpoint, load_checkpoint

    args = parse_dataclass(EvalConfig, EvalConfig(run_dir=Path(".")), argv, "goalladder eval")
    require_positive("--episodes", args.episodes)
    if not (args.run_dir / "config.json").exists() or not has_checkpoint(args.run_dir):
        fail(f"{args.run_dir} holds no checkpoint (config.json and checkpoint.pt)")
    # The run's own config through the training's builders: the same env, agent and rule.
    try:
        cfg, stored = read_run_config(args.run_dir)
    except ConfigError as error:
        fail(str(error))
    if "start_noise" not in stored.get("env", {}):
        cfg.env.start_noise = 0.0  # runs from before the option started fixed
    if cfg.env.name not in ENV_SPECS:
        fail(f"{args.run_dir} holds a run of an unknown env {cfg.env.name!r}")
    from goalladder.evaluation import evaluate  # torch and the environments load here
    from goalladder.runner import build_agent, make_env_of, resolve_device

    try:
        checkpoint = load_checkpoint(args.run_dir)
    except CheckpointError as error:
        fail(str(error))
    assert checkpoint is not None
    device = resolve_device("auto")
    env = make_env_of(cfg, frame_size=max(cfg.env.frame_size, 128))
    agent = build_agent(cfg, env, device)
    try:
        agent.load_state_dict(checkpoint["agent"])
    except (KeyError, RuntimeError) as error:
        fail(f"{args.run_dir}: the checkpoint does not fit its config ({str(error)[:200]})")
    result = evaluate(
        agent,
        env,
        args.episodes,
        seed=args.seed,
        success_rule=ENV_SPECS[cfg.env.name].success_rule,
        device=device,
        record=args.video,
    )
    out: dict[str, Any] = {
        "run_dir": str(args.run_dir),
        "step": checkpoint["step"],
        "success": result.success,
        "return": result.episode_return,
        "successes": result.successes,
    }
    if args.video and result.frames:
        import imageio.v2 as imageio

        path = args.run_dir / "eval.gif"
        imageio.mimsave(path, list(result.frames), duration=1 / 30, loop=0)
        out["video"] = str(path)
    env.close()
    print(json.dumps(out))
    return 0


def cmd_envs(argv: list[str]) -> int:
    from goalladder.envs import ENV_SPECS

    width = max(len(name) for name in ENV_SPECS)
    print(f'{"task":<{width}}  suite      horizon  instruction ("The goal ...")')
    for spec in ENV_SPECS.values():
        print(
            f"{spec.name:<{width}}  {spec.suite:<9}  {spec.max_episode_steps:>7}  "
            f"{spec.instruction}"
        )
    return 0


@dataclass
class CalibrateConfig:
    env: str = "cartpole"
    """Task whose frames are compared."""
    pairs: int = 50
    """Pairs of frames with a known progress order (each asked in both orders)."""
    seed: int = 0
    frame_size: int = 64
    progress: Progress = "distance"
    """The ground truth the pairs are ordered by: distance (the task's own), or shaped
    (Metaworld only: the task's dense reward, which also pays the gripper for nearing the
    object); the simulated teacher answers from the same."""
    instruction: str | None = None
    out: Path | None = None
    """Folder for calibration.json (default: runs/calibrate/<env>/<judge>)."""
    judge: JudgeConfig = field(default_factory=JudgeConfig)


def cmd_calibrate(argv: list[str]) -> int:
    from goalladder.envs import ENV_SPECS
    from goalladder.judges.calibrate import run_calibration
    from goalladder.judges.errors import JudgeSetupError
    from goalladder.judges.factory import build_judge_pool, probe_judge

    argv = [("--env" if a == "--env.name" else a) for a in expand_aliases(argv)]
    args = parse_dataclass(CalibrateConfig, CalibrateConfig(), argv, "goalladder calibrate")
    if args.env not in ENV_SPECS:
        fail(f"unknown env {args.env!r}; choose one of: {', '.join(ENV_SPECS)}")
    try:
        ENV_SPECS[args.env].check_progress(args.progress)
    except ValueError as error:
        fail(f"--{error}")
    require_positive("--pairs", args.pairs)
    instruction = (
        args.instruction if args.instruction is not None else ENV_SPECS[args.env].instruction
    )
    if not instruction.strip():
        fail("the instruction is empty")
    out = args.out or Path("runs") / "calibrate" / args.env / args.judge.kind
    try:
        probe_judge(args.judge)
        out.mkdir(parents=True, exist_ok=True)
    except JudgeSetupError as error:
        fail(str(error))
    except OSError as error:
        fail(f"cannot write {out}: {error.strerror}")
    if args.judge.teacher.progress_scale is None:
        args.judge.teacher.progress_scale = ENV_SPECS[args.env].progress_scale_of(args.progress)
    pool = build_judge_pool(args.judge, run_dir=out, seed=args.seed)
    try:
        report = run_calibration(
            args.env,
            pool,
            instruction,
            pairs=args.pairs,
            seed=args.seed,
            frame_size=args.frame_size,
            progress=args.progress,
            out_dir=out,
        )
    finally:
        pool.close()
    print(report.table())
    print(json.dumps(report.to_json()))
    return 0


@dataclass
class SweepArgs:
    experiment: tyro.conf.Positional[Path]
    """The experiment file (experiments/*.toml)."""
    backend: Literal["local", "ray"] = "local"
    """local: a pool of child processes on this machine; ray: one Ray task per run."""
    workers: int = 1
    """Runs at a time on the local pool (each gets cores / workers torch threads)."""
    address: str | None = None
    """Ray cluster address (None: start a local Ray instance, or RAY_ADDRESS)."""
    dry_run: bool = False
    """List the runs and their state (done / partial / new) and run nothing."""
    progress_bar: bool = True


def cmd_sweep(argv: list[str]) -> int:
    from goalladder.experiment import load_experiment, run_status
    from goalladder.sweep import run_sweep

    args = parse_dataclass(SweepArgs, SweepArgs(experiment=Path(".")), argv, "goalladder sweep")
    require_positive("--workers", args.workers)
    try:
        experiment = load_experiment(args.experiment)
    except ConfigError as error:
        fail(str(error))
    if args.dry_run:
        for run in experiment.runs():
            print(f"{run_status(run):<8} {run.run_dir}  goalladder train {' '.join(run.argv)}")
        return 0
    try:
        result = run_sweep(
            experiment,
            backend=args.backend,
            workers=args.workers,
            address=args.address,
            progress=args.progress_bar,
        )
    except ConfigError as error:
        fail(str(error))
    return 1 if result.failed or result.stopped else 0


def cmd_report(argv: list[str]) -> int:
    from goalladder.report.build import main as report_main

    return report_main(argv)


COMMANDS = {
    "train": cmd_train,
    "eval": cmd_eval,
    "envs": cmd_envs,
    "calibrate": cmd_calibrate,
    "sweep": cmd_sweep,
    "report": cmd_report,
}


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if not argv or argv[0] in ("-h", "--help"):
        print("usage:\n" + USAGE)
        return 0 if argv else 2
    command, rest = argv[0], argv[1:]
    if command not in COMMANDS:
        fail(f"unknown command {command!r}; choose one of: {', '.join(COMMANDS)}")
    return COMMANDS[command](rest)


if __name__ == "__main__":
    raise SystemExit(main())
