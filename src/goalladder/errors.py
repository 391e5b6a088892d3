"""Errors that end a command with one line: exit status 2 before any compute (bad input),
1 for a run that had to stop mid-way."""

from __future__ import annotations

from typing import Any, get_args


class ConfigError(ValueError):
    """A configuration that cannot run (one-line message)."""


class RunHalted(RuntimeError):
    """A run that had to stop mid-way (a full or unwritable run directory, a diverged
    update): one line, exit status 1, and the last good checkpoint kept for a rerun."""


def check_choice(name: str, value: object, choices: Any) -> Any:
    """``value`` if it is one of the options of the Literal type ``choices``, else a
    ValueError naming ``name`` and the options."""
    options = get_args(choices)
    if value not in options:
        raise ValueError(f"{name} must be one of {', '.join(options)}, got {value!r}")
    return value
