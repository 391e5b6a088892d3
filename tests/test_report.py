"""`goalladder report`: runs grouped by configuration, the numbers by hand, the files written."""

from __future__ import annotations

import json
import re
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from PIL import Image

from goalladder.cli import main as cli_main
from goalladder.report.aggregate import (
    group_stats,
    iqm,
    iqm_score,
    mean_score,
    run_stats,
    spread,
    stratified_bootstrap,
)
from goalladder.report.build import main, write_report
from goalladder.report.collect import collect, group_key, load_run, method_key


def _train(run_dir: Path, seed: int, *extra: str) -> None:
    argv = ["train", "--env", "cartpole", "--method", "oracle", "--preset", "debug"]
    argv += ["--steps", "300", "--eval-every", "100", "--seed", str(seed)]
    argv += ["--run-dir", str(run_dir), "--no-progress-bar", "--torch-threads", "1", *extra]
    assert cli_main(argv) == 0


@pytest.fixture(scope="module")
def bench(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Two seeds of one configuration and one run of another, as benchmarks lay them out."""
    root = tmp_path_factory.mktemp("bench")
    _train(root / "cartpole/oracle/seed0", 0)
    _train(root / "cartpole/oracle/seed1", 1)
    _train(root / "cartpole/oracle-small-batch/seed0", 0, "--sac.batch-size", "32")
    return root


def _write_run(folder: Path, config: dict[str, Any], rows: list[dict[str, Any]]) -> Path:
    folder.mkdir(parents=True)
    (folder / "config.json").write_text(json.dumps(config))
    (folder / "metrics.jsonl").write_text("".join(json.dumps(r) + "\n" for r in rows))
    return folder


TOY = {"method": "goalladder", "env": {"name": "toy"}, "seed": 0, "steps": 500}
TOY |= {"eval_every": 100, "seed_steps": 100, "pretrain_steps": 100}  # learning from step 200
TOY_ROWS = [  # (step, success, steps/s, queries); 250 is a log line between evaluations
    {"step": s, "eval/success": v, "time/steps_per_s": f, "vlm/queries": q}
    for s, v, f, q in [
        (100, 1.0, 100, 10),
        (200, 0.0, 50, 20),
        (250, 0.0, 50, 25),
        (300, 0.5, 100, 30),
        (400, 1.0, 25, 40),
        (500, 0.5, 100, 50),
    ]
]


def test_groups_average_seeds_of_one_config_and_keep_others_apart(bench: Path) -> None:
    groups = collect([bench])
    assert [(g.method, [r.seed for r in g.runs]) for g in groups] == [
        ("oracle", [0]),
        ("oracle", [0, 1]),
    ]
    assert [g.label for g in groups] == ["oracle[sac.batch_size=32]", "oracle[sac.batch_size=64]"]
    two = groups[1]
    # The seeds differ in seed and run directory only: both leave the key out.
    assert two.runs[0].config["run_dir"] != two.runs[1].config["run_dir"]
    assert group_key(two.runs[0].config) == group_key(two.runs[1].config)
    assert method_key(two.runs[0].config) != method_key(groups[0].runs[0].config)
    stats = [run_stats(r.config, r.rows) for r in two.runs]
    assert all(s.evaluations == 3 and s.steps == 300 for s in stats)
    finals = [s.final for s in stats if s.final is not None]
    assert group_stats(stats).final.mean == pytest.approx(np.mean(finals))
    # A run directory named directly is found as well as the same one under its root, once.
    assert sum(len(g.runs) for g in collect([bench, bench / "cartpole/oracle/seed1/../seed1"])) == 3


def test_run_numbers_match_a_hand_computation(tmp_path: Path) -> None:
    run = load_run(_write_run(tmp_path / "toy", TOY, TOY_ROWS))
    with open(tmp_path / "toy/metrics.jsonl", "a") as metrics:
        metrics.write('{"step": 600, "eval/succ')  # a run still writing its next line
    assert load_run(tmp_path / "toy").rows == run.rows
    s = run_stats(run.config, run.rows, threshold=0.9)
    assert s.evaluations == 5  # 250 repeats the evaluation at 200
    assert s.final == pytest.approx((0.5 + 1.0 + 0.5) / 3)
    assert s.average == pytest.approx((0.5 + 1.0 + 0.5) / 3)  # 100 and 200: not after 200
    assert s.max == 1.0  # the 1.0 at step 100 was before the reward was used
    assert (s.first_step, s.queries_at_first) == (400, 40)
    assert s.wall_s_at_first == pytest.approx(100 / 100 + 100 / 50 + 50 / 50 + 50 / 100 + 100 / 25)
    assert s.wall_s == pytest.approx(8.5 + 100 / 100)
    assert (s.steps, s.queries) == (500, 50)
    low = run_stats(run.config, run.rows, threshold=0.5)
    assert (low.first_step, low.wall_s_at_first) == (300, pytest.approx(4.5))
    # Fewer than three evaluations: the final success is the mean of those there are.
    short = run_stats(TOY, TOY_ROWS[:2])
    assert short.final == 0.5 and short.average is None and short.first_step is None
    group = group_stats([s, short])
    assert (group.seeds, group.reached) == (2, 1)
    assert group.final.mean == pytest.approx((2 / 3 + 0.5) / 2)
    assert group.final.std == pytest.approx(abs(2 / 3 - 0.5) / 2)
    assert spread([None, None]).mean is None


def test_iqm_by_hand() -> None:
    assert iqm([8, 1, 7, 2, 6, 3, 5, 4]) == pytest.approx((3 + 4 + 5 + 6) / 4)
    assert iqm([0, 0, 1, 10]) == pytest.approx(0.5)
    assert iqm([0, 1, 5]) == pytest.approx(2.0)  # under four scores nothing is cut
    assert iqm_score(np.array([[0, 0, 1, 10], [1, 2, 3, 4]])).tolist() == [0.5, 2.5]


def test_stratified_bootstrap_is_deterministic_and_resamples_within_tasks() -> None:
    scores = {"a": [0.1, 0.5, 0.9, 0.3], "b": [1.0, 0.8, 0.6], "c": [0.0, 0.2]}
    for statistic in (mean_score, iqm_score):
        first = stratified_bootstrap(scores, statistic)
        assert first == stratified_bootstrap(scores, statistic)
        assert first.low <= first.estimate <= first.high and first.low < first.high
    pooled = [x for task in scores.values() for x in task]
    assert stratified_bootstrap(scores, mean_score).estimate == pytest.approx(np.mean(pooled))
    # One seed per task: every resample draws the same runs, so the interval is a point.
    single = stratified_bootstrap({"a": [0.2], "b": [0.6]}, mean_score)
    assert (single.low, single.estimate, single.high) == pytest.approx((0.4, 0.4, 0.4))


def test_write_report_writes_every_file_it_links(bench: Path, tmp_path: Path) -> None:
    judged = _write_run(tmp_path / "runs/toy/goalladder/seed0", TOY, TOY_ROWS)
    (judged / "goals").mkdir()
    for picture in ("targets", "ratings"):
        Image.new("RGB", (8, 8)).save(judged / "goals" / f"{picture}.png")
    out = tmp_path / "report"
    report = write_report([bench, tmp_path / "runs"], out)
    assert report == out / "report.md"
    for name in (
        "success_cartpole.png",
        "success_toy.png",
        "success_vs_queries_toy.png",  # the oracle asks no judge: no cartpole one
        "aggregate.png",
        "report.json",
        "goals/toy_goalladder_seed0_targets.png",
        "goals/toy_goalladder_seed0_ratings.png",
    ):
        assert (out / name).is_file(), name
    assert not (out / "success_vs_queries_cartpole.png").exists()
    text = report.read_text()
    links = re.findall(r"\]\(([^)]+)\)", text)
    assert len(links) == 6 and all((out / link).is_file() for link in links)
    assert "oracle[sac.batch_size=32]" in text and "| 0.67 | 0.67 | 1.00 | 1/1 |" in text
    numbers = json.loads((out / "report.json").read_text())
    assert len(numbers["groups"]) == 3 and len(numbers["aggregate"]) == 3
    toy = next(g for g in numbers["groups"] if g["task"] == "toy")
    assert toy["config"]["eval_every"] == 100 and toy["runs"][0]["stats"]["first_step"] == 400


def test_no_run_directories_is_one_line_and_exit_2(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    (tmp_path / "empty").mkdir()
    for path in (tmp_path / "empty", tmp_path / "missing"):
        assert main([str(path), "--out", str(tmp_path / "out")]) == 2
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and err.startswith("goalladder: error: "), err
    assert not (tmp_path / "out").exists()
    with pytest.raises(SystemExit) as exit_:  # no --out: the parser's one line
        main([str(tmp_path / "empty")])
    assert exit_.value.code == 2 and capsys.readouterr().err.count("\n") == 1


def test_configs_of_other_code_versions_are_read_against_todays_schema() -> None:
    from goalladder.config import TrainConfig
    from goalladder.runs import to_jsonable

    today = to_jsonable(TrainConfig())
    older = json.loads(json.dumps(today))
    del older["eval_video"]  # an option added later, at its default
    older["goalladder"]["target_switch_margin"] = 0.0  # an option since removed
    older["judge"]["teacher"]["progress_scale"] = 30.0  # written resolved: cartpole's
    assert today["judge"]["teacher"]["progress_scale"] is None
    assert group_key(older) == group_key(today)
    older["goalladder"]["buffer_capacity"] = 25  # a real difference still keeps them apart
    assert group_key(older) != group_key(today)


def test_changed_settings_name_what_a_resume_would_change_and_nothing_else() -> None:
    """The rule a resume is refused by: the learned settings two configs disagree on, read
    as the report reads them (where a run writes or how fast it goes is not a change)."""
    from goalladder.config import TrainConfig
    from goalladder.learned import changed_settings
    from goalladder.runs import to_jsonable

    old = to_jsonable(TrainConfig())
    new = json.loads(json.dumps(old))
    new["torch_threads"], new["run_dir"], new["judge"]["cache"] = 7, "elsewhere", False
    assert changed_settings(old, new) == []
    new["steps"] = old["steps"] * 2
    new["goalladder"]["buffer_capacity"] = 25
    assert changed_settings(old, new) == [
        ("goalladder.buffer_capacity", old["goalladder"]["buffer_capacity"], 25),
        ("steps", old["steps"], old["steps"] * 2),
    ]
    assert [n for n, _, _ in changed_settings(old, new, allowed=frozenset({"steps"}))] == [
        "goalladder.buffer_capacity"
    ]
    # Another method's section is not compared: the oracle reads no GoalLadder setting.
    old["method"] = new["method"] = "oracle"
    assert [n for n, _, _ in changed_settings(old, new)] == ["steps"]


def test_the_sections_a_method_reads_are_config_sections() -> None:
    from goalladder.config import TrainConfig
    from goalladder.methods import METHOD_SECTIONS, METHODS

    sections = {name for name, value in vars(TrainConfig()).items() if hasattr(value, "__dict__")}
    assert sections >= METHOD_SECTIONS
    assert all(spec.sections <= METHOD_SECTIONS for spec in METHODS.values())
    assert METHODS["oracle"].sections == frozenset()
    assert "goalladder" in METHODS["goalladder-buffer5"].sections


def test_one_preset_on_two_suites_is_one_configuration_across_tasks() -> None:
    """The cpu preset sizes Gym and Metaworld runs differently and the teacher's scale is
    the task's: carried from task to task, the configuration is still one; a field set apart
    from the preset is what tells two apart."""
    from goalladder.methods import default_config
    from goalladder.report.collect import Run, group_runs, method_labels
    from goalladder.runs import to_jsonable

    configs = [to_jsonable(default_config(env, "goalladder", "cpu")) for env in
               ("cartpole", "drawer-close", "button-press-topdown")]  # fmt: skip
    assert configs[0]["goalladder"]["feedback_every"] != configs[1]["goalladder"]["feedback_every"]
    assert len({method_key(c) for c in configs}) == 1
    changed = json.loads(json.dumps(configs[1]))
    changed["goalladder"]["target_goals"] = 5
    assert method_key(changed) != method_key(configs[1])
    runs = [Run(Path(f"run{i}"), c, [], None, None) for i, c in enumerate([*configs, changed])]
    labels = sorted(set(method_labels(group_runs(runs)).values()))
    assert labels == [
        "goalladder[goalladder.target_goals=1]",
        "goalladder[goalladder.target_goals=5]",
    ]
