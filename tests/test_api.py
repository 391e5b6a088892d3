"""The Python API: train a run from a config, load its policy without its replay or reward."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

import goalladder
from goalladder.envs import make_env
from goalladder.errors import ConfigError
from goalladder.runs import to_jsonable


def test_train_then_load_policy_acts_like_the_trained_agent(tmp_path):
    cfg = goalladder.default_config("cartpole", "oracle", "debug")
    cfg.steps, cfg.run_dir, cfg.progress_bar = 300, tmp_path / "run", False
    result = goalladder.train(cfg)
    assert result.run_dir == tmp_path / "run" and result.summary["steps"] == 300
    assert result.final_success is not None

    loaded, state = goalladder.load_run(result.run_dir)
    assert loaded == cfg and state["step"] == 300
    assert goalladder.load_run(result.run_dir, progress="distance")[0] == cfg
    with pytest.raises(ConfigError, match="stores distance progress"):
        goalladder.load_run(result.run_dir, progress="shaped")

    policy = goalladder.load_policy(result.run_dir)
    env = make_env("cartpole", seed=0, frame_size=32)
    obs, _ = env.reset(seed=0)
    action = policy(obs)
    assert action.shape == env.action_space.shape and np.all(np.abs(action) <= 1)
    assert policy(np.stack([obs, obs])).shape == (2, *env.action_space.shape)
    # The same action as the checkpoint's agent in evaluation (the mean, squashed).
    from goalladder.runner import build_agent
    from goalladder.runs import load_checkpoint

    agent = build_agent(cfg, env, torch.device("cpu"))
    agent.load_state_dict(load_checkpoint(result.run_dir)["agent"])
    expected = agent.act(torch.as_tensor(obs).unsqueeze(0), sample=False)[0].numpy()
    assert np.allclose(action, expected, atol=1e-6)


@pytest.mark.parametrize(
    ("load", "saved", "missing", "damaged"),
    [
        (goalladder.load_policy, "policy.pt", "holds no policy", "cannot load"),
        (goalladder.load_run, "checkpoint.pt", "holds no run", "checkpoint"),
    ],
)
def test_loaders_refuse_what_is_not_a_run(tmp_path, load, saved, missing, damaged):
    with pytest.raises(ConfigError, match=missing):
        load(tmp_path)
    (tmp_path / saved).write_bytes(b"not a checkpoint")
    for foreign in ("{}", "[1, 2]", "not json"):  # one line each, no traceback
        (tmp_path / "config.json").write_text(foreign)
        with pytest.raises(ConfigError, match="not a GoalLadder run's config") as error:
            load(tmp_path)
        assert "\n" not in str(error.value)
    cfg = goalladder.default_config("cartpole", "oracle", "debug")
    (tmp_path / "config.json").write_text(json.dumps(to_jsonable(cfg)))
    with pytest.raises(ConfigError, match=damaged):
        load(tmp_path)
