"""`handarm bench emulator`: the emulated hardware in real time, measured from the bus.

Starts a router and the emulator (real clock) as processes, holds every controller with
set-points at the set-point period from a driver in this process, and reports:
the servo tick period (from the puma state messages' send times t_ns, the emulator's
monotonic clock) p50/p99/max, the overruns the emulator counted, its CPU use (user + system
time from /proc over wall time), and the wall-clock time from the last set-point sent to the
first state reporting SAFE_HOLD over `--trials` watchdog trips (each followed by a reset).
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from typing import Any

import numpy as np

from handarm.console import ProgressLine, table
from handarm.protocol import keys, session
from handarm.protocol import messages as msg
from handarm.protocol.codec import DecodeStats, Encoder, new_epoch
from handarm.runtime.net import free_port, wait_listening
from handarm.runtime.procstat import cpu_seconds

DEPLOYMENT = "bench"


class Driver:
    """Holds the three controllers with set-points; watches their states."""

    def __init__(self, zs: Any, watchdog_s: float) -> None:
        bus = session.Bus(zs, DEPLOYMENT)
        self.pub = {c: bus.publisher(keys.CTRL_SETPOINT, c) for c in msg.CONTROLLERS}
        self.cmd = {c: bus.publisher(keys.CTRL_COMMAND, c) for c in msg.CONTROLLERS}
        epoch = new_epoch()  # one sender, one epoch: a reset's owns the set-points after it
        self.enc = {c: Encoder(msg.SETPOINT, "bench", epoch=epoch,
                               joints=msg.CONTROLLER_JOINTS[c]) for c in msg.CONTROLLERS}
        self.enc_cmd = {c: Encoder(msg.CONTROLLER_COMMAND, "bench", epoch=epoch)
                        for c in msg.CONTROLLERS}
        self.sub = bus.subscriber(keys.CTRL_STATE)
        self.status_sub = bus.subscriber(keys.CTRL_STATUS)
        self.overruns = 0
        self.stats = DecodeStats()
        self.latest: dict[str, dict] = {}
        self.puma_t: list[int] = []
        self.puma_mode: list[tuple[int, str]] = []
        self.watchdog_s = watchdog_s

    def drain(self) -> None:
        while (sample := self.sub.try_recv()) is not None:
            c = str(sample.key_expr).split("/")[-2]
            m = self.stats.decode(msg.CONTROLLER_STATE, sample.payload.to_bytes(),
                                  joints=msg.CONTROLLER_JOINTS[c])
            self.latest[c] = m
            if c == "puma":
                self.puma_t.append(m["t_ns"])
                self.puma_mode.append((m["t_ns"], m["mode"]))
        while (sample := self.status_sub.try_recv()) is not None:
            c = str(sample.key_expr).split("/")[-2]
            m = self.stats.decode(msg.CONTROLLER_STATUS, sample.payload.to_bytes(),
                                  joints=msg.CONTROLLER_JOINTS[c])
            self.overruns = max(self.overruns, m["overruns"])

    def hold(self) -> int:
        """Send each controller its current position; returns the send time (ns)."""
        now = time.monotonic_ns()
        for c, m in self.latest.items():
            self.pub[c].put(self.enc[c].encode({"controller": c, "q": m["q"],
                                                "qdot": np.zeros(len(m["q"]))},
                                               origin_ns=now))
        return now

    def reset(self) -> None:
        for c in msg.CONTROLLERS:
            self.cmd[c].put(self.enc_cmd[c].encode({"controller": c, "command": "reset",
                                                    "reason": "bench"}))

    def run_for(self, seconds: float, period_s: float, send: bool = True) -> int:
        end = time.monotonic() + seconds
        next_t = time.monotonic()
        last = 0
        while time.monotonic() < end:
            self.drain()
            if send and len(self.latest) == len(msg.CONTROLLERS):
                last = self.hold()
            next_t += period_s
            time.sleep(max(0.0, next_t - time.monotonic()))
        return last

    def wait_mode(self, mode: str, timeout: float) -> bool:
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            self.drain()
            if self.latest and all(m["mode"] == mode for m in self.latest.values()):
                return True
            time.sleep(0.001)
        return False


def measure(duration: float, trials: int, progress: ProgressLine | None) -> dict[str, Any]:
    port = free_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    exe = [sys.executable, "-m", "handarm.cli"]
    quiet = {"stdout": subprocess.DEVNULL, "stderr": subprocess.DEVNULL}
    router = subprocess.Popen([*exe, "router", "--listen", endpoint], **quiet)
    emulator = None
    try:
        wait_listening(port, 30)
        emulator = subprocess.Popen([*exe, "emulator", "--connect", endpoint, "--set",
                                     f"bus.deployment={DEPLOYMENT}"], **quiet)
        with session.open_session(session.make_config("client", [endpoint])) as zs:
            drv = Driver(zs, 0.02)
            if not drv.wait_mode("READY", 60):
                raise RuntimeError("the emulator did not come up within 60 s")
            drv.puma_t.clear()
            cpu0, wall0 = cpu_seconds(emulator.pid), time.monotonic()
            slices = max(1, int(duration))
            for i in range(slices):
                drv.run_for(duration / slices, 1e-3)
                if progress:
                    progress.update("bench emulator (real time)", (i + 1) / slices)
            cpu = (cpu_seconds(emulator.pid) - cpu0) / (time.monotonic() - wall0)
            overruns = drv.overruns
            periods = np.diff(np.array(drv.puma_t, dtype=np.int64)) / 1e3
            trips = []
            for i in range(trials):
                last = drv.run_for(0.2, 1e-3)
                drv.puma_mode.clear()
                drv.run_for(0.1, 1e-3, send=False)
                tripped = [t for t, mode in drv.puma_mode if mode == "SAFE_HOLD"]
                if tripped:
                    trips.append((tripped[0] - last) / 1e6)
                drv.wait_mode("SAFE_HOLD", 2)
                drv.run_for(0.6, 1e-3, send=False)  # decelerate to standstill
                drv.reset()
                drv.wait_mode("READY", 2)
                if progress:
                    progress.update("bench emulator (watchdog trials)", (i + 1) / trials)
    finally:
        for p in (emulator, router):
            if p is not None:
                p.terminate()
                try:
                    p.wait(10)
                except subprocess.TimeoutExpired:
                    p.kill()
    return {
        "duration_s": duration,
        "tick_period_us": {"p50": float(np.median(periods)),
                           "p99": float(np.percentile(periods, 99)),
                           "max": float(periods.max()), "samples": len(periods)},
        "overruns": overruns,
        "ticks_late_over_2ms": int(np.sum(periods > 2000)),
        "cpu_fraction": cpu,
        "watchdog_trip_ms": {"p50": float(np.median(trips)) if trips else None,
                             "max": float(max(trips)) if trips else None,
                             "trials": len(trips), "watchdog_ms": 20.0},
    }


def register_bench(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("emulator", help="the emulated hardware in real time: tick period, "
                       "watchdog trip time, CPU")
    p.add_argument("--duration", type=float, default=60.0, help="seconds of real time")
    p.add_argument("--trials", type=int, default=20, help="watchdog trips to time")
    p.add_argument("--json", action="store_true", help="print the result as JSON")
    p.set_defaults(func=cmd_bench)


def cmd_bench(args: argparse.Namespace) -> int:
    if args.duration <= 0 or args.trials < 1:
        raise ValueError("--duration must be > 0 and --trials >= 1")
    r = measure(args.duration, args.trials, None if args.json else ProgressLine())
    if args.json:
        print(json.dumps(r, indent=2))
        return 0
    tp, wd = r["tick_period_us"], r["watchdog_trip_ms"]
    print(table(["measure", "p50", "p99", "max"], [
        ["servo tick period (us)", tp["p50"], tp["p99"], tp["max"]],
        ["last set-point -> SAFE_HOLD (ms)", wd["p50"], None, wd["max"]]]))
    print(f"{tp['samples']} ticks, {r['overruns']} overruns, {r['ticks_late_over_2ms']} "
          f"periods > 2 ms; emulator CPU "
          f"{100 * r['cpu_fraction']:.0f} % of a core; {wd['trials']} watchdog trials "
          f"(timeout {wd['watchdog_ms']:.0f} ms)")
    return 0
