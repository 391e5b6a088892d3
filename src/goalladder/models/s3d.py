"""S3D-G video-text model of HowTo100M (MIL-NCE), the embedding model behind RoboCLIP.

The module tree and parameter names are those the public ``s3d_howto100m.pth`` checkpoint
was saved from, so the checkpoint loads with ``load_state_dict(strict=True)``:

- video tower: a space-to-depth input (2x2x2 blocks folded into channels), separable 3D
  convolutions (spatial 1xkxk then temporal kx1x1, each with batch norm and ReLU), nine
  inception blocks with self-gating, global average pooling, then a linear layer to 512;
- text tower: 300-d word2vec embeddings of at most 16 words (token 0 pads), a linear
  layer with ReLU, max-pooling over the words, then a linear layer to 512.

Text and video are compared by the dot product of their embeddings. ``width`` scales every
channel count of the video tower; it exists so that tests can build a tiny model, and the
default (1.0) is the checkpoint's architecture.
"""

from __future__ import annotations

import math
import re
from collections.abc import Sequence

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

EMBED_DIM = 512
VOCAB_SIZE = 66250  # rows of the checkpoint's word-embedding table (row 0 pads)
WORD_DIM = 300
TEXT_HIDDEN = 2048
MAX_WORDS = 16

# (1x1, 3x3 reduce, 3x3, 3x3 reduce, 3x3, pool proj) of each inception block, in order.
_INCEPTION: tuple[tuple[str, tuple[int, int, int, int, int, int]], ...] = (
    ("mixed_3b", (64, 96, 128, 16, 32, 32)),
    ("mixed_3c", (128, 128, 192, 32, 96, 64)),
    ("mixed_4b", (192, 96, 208, 16, 48, 64)),
    ("mixed_4c", (160, 112, 224, 24, 64, 64)),
    ("mixed_4d", (128, 128, 256, 24, 64, 64)),
    ("mixed_4e", (112, 144, 288, 32, 64, 64)),
    ("mixed_4f", (256, 160, 320, 32, 128, 128)),
    ("mixed_5b", (256, 160, 320, 32, 128, 128)),
    ("mixed_5c", (384, 192, 384, 48, 128, 128)),
)


class S3DWeightsError(ValueError):
    """The S3D weights cannot be found or do not fit the model (one-line message)."""


# -- video tower ---------------------------------------------------------------------------


class STConv3D(nn.Module):
    """Conv3d + BN + ReLU; ``separable`` splits a kxkxk kernel into 1xkxk then kx1x1."""

    def __init__(
        self,
        c_in: int,
        c_out: int,
        kernel: tuple[int, int, int],
        *,
        padding: tuple[int, int, int] = (0, 0, 0),
        separable: bool = False,
    ) -> None:
        super().__init__()
        self.separable = separable
        kt, kh, kw = kernel
        pt, ph, pw = padding
        if separable:
            self.conv1 = nn.Conv3d(c_in, c_out, (1, kh, kw), padding=(0, ph, pw), bias=False)
            self.bn1 = nn.BatchNorm3d(c_out)
            self.conv2 = nn.Conv3d(c_out, c_out, (kt, 1, 1), padding=(pt, 0, 0), bias=False)
            self.bn2 = nn.BatchNorm3d(c_out)
        else:
            self.conv1 = nn.Conv3d(c_in, c_out, kernel, padding=padding, bias=False)
            self.bn1 = nn.BatchNorm3d(c_out)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        x = F.relu(self.bn1(self.conv1(x)))
        if self.separable:
            x = F.relu(self.bn2(self.conv2(x)))
        return x


class SelfGating(nn.Module):
    """S3D-G feature gating: channels scaled by a sigmoid of their space-time mean."""

    def __init__(self, channels: int) -> None:
        super().__init__()
        self.fc = nn.Linear(channels, channels)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        gate = torch.sigmoid(self.fc(x.mean(dim=(2, 3, 4))))
        return gate[:, :, None, None, None] * x


class TFSamePool3d(nn.Module):
    """Max-pooling padded the way the checkpoint was ported from TensorFlow: ``k - s`` zeros
    split before/after each axis, then ``ceil_mode`` (inputs are post-ReLU, so zero padding
    never wins over a real value)."""

    def __init__(self, kernel: tuple[int, int, int], stride: tuple[int, int, int]) -> None:
        super().__init__()
        pads: list[int] = []
        for k, s in zip(reversed(kernel), reversed(stride), strict=True):  # W, H, T for F.pad
            total = max(k - s, 0)
            pads += [total // 2, total - total // 2]
        self.pads = tuple(pads)
        self.pool = nn.MaxPool3d(kernel, stride, ceil_mode=True)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.pool(F.pad(x, self.pads))


class InceptionBlock(nn.Module):
    """Four branches (1x1; 1x1 then 3x3x3; 1x1 then 3x3x3; pool then 1x1), each gated."""

    def __init__(self, c_in: int, channels: Sequence[int]) -> None:
        super().__init__()
        c0, c1a, c1b, c2a, c2b, c3 = channels
        self.conv_b0 = STConv3D(c_in, c0, (1, 1, 1))
        self.conv_b1_a = STConv3D(c_in, c1a, (1, 1, 1))
        self.conv_b1_b = STConv3D(c1a, c1b, (3, 3, 3), padding=(1, 1, 1), separable=True)
        self.conv_b2_a = STConv3D(c_in, c2a, (1, 1, 1))
        self.conv_b2_b = STConv3D(c2a, c2b, (3, 3, 3), padding=(1, 1, 1), separable=True)
        self.maxpool_b3 = nn.MaxPool3d(3, stride=1, padding=1)
        self.conv_b3_b = STConv3D(c_in, c3, (1, 1, 1))
        self.gating_b0 = SelfGating(c0)
        self.gating_b1 = SelfGating(c1b)
        self.gating_b2 = SelfGating(c2b)
        self.gating_b3 = SelfGating(c3)
        self.output_dim = c0 + c1b + c2b + c3

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        b0 = self.gating_b0(self.conv_b0(x))
        b1 = self.gating_b1(self.conv_b1_b(self.conv_b1_a(x)))
        b2 = self.gating_b2(self.conv_b2_b(self.conv_b2_a(x)))
        b3 = self.gating_b3(self.conv_b3_b(self.maxpool_b3(x)))
        return torch.cat((b0, b1, b2, b3), dim=1)


def space_to_depth(x: torch.Tensor) -> torch.Tensor:
    """(B, C, T, H, W) -> (B, 8C, T/2, H/2, W/2), the 2x2x2 offsets outermost in channels."""
    b, c, t, h, w = x.shape
    x = x.view(b, c, t // 2, 2, h // 2, 2, w // 2, 2)
    x = x.permute(0, 3, 5, 7, 1, 2, 4, 6)
    return x.reshape(b, 8 * c, t // 2, h // 2, w // 2)


# -- text tower ----------------------------------------------------------------------------


class WordTokenizer:
    """Sentences to word ids: lowercase, words are runs of word characters and apostrophes,
    words not in the dictionary are dropped, then cut or zero-padded to ``max_words``.
    The dictionary's i-th word has id i + 1; id 0 pads."""

    _WORD = re.compile(r"[\w']+")

    def __init__(self, words: Sequence[str], max_words: int = MAX_WORDS) -> None:
        self.ids = {str(word): i + 1 for i, word in enumerate(words)}
        self.max_words = max_words

    def __len__(self) -> int:
        return len(self.ids)

    def words_of(self, sentence: str) -> list[str]:
        return self._WORD.findall(sentence.lower())

    def __call__(self, sentences: Sequence[str]) -> torch.Tensor:
        out = torch.zeros(len(sentences), self.max_words, dtype=torch.long)
        for row, sentence in enumerate(sentences):
            ids = [self.ids[w] for w in self.words_of(sentence) if w in self.ids]
            ids = ids[: self.max_words]
            out[row, : len(ids)] = torch.tensor(ids, dtype=torch.long)
        return out


class SentenceEmbedding(nn.Module):
    """Word ids (N, max_words) -> text embeddings (N, embed_dim)."""

    def __init__(self, vocab_size: int, word_dim: int, hidden: int, embed_dim: int) -> None:
        super().__init__()
        self.word_embd = nn.Embedding(vocab_size, word_dim)
        self.fc1 = nn.Linear(word_dim, hidden)
        self.fc2 = nn.Linear(hidden, embed_dim)

    def forward(self, ids: torch.Tensor) -> torch.Tensor:
        x = F.relu(self.fc1(self.word_embd(ids)))
        return self.fc2(x.max(dim=1).values)  # padding positions take part, as in training


# -- preprocessing -------------------------------------------------------------------------


def sample_frame_indices(n_frames: int, stride: int = 4, max_frames: int | None = 32) -> np.ndarray:
    """Positions of the episode's frames that make its video.

    Every ``stride``-th frame from the first, as RoboCLIP samples its 128-step episodes (32
    frames). With ``max_frames``, a longer episode takes a wider stride, ``ceil(n / max)``,
    so that the video still spans the whole episode (500 steps: every 16th frame, 32 frames).
    The video tower needs an even number of frames: an odd count gets the episode's last
    frame appended (the frame that shows how the episode ended).
    """
    if n_frames < 1:
        raise ValueError("an episode needs at least one frame")
    if stride < 1:
        raise ValueError(f"stride must be >= 1, got {stride}")
    if max_frames is not None and (max_frames < 2 or max_frames % 2):
        raise ValueError(f"max_frames must be even and >= 2, got {max_frames}")
    step = stride if max_frames is None else max(stride, math.ceil(n_frames / max_frames))
    idx = np.arange(0, n_frames, step)
    if len(idx) % 2:
        idx = np.append(idx, n_frames - 1)
    return idx


def frames_to_video(frames: np.ndarray, size: int, crop: float = 1.0) -> torch.Tensor:
    """uint8 frames (T, H, W, 3) -> float video (1, 3, T, size, size) in [0, 1]: the centre
    square (``crop`` of the shorter side) of each frame, resized to ``size``."""
    if frames.ndim != 4 or frames.shape[-1] != 3:
        raise ValueError(f"expected frames of shape (T, H, W, 3), got {frames.shape}")
    x = torch.from_numpy(np.ascontiguousarray(frames)).permute(0, 3, 1, 2).float() / 255.0
    h, w = x.shape[-2:]
    side = max(1, round(min(h, w) * crop))
    top, left = (h - side) // 2, (w - side) // 2
    x = x[:, :, top : top + side, left : left + side]
    if side != size:
        x = F.interpolate(x, size=(size, size), mode="bilinear", antialias=True)
        x = x.clamp_(0.0, 1.0)
    return x.permute(1, 0, 2, 3).unsqueeze(0)


# -- the model -----------------------------------------------------------------------------


def _scaled(channels: int, width: float) -> int:
    return max(1, int(channels * width + 0.5))


class S3D(nn.Module):
    """S3D-G with its text tower; ``forward`` embeds videos (B, 3, T, H, W) in [0, 1]."""

    def __init__(
        self,
        words: Sequence[str] = (),
        *,
        vocab_size: int = VOCAB_SIZE,
        word_dim: int = WORD_DIM,
        text_hidden: int = TEXT_HIDDEN,
        embed_dim: int = EMBED_DIM,
        max_words: int = MAX_WORDS,
        width: float = 1.0,
    ) -> None:
        super().__init__()
        if len(words) >= vocab_size:
            raise S3DWeightsError(
                f"the word dictionary has {len(words)} words but the embedding table only "
                f"{vocab_size - 1} (row 0 pads)"
            )
        self.tokenizer = WordTokenizer(words, max_words)
        self.width = width
        c64, c192 = _scaled(64, width), _scaled(192, width)
        self.conv1 = STConv3D(24, c64, (2, 4, 4), padding=(1, 2, 2))
        self.conv_2b = STConv3D(c64, c64, (1, 1, 1))
        self.conv_2c = STConv3D(c64, c192, (3, 3, 3), padding=(1, 1, 1), separable=True)
        self.gating = SelfGating(c192)
        self.maxpool_2a = TFSamePool3d((1, 3, 3), (1, 2, 2))
        self.maxpool_3a = TFSamePool3d((1, 3, 3), (1, 2, 2))
        self.maxpool_4a = TFSamePool3d((3, 3, 3), (2, 2, 2))
        self.maxpool_5a = TFSamePool3d((2, 2, 2), (2, 2, 2))
        c_in = c192
        for name, channels in _INCEPTION:
            block = InceptionBlock(c_in, [_scaled(c, width) for c in channels])
            self.add_module(name, block)
            c_in = block.output_dim
        self.fc = nn.Linear(c_in, embed_dim)
        self.text_module = SentenceEmbedding(vocab_size, word_dim, text_hidden, embed_dim)

    def forward(self, video: torch.Tensor) -> torch.Tensor:
        t, h, w = video.shape[-3:]
        if t % 2 or h % 2 or w % 2:
            raise ValueError(f"S3D needs an even number of frames, height and width: {t}x{h}x{w}")
        x = self.conv1(space_to_depth(video))
        x = x[:, :, 1:, 1:, 1:]  # with the (1, 2, 2) padding: TensorFlow's 'SAME' conv
        x = self.maxpool_2a(x)
        x = self.gating(self.conv_2c(self.conv_2b(x)))
        x = self.maxpool_3a(x)
        for name, _ in _INCEPTION:
            if name == "mixed_4b":
                x = self.maxpool_4a(x)
            elif name == "mixed_5b":
                x = self.maxpool_5a(x)
            x = self.get_submodule(name)(x)
        return self.fc(x.mean(dim=(2, 3, 4)))

    @property
    def device(self) -> torch.device:
        return self.fc.weight.device

    @torch.inference_mode()
    def embed_clip(self, frames: np.ndarray, *, size: int = 250, crop: float = 1.0) -> np.ndarray:
        """Embedding (embed_dim,) of frames (T, H, W, 3) uint8 taken as they are (T even)."""
        video = frames_to_video(frames, size, crop).to(self.device)
        return self(video)[0].float().cpu().numpy()

    def embed_video(
        self,
        frames: np.ndarray,
        *,
        stride: int = 4,
        max_frames: int | None = 32,
        size: int = 250,
        crop: float = 1.0,
    ) -> np.ndarray:
        """Embedding (embed_dim,) of an episode's frames (T, H, W, 3) uint8, sampled by
        :func:`sample_frame_indices`."""
        idx = sample_frame_indices(len(frames), stride, max_frames)
        return self.embed_clip(np.asarray(frames)[idx], size=size, crop=crop)

    @torch.inference_mode()
    def embed_text(self, sentences: Sequence[str]) -> np.ndarray:
        """Embeddings (N, embed_dim) of N sentences."""
        ids = self.tokenizer(sentences).to(self.device)
        return self.text_module(ids).float().cpu().numpy()
