"""What a VLM judge is shown: the paper's prompt (appendix B) and the two frames as PNG.

Every provider sends the same message: ``"Image 1:"``, the first frame, ``"Image 2:"``, the
second frame, then :func:`build_prompt`. The answer asked for is a JSON object
``{"reasoning": "...", "answer": 1 | 2 | 0}`` (0: no difference or unsure), which
:mod:`goalladder.judges.parse` reads back, also from free text.
"""

from __future__ import annotations

import io

import numpy as np
from PIL import Image

from goalladder.judges.base import Query

# Part of every cache key: change it whenever the wording or the answer format changes.
PROMPT_VERSION = "goalladder-v1"

IMAGE_LABELS = ("Image 1:", "Image 2:")

_TEMPLATE = """The goal {instruction}.

Answer the following questions:
1. What is shown in Image 1?
2. What is shown in Image 2?
3. Is there any difference between Image 1 and Image 2 in terms of achieving the goal?
4. Is the goal better achieved in Image 1 or in Image 2? Explain your reasoning.

If the goal is better achieved in Image 2 than it is in Image 1, the answer is 2; if it is \
better achieved in Image 1, the answer is 1; if there is no difference, or you are unsure, the \
answer is 0. Finish your reply with a JSON object on a line of its own, in this exact form:
{{"reasoning": "<your answers to the questions above>", "answer": <1, 2 or 0>}}"""

# JSON schema of the answer, for the providers' structured output ("reasoning" first, so the
# model reasons before it answers).
ANSWER_SCHEMA: dict[str, object] = {
    "type": "object",
    "properties": {
        "reasoning": {"type": "string"},
        "answer": {"type": "integer", "enum": [1, 2, 0]},
    },
    "required": ["reasoning", "answer"],
    "additionalProperties": False,
}


def build_prompt(instruction: str) -> str:
    """The paper's template with the task's instruction, e.g. "is pole balanced upright"."""
    return _TEMPLATE.format(instruction=instruction.strip().rstrip("."))


def message_parts(query: Query, min_image_size: int) -> list[str | bytes]:
    """The message of a query in order: label, PNG, label, PNG, prompt (text is ``str``,
    images are PNG ``bytes``); each provider wraps the parts in its own JSON."""
    return [
        IMAGE_LABELS[0],
        encode_frame_png(query.first.frame, min_image_size),
        IMAGE_LABELS[1],
        encode_frame_png(query.second.frame, min_image_size),
        build_prompt(query.instruction),
    ]


def upscale_factor(height: int, width: int, min_image_size: int) -> int:
    """Smallest whole factor that brings the shorter side to at least ``min_image_size``."""
    shorter = max(1, min(height, width))
    return max(1, -(-min_image_size // shorter))


def encode_frame_png(frame: np.ndarray, min_image_size: int = 256) -> bytes:
    """PNG bytes of an (H, W, 3) uint8 frame, upscaled by a whole factor (nearest neighbour,
    so pixels stay crisp) when smaller than ``min_image_size``: VLMs see little in 64 px."""
    pixels = np.ascontiguousarray(frame, dtype=np.uint8)
    if pixels.ndim != 3 or pixels.shape[2] != 3:
        raise ValueError(f"expected an (H, W, 3) frame, got shape {pixels.shape}")
    factor = upscale_factor(pixels.shape[0], pixels.shape[1], min_image_size)
    if factor > 1:
        pixels = np.repeat(np.repeat(pixels, factor, axis=0), factor, axis=1)
    buffer = io.BytesIO()
    Image.fromarray(pixels).save(buffer, format="PNG")
    return buffer.getvalue()


def decode_png(data: bytes) -> np.ndarray:
    """(H, W, 3) uint8 pixels of a PNG (or any image PIL reads)."""
    with Image.open(io.BytesIO(data)) as image:
        return np.asarray(image.convert("RGB"), dtype=np.uint8)
