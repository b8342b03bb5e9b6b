"""`handarm bench observer`: what an observer that stops reading costs the others on the bus.

One invocation, one router (`handarm router`). In this process, one session publishes stamps
on a BLOCK stream (`sys/status`, CONTROL) at 200 Hz, with 16 MB/s of `truth` (DROP) beside
them; another session, a loop's stand-in, receives the stamps. A `handarm record` process (an
observer) records the deployment. Two runs, `--duration` s each:

1. baseline: nobody stops;
2. observer stopped: the recorder is SIGSTOPped for the run, then let go on.

Per run: the stamps' latency (put to reception) p50/p99/max, stamps lost, p99 against the
baseline's, and what the recorder received of what was sent. Without the rule that only the
loop's unix socket links may hold the router (protocol/session.py, ONLY_LOOPS_HOLD) the router
waited for the stopped recorder on every BLOCK message: 5 s without a stamp, then it closed
the recorder's link.

Timings are measured, never asserted; these machines are shared: compare figures of one
invocation, not across invocations.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import struct
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import zenoh

from handarm.console import table
from handarm.deploy.record import reader
from handarm.deploy.system.processes import Process
from handarm.protocol import keys, session
from handarm.runtime.net import free_port, wait_listening
from handarm.runtime.signals import StopFlag

STAMP_HZ = 200
BULK_PER_STAMP = 5  # `truth` puts per stamp: 1 kHz
BULK_BYTES = 16384  # 16 MB/s: a stopped reader's socket and queues (~10 MB) fill in < 1 s
LEAD_S = 1.0  # each run's stamps before the stop, and after it
START_TIMEOUT_S = 30.0
STAMP = struct.Struct("<qq")  # stamp number, time.time_ns() at the put
RUNS = (("baseline", False), ("observer stopped", True))


def register_bench(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("observer", help="the latency of a BLOCK stream while an observer (the "
                       "recorder) is stopped, against a run where nobody stops",
                       description=__doc__.split("\n\n")[0])
    p.add_argument("--duration", type=float, default=10.0, metavar="S",
                   help="seconds the recorder stays stopped; the baseline runs as long")
    p.add_argument("--out", type=Path, metavar="DIR",
                   help="output directory (default: runs/bench-observer-TIME)")
    p.add_argument("--json", action="store_true", help="print the result as one JSON object")
    p.set_defaults(func=cmd_bench)


def cmd_bench(args: argparse.Namespace) -> int:
    if not args.duration > 0:
        raise ValueError(f"--duration must be > 0, got {args.duration}")
    out = args.out or Path("runs") / f"bench-observer-{time.strftime('%Y%m%d-%H%M%S')}"
    out.mkdir(parents=True, exist_ok=True)
    result = measure(args.duration, out, StopFlag().install(), progress=not args.json)
    (out / "bench.json").write_text(json.dumps(result, indent=2) + "\n", encoding="utf-8")
    print(json.dumps(result, indent=2) if args.json else text(result))
    return 0 if result["ok"] else 1


@dataclass
class _Stamps:
    """What the loop's stand-in received: stamp number -> latency in ms."""

    latency_ms: dict[int, float] = field(default_factory=dict)

    def on_sample(self, sample: zenoh.Sample) -> None:  # zenoh's thread: stamped at arrival
        i, sent_ns = STAMP.unpack(sample.payload.to_bytes())
        self.latency_ms[i] = (time.time_ns() - sent_ns) / 1e6


def measure(duration_s: float, out: Path, stop: StopFlag, *, progress: bool = True
            ) -> dict[str, Any]:
    """Both runs on one router; the bench's result. RuntimeError once `stop` is set (SIGINT,
    SIGTERM): the recorder let go on and stopped, the router stopped, nothing left."""
    port = free_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    router = Process(["router", "--listen", endpoint], out / "router.log")
    try:
        wait_listening(port, START_TIMEOUT_S)
        with session.open_session(session.make_config("client", [endpoint])) as zp, \
                session.open_session(session.make_config("client", [endpoint])) as zl:
            runs = []
            for i, (name, stopped) in enumerate(RUNS):
                if progress:
                    print(f"{name}: {duration_s + 2 * LEAD_S:g} s", flush=True)
                runs.append(_run(zp, zl, endpoint, out, f"obs{os.getpid() % 10000}-{i}", name,
                                 stopped, duration_s, stop))
                if stop.is_set():
                    raise RuntimeError(f"interrupted (signal {stop.signal})")
    finally:
        router.stop()
    base = runs[0]["latency_ms"]["p99"]
    for r in runs:
        r["p99_ratio"] = r["latency_ms"]["p99"] / base if base > 0 else None
    return {"duration_s": duration_s, "stamp_hz": STAMP_HZ,
            "bulk_mb_s": BULK_BYTES * BULK_PER_STAMP * STAMP_HZ / 1e6, "runs": runs,
            "ok": all(r["stamps_lost"] == 0 and r["recorder_exit"] == 0 for r in runs)}


def _run(zp: zenoh.Session, zl: zenoh.Session, endpoint: str, out: Path, deployment: str,
         name: str, stop: bool, duration_s: float, interrupt: StopFlag) -> dict[str, Any]:
    status_key = keys.key(deployment, keys.SYS_STATUS)
    truth_key = keys.key(deployment, keys.TRUTH)
    recording_path = out / f"{deployment}.mcap"
    recorder = Process(["record", "--out", str(recording_path), "--connect", endpoint,
                        "--set", f"bus.deployment={deployment}"],
                       out / f"{deployment}-recorder.log")
    stamps = _Stamps()
    sent = {status_key: 0, truth_key: 0}
    try:
        token = keys.key(deployment, keys.PROC_ALIVE, role="recorder")
        if not session.wait_token(zp, token, START_TIMEOUT_S, recorder.alive):
            raise RuntimeError(f"the recorder did not start (see {recorder.log_path})")
        sub = zl.declare_subscriber(status_key, stamps.on_sample)
        status = session.declare_publisher(zp, keys.SYS_STATUS, status_key)
        bulk = session.declare_publisher(zp, keys.TRUTH, truth_key)
        pad = os.urandom(BULK_BYTES)
        time.sleep(LEAD_S)  # the subscription has reached the publisher's session
        t0 = time.monotonic()
        stopped = False
        next_put = t0
        while (t := time.monotonic() - t0) < duration_s + 2 * LEAD_S and \
                not interrupt.is_set():
            if stop and not stopped and t >= LEAD_S:
                os.kill(recorder.pid, signal.SIGSTOP)
                stopped = True
            if stopped and t >= LEAD_S + duration_s:
                os.kill(recorder.pid, signal.SIGCONT)
                stopped = False
            for _ in range(BULK_PER_STAMP):
                bulk.put(pad)
            sent[truth_key] += BULK_PER_STAMP
            status.put(STAMP.pack(sent[status_key], time.time_ns()))
            sent[status_key] += 1
            next_put += 1 / STAMP_HZ
            time.sleep(max(0.0, next_put - time.monotonic()))
        time.sleep(LEAD_S)  # the last stamps arrive
        sub.undeclare()
        status.undeclare()
        bulk.undeclare()
    finally:
        if stop:  # never leave it stopped: SIGTERM would wait
            os.kill(recorder.pid, signal.SIGCONT)
        code = recorder.stop()
    channels = reader.stats(recording_path)["channels"]
    got = {k: channels.get(k, {}).get("messages", 0) + channels.get(k, {}).get("undecodable", 0)
           for k in sent}
    lat = np.fromiter(stamps.latency_ms.values(), dtype=float)
    return {"name": name, "recorder_stopped_s": duration_s if stop else 0.0,
            "stamps": sent[status_key], "stamps_lost": sent[status_key] - lat.size,
            "latency_ms": {"p50": float(np.percentile(lat, 50)) if lat.size else 0.0,
                           "p99": float(np.percentile(lat, 99)) if lat.size else 0.0,
                           "max": float(lat.max()) if lat.size else 0.0},
            "recorder_received": {"stamps": got[status_key], "bulk": got[truth_key],
                                  "bulk_sent": sent[truth_key]},
            "recorder_exit": code, "recording": str(recording_path)}


def text(result: dict[str, Any]) -> str:
    rows = [[r["name"], f"{r['recorder_stopped_s']:g}", r["stamps"], r["stamps_lost"],
             f"{r['latency_ms']['p50']:.2f}", f"{r['latency_ms']['p99']:.2f}",
             f"{r['latency_ms']['max']:.1f}",
             "-" if r["p99_ratio"] is None else f"{r['p99_ratio']:.2f}",
             f"{r['recorder_received']['stamps']}/{r['stamps']}",
             f"{r['recorder_received']['bulk']}/{r['recorder_received']['bulk_sent']}"]
            for r in result["runs"]]
    return "\n".join([
        f"a BLOCK stream at {result['stamp_hz']} Hz beside {result['bulk_mb_s']:g} MB/s of "
        "bulk, received by a loop's stand-in, recorded by `handarm record`",
        table(["run", "recorder stopped s", "stamps", "lost", "p50 ms", "p99 ms", "max ms",
               "p99 / baseline", "recorder: stamps", "recorder: bulk"], rows),
        "ok" if result["ok"] else "FAILED: stamps lost, or the recorder did not exit cleanly"])
