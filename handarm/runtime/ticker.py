"""The real-time tick loop shared by the emulator and the latency baseline's hardware relay.

Ticks are scheduled on absolute deadlines of the monotonic clock: after each step the loop
sleeps to the next deadline. A tick that starts more than one period late counts as an
overrun and the schedule restarts from now (late ticks are not caught up in a burst).
"""

from __future__ import annotations

import time
from collections.abc import Callable

from handarm.runtime.signals import StopFlag


def run_ticks(period_ns: int, step: Callable[[], None], stop: StopFlag,
              on_overrun: Callable[[], None] | None = None) -> int:
    """Call `step` once per `period_ns` until `stop` is set; returns the overrun count.

    `on_overrun` is called at each overrun as it happens (for a count reported while the loop
    runs, e.g. in the emulator's ControllerStatus).
    """
    if period_ns <= 0:
        raise ValueError(f"tick period {period_ns} ns: must be > 0")
    overruns = 0
    deadline = time.monotonic_ns()
    while not stop.is_set():
        step()
        deadline += period_ns
        now = time.monotonic_ns()
        if now - deadline > period_ns:
            overruns += 1
            deadline = now
            if on_overrun is not None:
                on_overrun()
        elif deadline > now:
            time.sleep((deadline - now) * 1e-9)
    return overruns
