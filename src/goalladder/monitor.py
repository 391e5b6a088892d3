"""Metrics to ``metrics.jsonl``, TensorBoard, and a progress bar."""

from __future__ import annotations

import json
import math
import time
import uuid
from collections import defaultdict
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import numpy as np
from tqdm import tqdm

from goalladder.runs import write_text_atomic


def _step(line: str) -> float:
    """A log line's step; a line a crash cut short reads as past any checkpoint."""
    try:
        return float(json.loads(line)["step"])
    except (ValueError, KeyError, TypeError):
        return math.inf


def _scalar(value: Any) -> float:
    return float(value.item() if hasattr(value, "item") else value)


class MetricsLogger:
    """Appends one JSON object per log line; on resume, drops lines past the checkpoint."""

    def __init__(
        self,
        run_dir: Path,
        *,
        resume_step: int,
        tensorboard: bool = True,
        wandb: WandbSettings | None = None,
    ) -> None:
        self.path = run_dir / "metrics.jsonl"
        if resume_step and self.path.exists():
            lines = self.path.read_text().splitlines()
            kept = [line for line in lines if _step(line) <= resume_step]
            write_text_atomic(self.path, "".join(line + "\n" for line in kept))
        elif not resume_step:
            self.path.unlink(missing_ok=True)
        self._file = open(self.path, "a", buffering=1)  # noqa: SIM115 - closed in close()
        self._tb: Any = None
        if tensorboard:
            from torch.utils.tensorboard import SummaryWriter

            # purge_step discards events a crashed run wrote after its last checkpoint.
            self._tb = SummaryWriter(str(run_dir / "tb"), purge_step=resume_step or None)
        self._wandb: Any = None
        if wandb is not None:
            self._wandb = wandb.start(run_dir)

    def log(self, step: int, metrics: dict[str, Any]) -> dict[str, float]:
        row = {"step": step}
        for key, value in metrics.items():
            number = _scalar(value)
            row[key] = number if math.isfinite(number) else None  # type: ignore[assignment]
            if self._tb is not None and math.isfinite(number):
                self._tb.add_scalar(key, number, step)
        if self._wandb is not None:
            self._wandb.log({k: v for k, v in row.items() if v is not None}, step=step)
        self._file.write(json.dumps(row) + "\n")
        return {k: v for k, v in row.items() if v is not None}

    def log_picture(self, tag: str, path: Path, step: int) -> None:
        """A PNG the run wrote (the goal buffer, the target strip) into TensorBoard."""
        if self._tb is None or not path.exists():
            return
        import imageio.v2 as imageio

        self._tb.add_image(tag, np.asarray(imageio.imread(path))[..., :3], step, dataformats="HWC")

    def log_video(self, tag: str, frames: list[np.ndarray], step: int, fps: int = 30) -> None:
        """An evaluation rollout as an animated GIF in TensorBoard's image tab (encoded here,
        so no video library is needed)."""
        if self._tb is None or not frames:
            return
        import io

        import imageio.v2 as imageio
        from tensorboard.compat.proto.summary_pb2 import Summary

        buffer = io.BytesIO()
        imageio.mimsave(buffer, list(frames), format="GIF", duration=1 / fps, loop=0)
        h, w = frames[0].shape[:2]
        image = Summary.Image(
            height=h, width=w, colorspace=3, encoded_image_string=buffer.getvalue()
        )
        summary = Summary(value=[Summary.Value(tag=tag, image=image)])
        self._tb._get_file_writer().add_summary(summary, step)

    def close(self) -> None:
        self._file.close()
        if self._tb is not None:
            self._tb.close()
        if self._wandb is not None:
            self._wandb.finish()


class WandbSettings:
    """An optional Weights & Biases run mirroring the log lines (``--wandb``). The run's id
    is kept in RUN_DIR/wandb_id, so a resumed run continues the same W&B run; the mode
    (online / offline) is W&B's own (``WANDB_MODE``), and the config it gets is the run's
    config.json (which holds no key)."""

    def __init__(self, project: str, name: str, config: dict[str, Any]) -> None:
        self.project, self.name, self.config = project, name, config

    def start(self, run_dir: Path) -> Any:
        try:
            import wandb
        except ImportError:
            raise RuntimeError("--wandb needs wandb: pip install wandb") from None
        id_file = run_dir / "wandb_id"
        run_id = id_file.read_text().strip() if id_file.exists() else uuid.uuid4().hex[:12]
        id_file.write_text(run_id)
        return wandb.init(
            project=self.project,
            name=self.name,
            id=run_id,
            resume="allow",
            dir=str(run_dir),
            config=self.config,
        )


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


class PhaseTimers:
    """Wall time per phase of the step, for the log's time breakdown."""

    def __init__(self) -> None:
        self.seconds: dict[str, float] = defaultdict(float)

    @contextmanager
    def __call__(self, phase: str) -> Iterator[None]:
        start = time.perf_counter()
        yield
        self.seconds[phase] += time.perf_counter() - start

    def add(self, phases: dict[str, float]) -> None:
        for phase, seconds in phases.items():
            self.seconds[phase] += seconds

    def drain(self, steps: int) -> dict[str, float]:
        """Milliseconds per env step by phase since the last drain."""
        out = {f"time/{k}_ms": 1000.0 * v / max(steps, 1) for k, v in self.seconds.items()}
        self.seconds.clear()
        return out
