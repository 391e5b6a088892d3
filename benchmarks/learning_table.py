"""The results table and figure over tasks, from the rows `learning.py` wrote.

    python benchmarks/learning_table.py --envs drawer-open drawer-close sweep-into \\
        window-open button-press-topdown --methods oracle goalladder-pixels-k5

Per task and method (a method is a `learning.py` label, tag included), over its seeds:
final success (each seed's mean of its last three evaluations), max success (each seed's
best evaluation after the pre-training), mean +- std over seeds; how many seeds reached
0.9 after the pre-training, and the median steps, queries and wall time at that first
success; the run's wall time. Writes results/learning_table.md and learning_tasks.png (one
panel per task: mean success with a 95% bootstrap band over seeds). ``--readme FILE`` also
puts the table in FILE between the lines ``<!-- learning_table -->`` and
``<!-- /learning_table -->``, so the copy there cannot go stale.

Only rows that record their resolved config and commit are counted: older rows without them
(runs from before the layouts were randomised, some sharing a label with today's runs)
cannot be rerun exactly, so the table leaves them out and says how many it left.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

import numpy as np

from goalladder.report.plots import RunCurve, plot_task_grid

RESULTS = Path(__file__).parent / "results"


def method_row(rows: list[dict[str, Any]]) -> dict[str, Any]:
    final, best, firsts = [], [], []
    for r in rows:
        curve = [s for _, s in r["eval_curve"]]
        after = [s for step, s in r["eval_curve"] if step > r["learning_from"]]
        final.append(float(np.mean(curve[-3:])))
        best.append(max(after) if after else float("nan"))
        if r["first_step_after_pretraining_ge_threshold"] is not None:
            firsts.append(r)

    def median(key: str) -> float | None:
        values = [f[key] for f in firsts if f.get(key) is not None]
        return float(np.median(values)) if values else None

    return {
        "seeds": len(rows),
        "steps": int(np.median([r["steps"] for r in rows])),
        "final": (float(np.mean(final)), float(np.std(final))),
        "max": (float(np.nanmean(best)), float(np.nanstd(best))),
        "reached": len(firsts),
        "first_step": median("first_step_after_pretraining_ge_threshold"),
        "first_queries": median("queries_at_first"),
        "first_wall_s": median("wall_s_at_first"),
        "wall_s": float(np.mean([r["wall_time_s"] for r in rows])),
    }


def rerunnable(rows: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """The rows that say how to rerun them: their resolved config and commit."""
    return [r for r in rows if "config" in r and "commit" in r]


def fmt(value: float | None, spec: str, unit: str = "") -> str:
    return "-" if value is None else format(value, spec) + unit


def put_in_readme(readme: Path, table: str) -> None:
    """Replace the block between the markers in ``readme`` with ``table``."""
    begin, end = "<!-- learning_table -->\n", "<!-- /learning_table -->"
    text = readme.read_text()
    if text.count(begin) != 1 or text.count(end) != 1 or text.index(begin) > text.index(end):
        raise SystemExit(f"{readme}: needs one {begin.strip()} line and one {end} line after it")
    head, rest = text.split(begin)
    readme.write_text(head + begin + table + "\n" + end + rest.split(end, 1)[1])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--envs", nargs="+", required=True)
    parser.add_argument("--methods", nargs="+", required=True, help="learning.py labels")
    parser.add_argument("--out", type=Path, default=RESULTS)
    parser.add_argument("--name", default="learning", help="stem of the table and figure")
    parser.add_argument("--readme", type=Path, help="a Markdown file to put the table in")
    args = parser.parse_args()

    lines = [
        "| task | method | seeds | steps | final success | max success | reached 0.9 "
        "| steps to first | queries to first | wall to first | wall time |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    curves: dict[str, dict[str, list[RunCurve]]] = {}
    left_out: list[str] = []
    for env in args.envs:
        path = args.out / f"learning_{env}.json"
        rows = json.loads(path.read_text()) if path.exists() else []
        for method in args.methods:
            # A run stopped before its first evaluation has nothing to count yet.
            labelled = [r for r in rows if r["method"] == method and r["eval_curve"]]
            mine = sorted(rerunnable(labelled), key=lambda r: r["seed"])
            if len(mine) < len(labelled):
                left_out.append(f"{env}/{method}: {len(labelled) - len(mine)}")
            if not mine:
                continue
            m = method_row(mine)
            final, best = m["final"], m["max"]
            lines.append(
                f"| {env} | {method} | {m['seeds']} | {m['steps']:,} "
                f"| {final[0]:.2f} ± {final[1]:.2f} | {best[0]:.2f} ± {best[1]:.2f} "
                f"| {m['reached']}/{m['seeds']} | {fmt(m['first_step'], ',.0f')} "
                f"| {fmt(m['first_queries'], ',.0f')} | {fmt(m['first_wall_s'], ',.0f', ' s')} "
                f"| {m['wall_s']:,.0f} s |"
            )
            curves.setdefault(env, {})[method] = [
                RunCurve(
                    f"seed{r['seed']}",
                    {"eval/success": [(int(s), float(v)) for s, v in r["eval_curve"]]},
                    r["learning_from"],
                )
                for r in mine
            ]
    table = "\n".join(lines)
    if left_out:
        table += (
            "\n\nLeft out, as rows without their config and commit: " + ", ".join(left_out) + "."
        )
    print(table)
    (args.out / f"{args.name}_table.md").write_text(table + "\n")
    if args.readme is not None:
        put_in_readme(args.readme, table)
    if curves:
        plot_task_grid(
            curves,
            args.out / f"{args.name}_tasks.png",
            title="eval success: mean over seeds, 95% bootstrap band",
        )


if __name__ == "__main__":
    main()
