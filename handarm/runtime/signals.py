"""SIGINT/SIGTERM turn into a stop request that the process's loop polls.

The handler only sets a flag: it must not take a lock (an Event.set() in the handler deadlocks
when the signal lands while the main thread waits on the same Event).
"""

from __future__ import annotations

import signal
import time
from types import FrameType


class StopFlag:
    """Set by SIGINT or SIGTERM (or by the program itself); loops check `is_set`."""

    def __init__(self) -> None:
        self._stop = False
        self.signal: int | None = None

    def install(self) -> StopFlag:
        for sig in (signal.SIGINT, signal.SIGTERM):
            signal.signal(sig, self._handle)
        return self

    def _handle(self, signum: int, frame: FrameType | None) -> None:
        self.signal = signum
        self._stop = True

    def set(self) -> None:
        self._stop = True

    def is_set(self) -> bool:
        return self._stop

    def wait(self, timeout: float) -> bool:
        """Sleep up to `timeout` s (a signal cuts it short at the next 10 ms); returns is_set."""
        end = time.monotonic() + timeout
        while not self._stop and (left := end - time.monotonic()) > 0:
            time.sleep(min(left, 0.01))
        return self._stop
