"""SIGTERM and SIGINT (Ctrl-C, a scheduler's preemption) as a request to stop a run.

The first signal asks the loop to stop at the end of the current episode: the checkpoint
written there is one an uninterrupted run passes through, so the rerun resumes exactly. A
second signal stops at once (the checkpoint then falls mid-episode, and the resumed run
starts a new episode where the uninterrupted one went on).
"""

from __future__ import annotations

import signal
import sys
from types import FrameType
from typing import Any

SIGNALS = (signal.SIGTERM, signal.SIGINT)


class StopRequest:
    def __init__(self) -> None:
        self.at_episode_end = False
        self.now = False
        self._previous: dict[int, Any] = {}

    def install(self) -> None:
        self._previous = {s: signal.signal(s, self._handle) for s in SIGNALS}

    def restore(self) -> None:
        for sig, handler in self._previous.items():
            signal.signal(sig, handler)
        self._previous = {}

    def _handle(self, signum: int, frame: FrameType | None) -> None:
        if self.at_episode_end:
            self.now = True
            return
        self.at_episode_end = True
        print(
            "goalladder: stopping at the end of this episode; signal again to stop now",
            file=sys.stderr,
            flush=True,
        )
