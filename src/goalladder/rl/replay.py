"""Replay buffer of state transitions, with an optional frame and latent per transition.

States, actions, rewards and terminal flags live in host arrays that are the single source of
truth; on the CPU the tensors handed to SAC share their memory (no copy at all), on a GPU a
device mirror is brought up to date with one copy of the new rows before each sample.

Frames (uint8, the reward encoder's resolution) are the frame of the state *reached* by each
transition: the learned reward of (s_t, a_t) is a function of o_{t+1}. They go to a
:class:`FrameStore`, memory-mapped on disk when it is given a path, so the page cache holds
what fits in RAM and the rest stays on disk (200k frames of 256 px are 39 GB).
"""

from __future__ import annotations

import errno
import os
from pathlib import Path
from typing import Any

import numpy as np
import torch

from goalladder.rl.sac import Batch


def _reserve(path: Path, size: int) -> None:
    """Make ``path`` at least ``size`` bytes with its blocks allocated now: a full disk is
    then an OSError here, before any compute, rather than a SIGBUS when a memory-mapped
    page is first written hours later."""
    new = not path.exists()
    fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
    try:
        if os.fstat(fd).st_size < size:
            try:
                os.posix_fallocate(fd, 0, size)
            except OSError as error:
                if error.errno not in (errno.EOPNOTSUPP, errno.EINVAL):
                    if new:
                        path.unlink(missing_ok=True)
                    raise
                os.ftruncate(fd, size)  # a file system without fallocate: sparse, as before
    finally:
        os.close(fd)


class FrameStore:
    """A ring of ``capacity`` uint8 frames, in RAM or memory-mapped from ``path``."""

    def __init__(self, capacity: int, frame_shape: tuple[int, int, int], path: Path | None) -> None:
        self.capacity = capacity
        self.frame_shape = frame_shape
        self.path = path
        shape = (capacity, *frame_shape)
        if path is None:
            self.frames: np.ndarray = np.zeros(shape, dtype=np.uint8)
        else:
            path.parent.mkdir(parents=True, exist_ok=True)
            # The frames of a run being resumed are kept (never start the file over); a
            # resumed run with more steps has a larger ring, so the file grows.
            _reserve(path, int(np.prod(shape)))
            self.frames = np.memmap(str(path), dtype=np.uint8, mode="r+", shape=shape)

    def __setitem__(self, index: int, frame: np.ndarray) -> None:
        self.frames[index] = frame

    def __getitem__(self, index: Any) -> np.ndarray:
        return self.frames[index]

    @property
    def bytes_per_frame(self) -> int:
        return int(np.prod(self.frame_shape))

    def flush(self) -> None:
        if isinstance(self.frames, np.memmap):
            self.frames.flush()

    def state_dict(self) -> dict[str, object]:
        # A memory-mapped store is its own file; only a RAM store travels in the checkpoint.
        self.flush()
        return {"frames": None if self.path is not None else self.frames.copy()}

    def load_state_dict(self, state: dict) -> None:
        if state.get("frames") is not None:
            self.frames[:] = state["frames"]


class ReplayBuffer:
    def __init__(
        self,
        capacity: int,
        obs_dim: int,
        act_dim: int,
        *,
        device: str | torch.device = "cpu",
        frame_shape: tuple[int, int, int] | None = None,
        frame_path: Path | None = None,
        latent_dim: int = 0,
    ) -> None:
        self.capacity = capacity
        self.device = torch.device(device)
        self.obs = np.zeros((capacity, obs_dim), dtype=np.float32)
        self.next_obs = np.zeros((capacity, obs_dim), dtype=np.float32)
        self.action = np.zeros((capacity, act_dim), dtype=np.float32)
        self.reward = np.zeros((capacity, 1), dtype=np.float32)
        self.env_reward = np.zeros((capacity, 1), dtype=np.float32)
        self.not_done = np.ones((capacity, 1), dtype=np.float32)
        self.progress = np.full(capacity, np.nan, dtype=np.float32)  # analysis only
        self.episode = np.zeros(capacity, dtype=np.int64)
        self.frames = (
            FrameStore(capacity, frame_shape, frame_path) if frame_shape is not None else None
        )
        self.latents = np.zeros((capacity, latent_dim), dtype=np.float32) if latent_dim else None
        self.total_added = 0
        self._mirror: dict[str, torch.Tensor] = {}
        self._mirrored_upto = 0  # total_added at the last device copy
        self._rebuild_mirror()

    # -- bookkeeping -------------------------------------------------------------------------
    def __len__(self) -> int:
        return min(self.total_added, self.capacity)

    @property
    def next_index(self) -> int:
        return self.total_added % self.capacity

    def stored_indices(self) -> np.ndarray:
        """Indices of the stored transitions, oldest first."""
        if self.total_added <= self.capacity:
            return np.arange(self.total_added)
        return (np.arange(self.capacity) + self.next_index) % self.capacity

    def bytes_per_transition(self) -> int:
        """RAM the buffer holds per transition (frames counted only when not memory-mapped)."""
        arrays = [getattr(self, n) for n in self._SAVED if getattr(self, n) is not None]
        per_row = sum(a.itemsize * int(np.prod(a.shape[1:])) for a in arrays)
        if self.frames is not None and self.frames.path is None:
            per_row += self.frames.bytes_per_frame
        return per_row

    # -- writing -------------------------------------------------------------------------------
    def add(
        self,
        obs: np.ndarray,
        action: np.ndarray,
        reward: float,
        next_obs: np.ndarray,
        terminated: bool,
        *,
        env_reward: float = 0.0,
        episode: int = 0,
        frame: np.ndarray | None = None,
        latent: np.ndarray | None = None,
        progress: float = float("nan"),
    ) -> int:
        i = self.next_index
        self.obs[i] = obs
        self.action[i] = action
        self.reward[i] = reward
        self.env_reward[i] = env_reward
        self.next_obs[i] = next_obs
        self.not_done[i] = 0.0 if terminated else 1.0
        self.progress[i] = progress
        self.episode[i] = episode
        if self.frames is not None and frame is not None:
            self.frames[i] = frame
        if self.latents is not None and latent is not None:
            self.latents[i] = latent
        self.total_added += 1
        return i

    def set_rewards(self, rewards: np.ndarray) -> None:
        """Overwrite every stored reward (relabelling), index-aligned with the storage."""
        n = len(self)
        self.reward[:n, 0] = rewards[:n]
        self._mirrored_upto = -1  # the whole reward column changed

    def set_rewards_at(self, indices: np.ndarray, rewards: np.ndarray) -> None:
        """Overwrite the rewards of some stored transitions (e.g. an episode-end reward)."""
        self.reward[np.asarray(indices), 0] = rewards
        self._mirrored_upto = -1

    # -- sampling -----------------------------------------------------------------------------
    _COLUMNS = ("obs", "action", "reward", "next_obs", "not_done")

    def _rebuild_mirror(self) -> None:
        for name in self._COLUMNS:
            host = torch.from_numpy(getattr(self, name))
            self._mirror[name] = host if self.device.type == "cpu" else host.to(self.device)
        self._mirrored_upto = self.total_added

    def _sync_mirror(self) -> None:
        if self.device.type == "cpu" or self._mirrored_upto == self.total_added:
            return
        if self._mirrored_upto < 0 or self.total_added - self._mirrored_upto >= self.capacity:
            self._rebuild_mirror()
            return
        rows = np.arange(self._mirrored_upto, self.total_added) % self.capacity
        index = torch.from_numpy(rows).to(self.device)
        for name in self._COLUMNS:
            fresh = torch.from_numpy(getattr(self, name)[rows]).to(self.device, non_blocking=True)
            self._mirror[name].index_copy_(0, index, fresh)
        self._mirrored_upto = self.total_added

    def stored_obs(self) -> torch.Tensor:
        """Every stored observation, on the buffer's device (for state-entropy rewards)."""
        self._sync_mirror()
        return self._mirror["obs"][: len(self)]

    def sample(self, batch_size: int, generator: torch.Generator | None = None) -> Batch:
        self._sync_mirror()
        device = self.device if generator is None else generator.device
        idx = torch.randint(0, len(self), (batch_size,), device=device, generator=generator)
        idx = idx.to(self.device)
        m = self._mirror
        return Batch(
            obs=m["obs"][idx],
            action=m["action"][idx],
            reward=m["reward"][idx],
            next_obs=m["next_obs"][idx],
            not_done=m["not_done"][idx],
        )

    # -- checkpointing ------------------------------------------------------------------------
    _SAVED = (
        "obs",
        "next_obs",
        "action",
        "reward",
        "env_reward",
        "not_done",
        "progress",
        "episode",
        "latents",
    )

    def state_dict(self) -> dict[str, object]:
        n = len(self)
        state: dict[str, object] = {"total_added": self.total_added, "capacity": self.capacity}
        for name in self._SAVED:
            array = getattr(self, name)
            state[name] = None if array is None else array[:n].copy()
        state["frames"] = None if self.frames is None else self.frames.state_dict()
        return state

    def load_state_dict(self, state: dict) -> None:
        """A buffer of another capacity can take the state while the stored ring has not
        wrapped (its rows are then in the order they were added); a wrapped ring only
        goes back into one of its own capacity."""
        total, saved = int(state["total_added"]), len(state["obs"])
        stored_capacity = int(state.get("capacity", saved))
        wrapped = total > saved
        if (wrapped and stored_capacity != self.capacity) or saved > self.capacity:
            raise ValueError(
                f"the checkpoint's replay holds {saved:,} transitions in a ring of "
                f"{stored_capacity:,}; resume it with --replay-capacity {stored_capacity}"
            )
        self.total_added = total
        n = len(self)
        for name in self._SAVED:
            array = getattr(self, name)
            if array is not None and state.get(name) is not None:
                array[:n] = state[name]
        if self.frames is not None and state.get("frames") is not None:
            self.frames.load_state_dict(state["frames"])
        self._rebuild_mirror()


def whole_episodes(replay: dict[str, Any]) -> list[np.ndarray]:
    """Row indices of each episode a saved replay (``ReplayBuffer.state_dict()``) holds whole,
    in order; the last is left out, as it may still be running. For analysis of finished runs
    whose ring never wrapped (a wrapped ring no longer holds its first episodes)."""
    n = int(replay["total_added"])
    if n > int(replay["capacity"]):
        raise ValueError("the replay wrapped: its episodes are no longer whole")
    ids = np.asarray(replay["episode"][:n])
    starts = np.flatnonzero(np.r_[True, ids[1:] != ids[:-1]])
    return [np.arange(a, b) for a, b in zip(starts, np.r_[starts[1:], n], strict=True)][:-1]
