"""Finding and loading the S3D HowTo100M weights (models/s3d.py is the network).

The checkpoint and its word dictionary are not downloaded here: they are read from a
directory the user gives, or $GOALLADDER_S3D_WEIGHTS.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import torch

from goalladder.models.s3d import S3D, S3DWeightsError

S3D_WEIGHTS_ENV = "GOALLADDER_S3D_WEIGHTS"
CHECKPOINT_FILE = "s3d_howto100m.pth"
DICT_FILE = "s3d_dict.npy"
_SOURCE = (
    f"{CHECKPOINT_FILE} and {DICT_FILE} come from the S3D_HowTo100M release "
    "(github.com/antoine77340/S3D_HowTo100M)"
)


def s3d_weights_dir(weights: Path | None) -> Path:
    """The directory holding the checkpoint and dictionary: ``weights``, else
    $GOALLADDER_S3D_WEIGHTS; raises :class:`S3DWeightsError` when it or a file is missing."""
    if weights is None:
        env = os.environ.get(S3D_WEIGHTS_ENV)
        if not env:
            raise S3DWeightsError(
                f"no S3D weights: give a directory or set ${S3D_WEIGHTS_ENV} ({_SOURCE})"
            )
        weights = Path(env)
    weights = Path(weights).expanduser()
    if not weights.is_dir():
        raise S3DWeightsError(
            f"S3D weights directory {weights} does not exist (set ${S3D_WEIGHTS_ENV}; {_SOURCE})"
        )
    missing = [f for f in (CHECKPOINT_FILE, DICT_FILE) if not (weights / f).is_file()]
    if missing:
        raise S3DWeightsError(f"{weights} lacks {' and '.join(missing)} ({_SOURCE})")
    return weights


def _one_line(message: str, limit: int = 400) -> str:
    line = " ".join(message.split())
    return line if len(line) <= limit else line[: limit - 3] + "..."


def _shape_of(state: dict[str, torch.Tensor], key: str, path: Path) -> tuple[int, ...]:
    if key not in state:
        raise S3DWeightsError(f"{path} is not an S3D HowTo100M state dict: no {key}")
    return tuple(state[key].shape)


def _check_fit(model: S3D, state: dict[str, torch.Tensor], path: Path) -> None:
    """One line naming what does not fit (batch-norm step counters may be absent: torch
    fills them in for old checkpoints)."""
    own = model.state_dict()
    missing = [k for k in own if k not in state and not k.endswith("num_batches_tracked")]
    unexpected = [k for k in state if k not in own]
    wrong = [
        f"{k} {tuple(state[k].shape)} (model: {tuple(v.shape)})"
        for k, v in own.items()
        if k in state and tuple(state[k].shape) != tuple(v.shape)
    ]
    problems = []
    for what, keys in (("missing", missing), ("unexpected", unexpected), ("wrong shape", wrong)):
        if keys:
            more = f" and {len(keys) - 3} more" if len(keys) > 3 else ""
            problems.append(f"{what}: {', '.join(keys[:3])}{more}")
    if problems:
        raise S3DWeightsError(f"{path} does not fit the S3D model: {'; '.join(problems)}")


def load_s3d(weights_dir: Path, device: torch.device | str = "cpu") -> S3D:
    """The S3D model of ``weights_dir``'s s3d_howto100m.pth and s3d_dict.npy, in eval mode.

    The sizes the loader cannot know in advance (vocabulary, embedding widths, channel
    multiplier) are read from the checkpoint's tensors; every tensor must then fit exactly.
    """
    weights_dir = s3d_weights_dir(weights_dir)
    ckpt, dict_path = weights_dir / CHECKPOINT_FILE, weights_dir / DICT_FILE
    try:
        state = torch.load(ckpt, map_location="cpu", weights_only=True)
        words = np.load(dict_path, allow_pickle=False)  # an array of str: no pickle needed
    except Exception as e:
        raise S3DWeightsError(
            _one_line(f"cannot read {weights_dir}: {type(e).__name__}: {e}")
        ) from e
    if not isinstance(state, dict):
        raise S3DWeightsError(f"{ckpt} is not a state dict ({type(state).__name__})")
    if words.ndim != 1 or words.dtype.kind != "U":
        raise S3DWeightsError(f"{dict_path} is not a 1-d array of words ({words.dtype})")

    vocab_size, word_dim = _shape_of(state, "text_module.word_embd.weight", ckpt)
    text_hidden = _shape_of(state, "text_module.fc1.weight", ckpt)[0]
    embed_dim = _shape_of(state, "fc.weight", ckpt)[0]
    width = _shape_of(state, "conv1.conv1.weight", ckpt)[0] / 64
    model = S3D(
        [str(w) for w in words.tolist()],
        vocab_size=vocab_size,
        word_dim=word_dim,
        text_hidden=text_hidden,
        embed_dim=embed_dim,
        width=width,
    )
    _check_fit(model, state, ckpt)
    try:
        model.load_state_dict(state, strict=True)
    except RuntimeError as e:
        raise S3DWeightsError(_one_line(f"{ckpt} does not fit the S3D model: {e}")) from e
    return model.to(device).eval()
