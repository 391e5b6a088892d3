"""SIGTERM and SIGINT (Ctrl-C, a scheduler's preemption) as a request to stop a run.

The first signal asks the loop to stop at the end of the current episode: the checkpoint
written there is one an uninterrupted run passes through, so the rerun resumes exactly. A
second signal stops at once (the checkpoint then falls mid-episode, and the resumed run
starts a new episode where the uninterrupted one went on). Copies of one request that arrive
within a second of it count once: a Ctrl-C reaches a sweep's children both from the terminal
(their process group) and from the sweep, which passes every stop on to them.
"""

from __future__ import annotations

import signal
import sys
import time
from types import FrameType
from typing import Any

SIGNALS = (signal.SIGTERM, signal.SIGINT)
SAME_REQUEST_S = 1.0  # a signal this soon after the first is a copy of it, not a second one


class StopRequest:
    def __init__(self, same_request_s: float = SAME_REQUEST_S) -> None:
        self.at_episode_end = False
        self.now = False
        self.same_request_s = same_request_s
        self._first_at = 0.0
        self._previous: dict[int, Any] = {}

    def install(self) -> None:
        self._previous = {s: signal.signal(s, self._handle) for s in SIGNALS}

    def restore(self) -> None:
        for sig, handler in self._previous.items():
            signal.signal(sig, handler)
        self._previous = {}

    def _handle(self, signum: int, frame: FrameType | None) -> None:
        if self.at_episode_end:
            if time.monotonic() - self._first_at >= self.same_request_s:
                self.now = True
            return
        self.at_episode_end, self._first_at = True, time.monotonic()
        print(
            "goalladder: stopping at the end of this episode; signal again to stop now",
            file=sys.stderr,
            flush=True,
        )
