"""GoalLadder: incremental goal discovery with vision-language models."""

from goalladder.headless import choose_gl_backend

# MuJoCo reads MUJOCO_GL once, at import: set a headless backend before any submodule or
# user script imports it (the user's own choice is kept).
choose_gl_backend()

__version__ = "0.1.0"
