"""GoalLadder: incremental goal discovery with vision-language models."""

__version__ = "0.1.0"
