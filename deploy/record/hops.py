"""End-to-end and per-hop latency from the origin timestamps every message carries.

One control cycle's messages share the origin_ns of the controllers' state sample that
started it (SPEC.md, "Encoding"); each message's t_ns is when its sender sent it. The hops
are send-to-send, so that they add up to the end-to-end latency exactly, and each includes
the transport and the receiving process's work:

    state      ctrl/puma/state sampled (origin) -> sys/state sent        (servo_comm up)
    solve      sys/state sent -> sys/setpoint sent                        (kinematics)
    forward    sys/setpoint sent -> ctrl/puma/setpoint sent               (servo_comm down)
    deliver    ctrl/puma/setpoint sent -> received and validated by the controller

The controller reports, in its next ControllerState, the origin_ns and the receive time of
the set-point it applied (setpoint_origin_ns, setpoint_rx_ns). All times are one host's
monotonic clock: on several hosts only end-to-end (one controller clock) stays meaningful.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from typing import Any

import numpy as np

HOPS = ("state", "solve", "forward", "deliver")
PERCENTILES = {"p50": 50, "p90": 90, "p99": 99}


def percentiles_us(values_ns: Sequence[float] | np.ndarray) -> dict[str, float]:
    """p50, p90, p99 and max in microseconds (empty: zeros and count 0)."""
    v = np.asarray(values_ns, dtype=float) * 1e-3
    if v.size == 0:
        return {**dict.fromkeys(PERCENTILES, 0.0), "max": 0.0, "count": 0}
    out: dict[str, Any] = {k: float(np.percentile(v, p)) for k, p in PERCENTILES.items()}
    out["max"] = float(v.max())
    out["count"] = int(v.size)
    return out


class LatencyJoin:
    """Feed it the messages' timestamps (in any order); `summary()` joins them by origin."""

    def __init__(self, window_ns: tuple[int, int] | None = None) -> None:
        """`window_ns`: join only the cycles whose origin_ns lies within it (None: all)."""
        self.window_ns = window_ns
        self.sent: dict[str, dict[int, int]] = {k: {} for k in ("sys", "setpoint", "ctrl")}
        self.applied: dict[int, int] = {}  # origin_ns -> controller receive time

    def add(self, topic: str, m: dict[str, Any]) -> None:
        """One decoded message and its topic (handarm/<deployment>/...); others are ignored."""
        if topic.endswith("/ctrl/puma/state"):
            if m["setpoint_origin_ns"] > 0:
                self.applied[m["setpoint_origin_ns"]] = m["setpoint_rx_ns"]
        elif topic.endswith("/sys/state"):
            self.sent["sys"][m["origin_ns"]] = m["t_ns"]
        elif topic.endswith("/sys/setpoint"):
            self.sent["setpoint"][m["origin_ns"]] = m["t_ns"]
        elif topic.endswith("/ctrl/puma/setpoint"):
            self.sent["ctrl"][m["origin_ns"]] = m["t_ns"]

    def add_all(self, messages: Iterable[tuple[str, dict[str, Any]]]) -> LatencyJoin:
        for topic, m in messages:
            self.add(topic, m)
        return self

    def samples(self) -> dict[str, np.ndarray]:
        """Per origin that completed the loop: end_to_end and every hop (ns arrays)."""
        lo, hi = self.window_ns or (0, 2**63)
        origins = [o for o in self.applied if lo <= o <= hi
                   and all(o in self.sent[k] for k in ("sys", "setpoint", "ctrl"))]
        o = np.array(sorted(origins), dtype=np.int64)
        sys_t = np.array([self.sent["sys"][x] for x in o], dtype=np.int64)
        sp_t = np.array([self.sent["setpoint"][x] for x in o], dtype=np.int64)
        ctrl_t = np.array([self.sent["ctrl"][x] for x in o], dtype=np.int64)
        rx = np.array([self.applied[x] for x in o], dtype=np.int64)
        return {"origin": o, "end_to_end": rx - o, "state": sys_t - o, "solve": sp_t - sys_t,
                "forward": ctrl_t - sp_t, "deliver": rx - ctrl_t}

    def summary(self) -> dict[str, Any]:
        s = self.samples()
        return {"end_to_end": percentiles_us(s["end_to_end"]),
                "hops": {h: percentiles_us(s[h]) for h in HOPS}}
