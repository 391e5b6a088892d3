"""GoalLadder: incremental goal discovery with vision-language models."""

import os
from typing import TYPE_CHECKING, Any

# torch's CPU threads otherwise spin while they wait for work: when another job holds a core,
# two such threads slowed a cpu-preset run from ~60 to ~4 env steps/s on two cores. Passive
# waiting must be chosen before torch starts its thread pool (the user's choice is kept).
os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

from goalladder.headless import choose_gl_backend

# MuJoCo reads MUJOCO_GL once, at import: set a headless backend before any submodule or
# user script imports it (the user's own choice is kept).
choose_gl_backend()

__version__ = "0.1.0"

__all__ = ["RunResult", "default_config", "load_policy", "load_run", "train"]

if TYPE_CHECKING:
    from goalladder.api import RunResult, load_policy, load_run, train
    from goalladder.methods import default_config


def __getattr__(name: str) -> Any:
    """The public names, imported when first used: the command line imports this package,
    and a bad option must be answered before torch is loaded (goalladder.preflight)."""
    if name in ("RunResult", "load_policy", "load_run", "train"):
        from goalladder import api

        return getattr(api, name)
    if name == "default_config":
        from goalladder.methods import default_config

        return default_config
    raise AttributeError(f"module 'goalladder' has no attribute {name!r}")
