"""Which settings of a run decide what it learns, read from any version's ``config.json``.

Two configurations learn the same thing when they agree on every field but the seed and the
settings in `IGNORED`, which change how a run is carried out (where it writes, how fast, how
often it logs) but not what it learns, and the sections of other methods than the run's (an
oracle run reads no GoalLadder setting). The report groups seeds by this; a resume refuses a
rerun that would change it. Configs written by other versions of the code are read against
today's schema: a field a config.json lacks (written before the option existed) reads as the
option's default, which by the project's rule reproduces the earlier behaviour; a field
today's code no longer has (an option since removed) is left out; the simulated teacher's
progress scale, once written resolved and now left to the task, reads as the task's.
"""

from __future__ import annotations

import functools
import json
from collections.abc import Mapping
from typing import Any

# Dotted names of the fields that do not change what a run learns.
IGNORED: frozenset[str] = frozenset(
    {
        "seed",
        "run_dir",
        "fresh",
        "progress_bar",
        "torch_threads",
        "device",
        "overlap_render",
        "log_every",
        "checkpoint_every",
        "wandb",  # where the log lines are mirrored
        "wandb_project",
        "eval_video",  # a GIF of the evaluation rollout: rendering, not learning
        "judge.cache",  # answers cached or asked again are the same answers
        "judge.cache_dir",
        "judge.api_key_env",  # where the key is read from, not which model answers
        # Frames encoded per call: chunking, not a different computation.
        "goalladder.relabel_batch_size",
        "rl_vlm_f.predict_batch_size",
        "vlm_rm.batch_size",
    }
)


def flatten(config: Mapping[str, Any], prefix: str = "") -> dict[str, Any]:
    """Nested sections as dotted names: {"sac": {"tau": 0.005}} -> {"sac.tau": 0.005}."""
    flat: dict[str, Any] = {}
    for name, value in config.items():
        if isinstance(value, Mapping):
            flat.update(flatten(value, f"{prefix}{name}."))
        else:
            flat[f"{prefix}{name}"] = value
    return flat


@functools.cache
def _schema_defaults() -> dict[str, Any]:
    from goalladder.config import TrainConfig
    from goalladder.runs import to_jsonable

    return flatten(to_jsonable(TrainConfig()))


def learned_config(config: Mapping[str, Any]) -> dict[str, Any]:
    """The config's fields that decide what a run learns (dotted names), read against
    today's schema (see the module's docstring)."""
    defaults = _schema_defaults()
    flat = flatten(config)
    fields = {name: flat.get(name, default) for name, default in defaults.items()}
    if fields.get("judge.teacher.progress_scale") is None:
        from goalladder.envs.registry import ENV_SPECS

        spec = ENV_SPECS.get(str(fields.get("env.name")))
        scale = None if spec is None else spec.progress_scale_of(fields["env.progress"])
        fields["judge.teacher.progress_scale"] = scale
    unread = _sections_not_read(str(fields.get("method")))
    return {
        name: value
        for name, value in fields.items()
        if name not in IGNORED and name.split(".", 1)[0] not in unread
    }


def _sections_not_read(method: str) -> frozenset[str]:
    """The method-specific sections a method does not read (none for a method since
    removed: its settings are all compared)."""
    from goalladder.methods import METHOD_SECTIONS, METHODS

    spec = METHODS.get(method)
    return frozenset() if spec is None else METHOD_SECTIONS - spec.sections


def shown(value: Any) -> str:
    """A setting's value as text: strings as they are, anything else as JSON. Two values are
    the same setting when their texts are equal (a tuple read back as a list included)."""
    return value if isinstance(value, str) else json.dumps(value, default=str)


def changed_settings(
    old: Mapping[str, Any], new: Mapping[str, Any], allowed: frozenset[str] = frozenset()
) -> list[tuple[str, Any, Any]]:
    """(name, old value, new value) of each learned setting two configs disagree on, by
    name, leaving out the names in ``allowed``."""
    before, after = learned_config(old), learned_config(new)
    return [
        (name, before.get(name), after[name])
        for name in sorted(after)
        if name not in allowed and shown(before.get(name)) != shown(after[name])
    ]
