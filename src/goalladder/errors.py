"""Errors that end a command with one line: exit status 2 before any compute (bad input),
1 for a run that had to stop mid-way."""

from __future__ import annotations


class ConfigError(ValueError):
    """A configuration that cannot run (one-line message)."""


class RunHalted(RuntimeError):
    """A run that had to stop mid-way (a full or unwritable run directory, a diverged
    update): one line, exit status 1, and the last good checkpoint kept for a rerun."""
