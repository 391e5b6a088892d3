"""The run directory: what a run is, where it stands, and how it resumes.

Layout of ``runs/<env>/<method>/seed<k>/``::

    config.json        the resolved configuration (no secrets: keys live in the environment)
    meta.json          command line, git commit, package versions, host
    metrics.jsonl      one JSON object per log line
    tb/                TensorBoard events
    checkpoint.pt      the latest checkpoint, replaced atomically
    checkpoint.prev.pt the one before it, resumed from if the latest cannot be read
    frames.u8          the replay's frames, memory-mapped (image-reward methods)
    goals/             goal-buffer pictures and the rating plot (GoalLadder)
    vlm_queries.jsonl  the judge's query log (real VLM judges)
    summary.json       final and best evaluation success, steps, wall time
"""

from __future__ import annotations

import dataclasses
import errno
import io
import json
import logging
import os
import platform
import shutil
import subprocess
import sys
import uuid
from collections.abc import Callable
from importlib import metadata
from pathlib import Path
from typing import Any

import numpy as np

logger = logging.getLogger(__name__)

CHECKPOINT = "checkpoint.pt"
PREVIOUS_CHECKPOINT = "checkpoint.prev.pt"
RUN_ID = "run_id"  # who paid: the answer cache credits a resumed run with its own answers
POLICY = "policy.pt"  # the actor alone, tensors and ints only: loadable with weights_only=True
PACKAGES = (
    "goalladder",
    "torch",
    "numpy",
    "gymnasium",
    "metaworld",
    "mujoco",
    "google-genai",
    "openai",
    "anthropic",
)


class RunDirError(Exception):
    """The run directory cannot be used (one-line message)."""


def prepare_run_dir(path: Path) -> Path:
    """Create the run directory and prove it is writable, before any compute."""
    try:
        path.mkdir(parents=True, exist_ok=True)
        probe = path / ".write-test"
        probe.write_text("ok")
        probe.unlink()
    except OSError as error:
        raise RunDirError(f"run directory {path} is not writable: {error.strerror}") from error
    return path


def to_jsonable(value: Any) -> Any:
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        return {f.name: to_jsonable(getattr(value, f.name)) for f in dataclasses.fields(value)}
    if isinstance(value, Path):
        return str(value)
    if isinstance(value, dict):
        return {str(k): to_jsonable(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [to_jsonable(v) for v in value]
    if isinstance(value, float) and value == float("inf"):
        return "inf"
    return value


def write_json_atomic(path: Path, payload: Any) -> None:
    write_text_atomic(path, json.dumps(to_jsonable(payload), indent=2, sort_keys=True) + "\n")


def update_json(path: Path, update: Callable[[Any], Any], empty: Any, indent: int = 2) -> Any:
    """Rewrite the JSON file at ``path`` as ``update`` of what it holds (``empty`` where there
    is none yet, or it is empty) and return that. Under an exclusive lock on the file's
    folder, so scripts that end at the same moment and merge rows into one file each keep
    theirs (one would otherwise write over the other's); the write is atomic."""
    import fcntl

    path.parent.mkdir(parents=True, exist_ok=True)
    folder = os.open(path.parent, os.O_RDONLY)
    try:
        fcntl.flock(folder, fcntl.LOCK_EX)
        text = path.read_text() if path.exists() else ""
        current = json.loads(text) if text.strip() else empty
        updated = update(current)
        write_text_atomic(path, json.dumps(updated, indent=indent) + "\n")
        return updated
    finally:
        os.close(folder)  # and with it the lock


def write_text_atomic(path: Path, text: str) -> None:
    """The whole new text or the old file, never half of either (a failed write leaves no
    temporary file behind)."""
    tmp = path.with_name(path.name + ".tmp")
    try:
        tmp.write_text(text)
        os.replace(tmp, path)
    except OSError:
        tmp.unlink(missing_ok=True)
        raise


def run_id(run_dir: Path) -> str:
    """The run's id, made when the run starts (and anew by ``--fresh``), kept in RUN_DIR."""
    path = run_dir / RUN_ID
    if not path.exists():
        run_dir.mkdir(parents=True, exist_ok=True)
        tmp = path.with_name(f"{RUN_ID}.{os.getpid()}.tmp")
        tmp.write_text(uuid.uuid4().hex)
        try:
            _link_or_copy(tmp, path)  # the first writer wins; a racing one reads its id
        except FileExistsError:
            pass
        finally:
            tmp.unlink(missing_ok=True)
    return path.read_text().strip()


def git_commit() -> str | None:
    try:
        here = Path(__file__).resolve().parent
        out = subprocess.run(
            ["git", "rev-parse", "HEAD"],
            cwd=here,
            capture_output=True,
            text=True,
            timeout=5,
            check=False,
        )
        return out.stdout.strip() or None
    except (OSError, subprocess.SubprocessError):
        return None


def package_versions() -> dict[str, str | None]:
    versions: dict[str, str | None] = {}
    for name in PACKAGES:
        try:
            versions[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            versions[name] = None
    return versions


def write_run_metadata(run_dir: Path, config: Any) -> None:
    import torch  # here and below, not at the top: the start-up checks use this module

    write_json_atomic(run_dir / "config.json", config)
    write_json_atomic(
        run_dir / "meta.json",
        {
            "argv": sys.argv,
            "git_commit": git_commit(),
            "packages": package_versions(),
            "python": sys.version.split()[0],
            "platform": platform.platform(),
            "cuda": torch.cuda.get_device_name(0) if torch.cuda.is_available() else None,
        },
    )


def save_checkpoint(run_dir: Path, state: dict[str, Any], name: str = CHECKPOINT) -> None:
    """Write the checkpoint to a temporary file, fsync it, then rename over the old one:
    a crash at any moment leaves either the previous checkpoint or the new one, whole. The
    run's checkpoint also keeps the one before it (a hard link, so never a moment without
    a checkpoint.pt), to resume from should the latest be damaged later. A failed write
    (full disk) removes its temporary file and raises OSError, the old files untouched."""
    path = run_dir / name
    tmp = path.with_name(path.name + ".tmp")
    import torch

    buffer = io.BytesIO()
    torch.save(state, buffer)  # in memory first: torch's writer hides a full disk's OSError
    try:
        with open(tmp, "wb") as handle:
            handle.write(buffer.getbuffer())
            handle.flush()
            os.fsync(handle.fileno())
        if name == CHECKPOINT and path.exists():
            keep = run_dir / (PREVIOUS_CHECKPOINT + ".tmp")
            keep.unlink(missing_ok=True)
            _link_or_copy(path, keep)
            os.replace(keep, run_dir / PREVIOUS_CHECKPOINT)
        os.replace(tmp, path)
    except OSError:
        tmp.unlink(missing_ok=True)
        raise


def _link_or_copy(source: Path, target: Path) -> None:
    try:
        os.link(source, target)
    except OSError as error:
        if error.errno not in (errno.EPERM, errno.EXDEV, errno.EOPNOTSUPP, errno.EMLINK):
            raise
        shutil.copyfile(source, target)  # a file system without hard links


def has_checkpoint(run_dir: Path) -> bool:
    return (run_dir / CHECKPOINT).exists() or (run_dir / PREVIOUS_CHECKPOINT).exists()


def last_checkpoint_step(run_dir: Path) -> int | None:
    """The step of the checkpoint a rerun would resume from (None: none readable)."""
    try:
        state = load_checkpoint(run_dir, quiet=True)
    except CheckpointError:
        return None
    return None if state is None else int(state["step"])


_LOCKS: dict[Path, int] = {}  # run directory -> the open lock file this process holds


def lock_run_dir(run_dir: Path) -> None:
    """Hold RUN_DIR/.lock for as long as this process trains in it: a second trainer on the
    same directory (another shell, a sweep rerun racing a stray run) is refused with one line
    instead of both writing. The OS releases the lock when the process dies, even by kill -9."""
    import fcntl

    key = run_dir.resolve()
    if key in _LOCKS:
        return
    fd = os.open(run_dir / ".lock", os.O_RDWR | os.O_CREAT, 0o644)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        os.close(fd)
        raise RunDirError(f"another trainer is running in {run_dir}") from None
    _LOCKS[key] = fd


def unlock_run_dir(run_dir: Path) -> None:
    fd = _LOCKS.pop(run_dir.resolve(), None)
    if fd is not None:
        os.close(fd)


class CheckpointError(ValueError):
    """A checkpoint that cannot be read (one-line message)."""


# What a checkpoint holds besides tensors and Python containers: numpy arrays (frames, the
# goal buffer, the replay's columns). Nothing else may be unpickled from a run directory,
# which may come from someone else: weights_only loading runs no code from the file.
_SAFE_GLOBALS: list[Any] = [
    np._core.multiarray._reconstruct,  # type: ignore[attr-defined]
    np.ndarray,
    np.dtype,
    bytes,  # an array's raw data, as some numpy versions pickle it
    *(type(np.dtype(t)) for t in (np.bool_, np.uint8, np.int32, np.int64, np.float32, np.float64)),
]


def load_checkpoint(run_dir: Path, *, quiet: bool = False) -> dict[str, Any] | None:
    """The checkpoint a run resumes from: the latest, or, when that one is damaged
    (truncated, overwritten), the previous one with a warning; None for a new run."""
    latest, previous = run_dir / CHECKPOINT, run_dir / PREVIOUS_CHECKPOINT
    if not latest.exists() and not previous.exists():
        return None
    try:
        return _read_checkpoint(latest)
    except CheckpointError as error:
        if not previous.exists():
            raise
        try:
            state = _read_checkpoint(previous)
        except CheckpointError:
            raise error from None
        if not quiet:
            logger.warning(
                "goalladder: warning: %s; using the previous one, %s (step %d)",
                error,
                previous.name,
                state["step"],
            )
        return state


def _read_checkpoint(path: Path) -> dict[str, Any]:
    if not path.exists():
        raise CheckpointError(f"{path} is missing")
    import torch

    try:
        with torch.serialization.safe_globals(_SAFE_GLOBALS):
            state = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as error:  # truncated, foreign, or holding objects we do not load
        why = (
            "not a checkpoint, or one holding objects other than tensors and arrays"
            if str(error).startswith("Weights only load failed")
            else (str(error).strip().splitlines() or [type(error).__name__])[0][:200]
        )
        raise CheckpointError(f"cannot read {path}: {why}") from None
    if not isinstance(state, dict) or "step" not in state:
        raise CheckpointError(f"{path} is not a GoalLadder checkpoint")
    return state


def clear_run(run_dir: Path) -> None:
    """``--fresh``: forget everything a previous run left in the directory."""
    for name in (
        CHECKPOINT,
        PREVIOUS_CHECKPOINT,
        POLICY,
        RUN_ID,
        "metrics.jsonl",
        "summary.json",
        "frames.u8",
        "vlm_queries.jsonl",
    ):
        (run_dir / name).unlink(missing_ok=True)
    for sub in ("tb", "goals"):
        folder = run_dir / sub
        if folder.is_dir():
            for item in sorted(folder.rglob("*"), reverse=True):
                item.unlink() if item.is_file() else item.rmdir()
            folder.rmdir()
