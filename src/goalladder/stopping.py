"""SIGTERM and SIGINT (Ctrl-C, a scheduler's preemption) as a request to stop a run.

The first signal asks the loop to stop at the end of the current episode: the checkpoint
written there is one an uninterrupted run passes through, so the rerun resumes exactly. A
second signal stops at once (the checkpoint then falls mid-episode, and the resumed run
starts a new episode where the uninterrupted one went on). Copies of one request that arrive
within a second of it count once: a Ctrl-C reaches a sweep's children both from the terminal
(their process group) and from the sweep, which passes every stop on to them
(`SweepStop`).
"""

from __future__ import annotations

import contextlib
import signal
import subprocess
import sys
import threading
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


class SweepStop:
    """SIGTERM / SIGINT to a local sweep: no new run starts, and each running child is sent
    the signal, so it stops as a run stops (at the end of its episode; at a second signal,
    at once) while the sweep waits for it. Without this the sweep would die at once and take
    its children with it, losing their steps since the last checkpoint. A Ctrl-C reaches the
    children from the terminal too; the trainer counts the two copies as one request."""

    def __init__(self) -> None:
        self.requested = False
        self._children: set[subprocess.Popen[bytes]] = set()
        # Taken by the workers and by the handler, which runs in the main thread: the main
        # thread never holds it otherwise, so the handler cannot wait on itself.
        self._lock = threading.Lock()
        self._previous: dict[int, Any] = {}

    def install(self) -> None:
        if threading.current_thread() is threading.main_thread():  # signals need it
            self._previous = {s: signal.signal(s, self._handle) for s in SIGNALS}

    def restore(self) -> None:
        for sig, handler in self._previous.items():
            signal.signal(sig, handler)
        self._previous = {}

    def _handle(self, signum: int, frame: object) -> None:
        if not self.requested:
            self.requested = True
            print(
                "goalladder sweep: stopping: each running run stops at the end of its episode "
                "(checkpointed) and no new run starts; signal again to stop the runs now",
                file=sys.stderr,
                flush=True,
            )
        with self._lock:
            children = list(self._children)
        for child in children:
            with contextlib.suppress(ProcessLookupError):
                child.send_signal(signum)

    def start(self, command: list[str], **popen: Any) -> subprocess.Popen[bytes] | None:
        """The child, started and watched; None once a stop is requested."""
        with self._lock:
            if self.requested:
                return None
            child = subprocess.Popen(command, **popen)
            self._children.add(child)
            return child

    def done(self, child: subprocess.Popen[bytes]) -> None:
        with self._lock:
            self._children.discard(child)
