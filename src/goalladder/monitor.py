"""Metrics to ``metrics.jsonl``, TensorBoard, and a progress bar."""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

from tqdm import tqdm


def _scalar(value: Any) -> float:
    return float(value.item() if hasattr(value, "item") else value)


class MetricsLogger:
    """Appends one JSON object per log line; on resume, drops lines past the checkpoint."""

    def __init__(self, run_dir: Path, *, resume_step: int, tensorboard: bool = True) -> None:
        self.path = run_dir / "metrics.jsonl"
        if resume_step and self.path.exists():
            kept = [
                line
                for line in self.path.read_text().splitlines()
                if line.strip() and json.loads(line).get("step", 0) <= resume_step
            ]
            self.path.write_text("".join(line + "\n" for line in kept))
        elif not resume_step:
            self.path.unlink(missing_ok=True)
        self._file = open(self.path, "a", buffering=1)  # noqa: SIM115 - closed in close()
        self._tb: Any = None
        if tensorboard:
            from torch.utils.tensorboard import SummaryWriter

            # purge_step discards events a crashed run wrote after its last checkpoint.
            self._tb = SummaryWriter(str(run_dir / "tb"), purge_step=resume_step or None)

    def log(self, step: int, metrics: dict[str, Any]) -> dict[str, float]:
        row = {"step": step}
        for key, value in metrics.items():
            number = _scalar(value)
            row[key] = number if math.isfinite(number) else None  # type: ignore[assignment]
            if self._tb is not None and math.isfinite(number):
                self._tb.add_scalar(key, number, step)
        self._file.write(json.dumps(row) + "\n")
        return {k: v for k, v in row.items() if v is not None}

    def close(self) -> None:
        self._file.close()
        if self._tb is not None:
            self._tb.close()


class ProgressBar:
    """steps/s, last evaluation success, VLM queries and ETA."""

    def __init__(self, total: int, initial: int, enabled: bool, description: str) -> None:
        self._bar = tqdm(
            total=total,
            initial=initial,
            disable=not enabled,
            desc=description,
            unit="step",
            dynamic_ncols=True,
            smoothing=0.05,
        )
        self._fields: dict[str, str] = {}

    def update(self, n: int = 1) -> None:
        self._bar.update(n)

    def show(self, **fields: Any) -> None:
        for key, value in fields.items():
            self._fields[key] = f"{value:.2f}" if isinstance(value, float) else str(value)
        self._bar.set_postfix(self._fields, refresh=False)

    def close(self) -> None:
        self._bar.close()
