"""Which frames of the latest episode discovery asks the judge about.

The paper draws the M frames uniformly from the episode. When the agent reaches the task's
state only briefly (a window pushed open for 30 of an episode's 500 steps, then let go),
M uniform draws miss it most of the time, and the episode is never seen again: read from a
window-open run's replay, the one episode that opened the window entered no frame in the
buffer.

``diverse`` (beyond the paper) picks the frames that cover the episode: farthest-point
sampling in pixels, seeded with the episode's first frame, so the first pick is the frame
that changed the most from the start and each next one the frame least like any picked
so far. Frames are compared at 32 px (area-averaged), whatever the run's frame size.
Nothing here reads ground truth; the picks depend on the frames only (no random draw).
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Literal

import numpy as np
import torch
import torch.nn.functional as F
from numpy.random import Generator

from goalladder.errors import check_choice

if TYPE_CHECKING:
    from goalladder.rl.replay import FrameStore

DiscoveryPicks = Literal["uniform", "diverse"]
COMPARE_SIZE = 32


def pick_frames(rule: DiscoveryPicks, frames: np.ndarray, count: int, rng: Generator) -> np.ndarray:
    """Positions in ``frames`` (N, H, W, 3) uint8, an episode in order, of the ``count``
    frames to ask about: drawn uniformly with replacement (paper), or ``diverse``."""
    return pick_episode_rows(rule, np.arange(len(frames)), frames, count, rng)


def pick_episode_rows(
    rule: DiscoveryPicks,
    episode: np.ndarray,
    store: FrameStore | np.ndarray,
    count: int,
    rng: Generator,
) -> np.ndarray:
    """Rows of a frame ``store`` to ask about, among an ``episode``'s rows (in its order, a
    wrapped ring included). The uniform draw reads no frame: a memory-mapped store is read
    only where the rule looks at the frames."""
    check_choice("discovery picks", rule, DiscoveryPicks)
    if rule == "uniform":
        return rng.choice(episode, size=count)
    return episode[farthest_point_picks(store[episode], count)]


@torch.inference_mode()
def farthest_point_picks(frames: np.ndarray, count: int) -> np.ndarray:
    """Farthest-point sampling seeded with the first frame: each pick is the frame farthest
    (in 32 px pixels) from the first frame and every earlier pick. Distinct positions while
    the episode has distinct frames, then repeats of the farthest."""
    if len(frames) == 0 or count < 1:
        raise ValueError(f"need a non-empty episode and count >= 1, got {len(frames)}, {count}")
    x = torch.from_numpy(np.ascontiguousarray(frames)).permute(0, 3, 1, 2).float().div_(255.0)
    size = min(COMPARE_SIZE, x.shape[-1])
    x = F.interpolate(x, size=(size, size), mode="area").flatten(1)
    nearest = (x - x[0]).norm(dim=1)  # distance of each frame to the nearest chosen one
    picks: list[int] = []
    for _ in range(count):
        pick = int(torch.argmax(nearest))
        picks.append(pick)
        nearest = torch.minimum(nearest, (x - x[pick]).norm(dim=1))
    return np.asarray(picks, dtype=np.int64)
