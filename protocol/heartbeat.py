"""A process's heartbeat on `proc/<role>/heartbeat`: proof that it is scheduled.

A liveliness token shows that a session is connected; a process stopped by SIGSTOP (or
starved) keeps its connection, and its token, until zenoh's lease expires (10 s). A
heartbeat stops at once: consumers time it out after 3.5 of its periods (CANopen's rule: a
consumer's timeout above the producer's period). `beat(now_s)` is called often; it publishes
when due.
"""

from __future__ import annotations

from . import keys, session
from . import messages as msg
from .codec import Encoder

TIMEOUT_PERIODS = 3.5  # a consumer's timeout, in the producer's periods


class Heartbeat:
    def __init__(self, bus: session.Bus, role: str, hz: float) -> None:
        self._pub = bus.publisher(keys.PROC_HEARTBEAT, role=role)
        self._enc = Encoder(msg.HEARTBEAT, role)
        self.period_s = 1.0 / hz
        self._next_s = 0.0

    def beat(self, now_s: float) -> None:
        if now_s >= self._next_s:
            self._pub.put(self._enc.encode({"period_ms": self.period_s * 1e3}))
            late = now_s - self._next_s > self.period_s  # then the schedule restarts from now
            self._next_s = (now_s if late else self._next_s) + self.period_s
