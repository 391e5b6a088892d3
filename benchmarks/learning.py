"""Learning benchmark: train methods on tasks and report success, steps, queries, wall time.

    python benchmarks/learning.py --env cartpole --methods oracle goalladder --seeds 0
    python benchmarks/learning.py --env mountaincar --methods oracle goalladder --steps 100000
    python benchmarks/learning.py --env drawer-close --methods oracle --seeds 0 1 2 --workers 2

The grid (methods x seeds) is a `goalladder sweep` on the local pool: each run is an ordinary
run directory under ``runs/bench/<env>/<method>/seed<k>`` (rerunning skips finished runs and
resumes the others), so every figure here can be inspected with TensorBoard, ``goalladder
eval`` or ``goalladder report runs/bench/<env>``. Extra arguments after ``--`` go to every
run's configuration (``-- --sac.batch-size 128``); ``--workers N`` runs N at once, each with
cores / N torch threads. ``--continue-from TAG --tag NEW --steps N`` starts each run of NEW
from a copy of the same method and seed under TAG, so a finished variant goes on to N steps
under a tag of its own while its shorter rows stay as they are. A run stopped (SIGTERM,
Ctrl-C) before its steps writes no row (the pictures draw each run up to its row), and the
script exits 1 naming it.
"""

from __future__ import annotations

import argparse
import json
import shutil
from pathlib import Path
from typing import Any

from goalladder.experiment import Experiment, RunSpec, run_folder, run_status
from goalladder.methods import METHODS
from goalladder.report.plots import (
    RunCurve,
    learning_start,
    plot_learning_curves,
    plot_runs_grid,
    read_metrics,
    run_curve,
)
from goalladder.runs import has_checkpoint, update_json
from goalladder.sweep import run_sweep

CONTINUED_FROM = "continued_from.json"


def first_step_reaching(rows: list[dict], key: str, threshold: float) -> int | None:
    for row in rows:
        if row.get(key) is not None and row[key] >= threshold:
            return int(row["step"])
    return None


def eval_record(run_dir: Path, threshold: float) -> dict[str, Any]:
    """The run's evaluations, and whether a success learned from the reward held: success
    seen while the policy still explores by state entropy (pre-training) does not count, and
    of the evaluations from the first one after it that reached the threshold, the record
    says how many did (a success reached once and lost is not one that holds)."""
    config = json.loads((run_dir / "config.json").read_text())
    every, last_step = int(config["eval_every"]), int(config["steps"])
    learning_from = learning_start(config)
    rows = read_metrics(run_dir)
    curve = [
        [int(r["step"]), float(r["eval/success"])]
        for r in rows
        if "eval/success" in r and (r["step"] % every == 0 or r["step"] == last_step)
    ]
    after = [(step, success) for step, success in curve if step > learning_from]
    first = next((i for i, (_, success) in enumerate(after) if success >= threshold), None)
    since = [] if first is None else [success for _, success in after[first:]]
    first_step = None if first is None else after[first][0]
    # Wall time to a step: the logged intervals' lengths over their measured speeds.
    wall, previous, wall_at, queries_at = 0.0, 0, None, None
    for r in rows:
        wall += (r["step"] - previous) / max(float(r.get("time/steps_per_s", 0.0)), 1e-9)
        previous = r["step"]
        if r["step"] == first_step:
            wall_at, queries_at = wall, r.get("vlm/queries")
    meta_path = run_dir / "meta.json"
    meta = json.loads(meta_path.read_text()) if meta_path.exists() else {}
    continued = run_dir / CONTINUED_FROM
    return {
        # the run this one was copied from (--continue-from), and at how many steps
        "continued_from": json.loads(continued.read_text()) if continued.exists() else None,
        "config": config,  # the resolved config and the commit: the row can be rerun exactly
        "commit": meta.get("git_commit"),
        "pretrain_steps": int(config["pretrain_steps"]),
        "learning_from": learning_from,
        "eval_curve": curve,
        "first_step_after_pretraining_ge_threshold": first_step,
        "queries_at_first": queries_at,
        "wall_s_at_first": wall_at,
        "evals_since_first": len(since),
        "evals_since_first_ge_threshold": sum(s >= threshold for s in since),
    }


def flags_to_overrides(flags: list[str]) -> dict[str, Any]:
    """["--env.frame-size", "128", "--fresh"] -> {"env.frame-size": "128", "fresh": True}."""
    overrides: dict[str, Any] = {}
    index = 0
    while index < len(flags):
        name = flags[index]
        if not name.startswith("--"):
            raise SystemExit(f"expected a --flag after '--', got {name!r}")
        key, eq, value = name[2:].partition("=")
        if eq:
            overrides[key] = value
        elif index + 1 < len(flags) and not flags[index + 1].startswith("--"):
            overrides[key] = flags[index + 1]
            index += 1
        else:
            overrides[key] = True
        index += 1
    return overrides


def continue_from(run: RunSpec, source: Path) -> None:
    """Start the run from a copy of the source run (its checkpoint, frames and metrics): the
    rerun then resumes it to the steps asked for. A run already begun is left as it is. The
    copy lands under a temporary name and is renamed whole, so a copy cut short is redone."""
    if run.run_dir.exists():
        return
    copying = run.run_dir.with_name(run.run_dir.name + ".copying")
    shutil.rmtree(copying, ignore_errors=True)
    shutil.copytree(source, copying, symlinks=True)
    summary = source / "summary.json"
    steps = json.loads(summary.read_text())["steps"] if summary.exists() else None
    record = {"run_dir": str(source), "steps": steps}
    (copying / CONTINUED_FROM).write_text(json.dumps(record) + "\n")
    copying.rename(run.run_dir)


def copy_goal_pictures(run_dir: Path, out: Path, stem: str) -> None:
    """The target over training and the ratings, beside the results (run directories are
    not kept in the repository)."""
    for picture in ("targets", "ratings"):
        source = run_dir / "goals" / f"{picture}.png"
        if source.exists():
            out.mkdir(parents=True, exist_ok=True)
            shutil.copyfile(source, out / f"{stem}_{picture}.png")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--env", default="cartpole")
    parser.add_argument("--methods", nargs="+", default=["oracle", "goalladder"])
    parser.add_argument("--seeds", nargs="+", type=int, default=[0])
    parser.add_argument("--steps", type=int, default=None, help="default: the cpu preset's")
    parser.add_argument("--preset", default="cpu")
    parser.add_argument("--threshold", type=float, default=0.9)
    parser.add_argument(
        "--tag",
        default="",
        help="label of a variant (e.g. topview): runs/bench/<env>/<method>-<tag>/seed<k>",
    )
    parser.add_argument("--out", type=Path, default=Path("benchmarks/results"))
    parser.add_argument(
        "--redraw",
        action="store_true",
        help="train nothing: refresh the task's rows from their run directories and redraw",
    )
    parser.add_argument("--workers", type=int, default=1, help="runs at once")
    parser.add_argument(
        "--continue-from",
        metavar="TAG",
        default=None,
        help="start each run not yet begun from a copy of the same method and seed under TAG "
        "('' for the untagged run), e.g. to run a 100k variant on to 150k under a new tag",
    )
    parser.add_argument(
        "--with",
        dest="also",
        nargs="+",
        default=[],
        metavar="LABEL",
        help="also draw these labels (e.g. goalladder-vae) in the task's picture",
    )
    args, extra = parser.parse_known_args()
    extra = [a for a in extra if a != "--"]

    experiment = Experiment(
        name=f"learning-{args.env}",
        runs_root=Path("runs/bench"),
        tasks=[args.env],
        methods=args.methods,
        seeds=args.seeds,
        preset=args.preset,
        overrides={"steps": args.steps} if args.steps is not None else {},
        variants=[(args.tag or None, flags_to_overrides(extra))],
    )
    planned = experiment.runs()
    runs = [] if args.redraw else planned
    if args.continue_from is not None and runs:
        if args.continue_from == args.tag:
            parser.error("--continue-from names the runs' own tag")
        sources = {}
        for run in runs:
            folder = run_folder(run.method, args.continue_from or None)
            source = run.run_dir.parent.parent / folder / run.run_dir.name
            if not run.run_dir.exists() and not has_checkpoint(source):
                parser.error(f"--continue-from {args.continue_from!r}: no run to copy at {source}")
            sources[run] = source
        for run, source in sources.items():
            continue_from(run, source)
    if runs:
        sweep = run_sweep(experiment, workers=args.workers)
        if sweep.failed:
            raise SystemExit(f"{len(sweep.failed)} runs failed (see each run's sweep.log)")
    # A run cut short by a stop gets no row (an earlier row of it stays): the rerun resumes it.
    stopped = [run for run in runs if run_status(run) != "done"]
    results = []
    for run in runs:
        if run in stopped:
            continue
        label = run.folder
        summary = json.loads((run.run_dir / "summary.json").read_text())
        rows = read_metrics(run.run_dir)
        last = rows[-1] if rows else {}
        results.append(
            {
                "env": args.env,
                "method": label,
                "seed": run.seed,
                **{
                    k: summary[k]
                    for k in ("final_eval_success", "best_eval_success", "steps", "wall_time_s")
                },
                "first_step_success_ge_threshold": first_step_reaching(
                    rows, "eval/success", args.threshold
                ),
                "vlm_queries": last.get("vlm/queries"),
                "steps_per_s": summary["steps"] / max(summary["wall_time_s"], 1e-9),
                **eval_record(run.run_dir, args.threshold),
            }
        )
        print(json.dumps({k: v for k, v in results[-1].items() if k != "config"}), flush=True)

    stem = f"learning_{args.env}"
    # Merged with the results of earlier invocations (other methods or seeds of this task);
    # runs of the same task started side by side can end at the same moment.
    ran = {(r["method"], r["seed"]) for r in results}
    cut_short = {(run.folder, run.seed) for run in stopped}

    def row_dir(row: dict[str, Any]) -> Path:
        return experiment.runs_root / args.env / row["method"] / f"seed{row['seed']}"

    def merged(earlier: list[dict[str, Any]]) -> list[dict[str, Any]]:
        rows = [r for r in earlier if (r["method"], r["seed"]) not in ran] + results
        for r in rows:  # earlier rows too, from their run directories where they still are
            if (r["method"], r["seed"]) in cut_short:
                continue  # its directory has gone on past its row
            run_dir = row_dir(r)
            if (run_dir / "config.json").exists() and (run_dir / "metrics.jsonl").exists():
                r.update(eval_record(run_dir, args.threshold))
                if args.redraw or (r["method"], r["seed"]) in ran:
                    copy_goal_pictures(
                        run_dir, args.out / "goals", f"{args.env}_{r['method']}_seed{r['seed']}"
                    )
        return rows

    results = update_json(args.out / f"{stem}.json", merged, [])
    # A run's curves from its directory, up to its row's steps (a stopped run's directory has
    # gone on past them); where the directory is gone, its evaluations from the row.
    keys = ("eval/success", "eval/return")
    curves: dict[str, list[RunCurve]] = {}
    for r in results:
        run_dir = row_dir(r)
        if (run_dir / "metrics.jsonl").exists():
            curve = run_curve(run_dir, keys)
            for key, points in curve.series.items():
                curve.series[key] = [(s, v) for s, v in points if s <= r["steps"]]
        else:
            curve = RunCurve(
                f"seed{r['seed']}",
                {"eval/success": [(int(s), float(v)) for s, v in r.get("eval_curve", [])]},
                r.get("learning_from"),
            )
        curves.setdefault(r["method"], []).append(curve)
    # Together: the untagged methods, this invocation's (run or redrawn, so that
    # `--redraw --tag T` draws T beside them) and those named by --with; each label apart:
    # all of them.
    named = {*METHODS, *args.also}
    drawn = {r["method"] for r in results if r["method"] in named} | {run.folder for run in planned}
    together = {label: c for label, c in curves.items() if label in drawn}
    plot_learning_curves(
        together, args.out / f"{stem}.png", keys=keys, title=f"{args.env} ({args.preset})"
    )
    print(f"drew {args.out / f'{stem}.png'}: {', '.join(together)}")
    plot_runs_grid(curves, args.out / f"{stem}_runs.png", title=f"{args.env}: every run")
    header = (
        f"{'method':<12} {'seed':>4} {'final':>6} {'best':>6} {'first>=thr':>10} "
        f"{'steps':>8} {'wall s':>8} {'steps/s':>8} {'queries':>8} {'held':>6}"
    )
    print(header)
    for r in results:
        first = r["first_step_success_ge_threshold"] or "-"
        queries = r["vlm_queries"] if r["vlm_queries"] is not None else "-"
        # Of the evaluations since the first one that reached the threshold after any
        # pre-training, how many did.
        held = (
            f"{r['evals_since_first_ge_threshold']}/{r['evals_since_first']}"
            if r.get("evals_since_first")
            else "-"
        )
        print(
            f"{r['method']:<12} {r['seed']:>4} {r['final_eval_success'] or 0:>6.2f} "
            f"{r['best_eval_success'] or 0:>6.2f} {first:>10} "
            f"{r['steps']:>8} {r['wall_time_s']:>8.0f} {r['steps_per_s']:>8.1f} {queries:>8} "
            f"{held:>6}"
        )
    if stopped:
        labels = ", ".join(run.label for run in stopped)
        raise SystemExit(f"stopped before their steps, no rows: {labels} (rerun to resume)")


if __name__ == "__main__":
    main()
