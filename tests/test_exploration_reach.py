"""benchmarks/exploration_reach.py: the pre-training runs it produces, how it counts an
episode's gain, and its bad input."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest
from benchmark_scripts import load_benchmark


def test_pretraining_jobs_take_the_preset_steps_or_their_own_folder(tmp_path):
    reach = load_benchmark("exploration_reach")
    preset = reach.preset_config("drawer-open", "oracle", "cpu")
    default = reach.pretrain_jobs(["drawer-open"], [0, 2], ["raw"], tmp_path, None)
    assert [run_dir for run_dir, _ in default] == [
        tmp_path / "drawer-open" / "raw" / f"seed{seed}" for seed in (0, 2)
    ]
    argv = default[0][1]
    assert argv[argv.index("--pretrain-steps") + 1] == str(preset.pretrain_steps)
    assert argv[argv.index("--steps") + 1] == str(preset.reward_starts)

    longer = reach.pretrain_jobs(["sweep-into"], [1], ["raw", "per-dimension"], tmp_path, 29000)
    assert [run_dir for run_dir, _ in longer] == [
        tmp_path / "sweep-into" / "raw-29000" / "seed1",
        tmp_path / "sweep-into" / "per-dimension-29000" / "seed1",
    ]
    argv = longer[1][1]
    assert argv[argv.index("--steps") + 1] == str(preset.seed_steps + 29000)
    assert argv[argv.index("--entropy-scale") + 1] == "per-dimension"

    random_only = reach.pretrain_jobs(["window-open"], [0], ["raw"], tmp_path, 0, 10000)
    run_dir, argv = random_only[0]
    assert run_dir == tmp_path / "window-open" / "raw-0-random10000" / "seed0"
    assert argv[argv.index("--seed-steps") + 1] == "10000"
    assert argv[argv.index("--steps") + 1] == "10000"


def test_an_episode_counts_in_the_phase_of_its_last_step_with_its_largest_gain():
    reach = load_benchmark("exploration_reach")
    progress = np.array([0.0, 0.3, 0.1, 0.5, 0.5, 0.2, 0.2, 0.9, 0.4])
    episodes = [np.arange(0, 3), np.arange(3, 5), np.arange(5, 9)]
    phases = reach.gains_by_phase(progress, episodes, seed_end=3, pretrain_end=5)
    assert phases["random"] == [pytest.approx(0.3)]  # rows 0-2: the peak, not the end
    assert phases["pre-training"] == [0.0]  # rows 3-4 end before step 5
    assert phases["after"] == [pytest.approx(0.7)]


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["--pretrain", "cartpole"], "not a Metaworld task: cartpole"),
        (["--pretrain", "drawer-open", "--pretrain-steps", "-1"], "--pretrain-steps must be >= 0"),
        ([], "give run directories"),
    ],
)
def test_bad_input_exits_2_before_any_run(argv, message, monkeypatch, capsys, tmp_path):
    reach = load_benchmark("exploration_reach")
    monkeypatch.setattr(sys, "argv", ["exploration_reach.py", "--root", str(tmp_path), *argv])
    with pytest.raises(SystemExit) as exit_info:
        reach.main()
    assert exit_info.value.code == 2
    assert message in capsys.readouterr().err
    assert not list(Path(tmp_path).iterdir())
