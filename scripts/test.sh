#!/usr/bin/env bash
# The test command: set up if needed, then lint, type-check and run the test suite.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh >/dev/null
export MUJOCO_GL="${MUJOCO_GL:-egl}"
.venv/bin/ruff check src tests benchmarks
.venv/bin/mypy
.venv/bin/pytest -p no:cacheprovider "$@"
