"""`handarm bench cpu`: what each process of the system costs, against what the bus alone costs.

One invocation, one router:

1. the whole system (`handarm launch --scenario puma-finger-line`: the line, then its hold,
   for `--duration` s of task time, the recorder included) at the kinematics `--rate`; per
   process, from /proc over the run: CPU (% of one core), context switches per second
   (voluntary: it blocked; involuntary: it was preempted), and the messages it sent and
   received per second; per key, from the recording: messages and bytes per second;
2. then, on the same router, the floor: a replica of each process (`handarm replica`, the
   traffic of step 1 on the same keys, rates, sizes and QoS, with the same wake-ups, and no
   work: payloads never decoded; peers of a mesh where the system's processes were) for as
   long, measured the same way;
3. the ratio of the system's CPU to the floor's.

Timings are measured, never asserted: compare figures of one invocation.
"""

from __future__ import annotations

import argparse
import json
import signal
import time
from collections import Counter
from pathlib import Path
from typing import Any

from mcap.reader import make_reader

from handarm import config
from handarm.config import add_config_options
from handarm.console import table
from handarm.deploy.ops.operator import Operator
from handarm.deploy.record import reader
from handarm.deploy.record.recorder import capture_priority
from handarm.deploy.system.launch import NICE, System, kinematics_rate, launch
from handarm.deploy.system.processes import Process
from handarm.protocol import session
from handarm.runtime.net import wait_socket

from . import replica

SCENARIO = "puma-finger-line"
DEPLOYMENT = "floor"
START_TIMEOUT_S = 60.0
MEASURED = (*replica.ROLES, "router")


def register_bench(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("cpu", help="each process's CPU, context switches and messages, "
                       "against a replica of its bus traffic alone (the floor)",
                       description=__doc__.split("\n\n")[0])
    p.add_argument("--duration", type=float, default=20.0, metavar="S",
                   help="seconds of the system's task, then as many of the floor")
    p.add_argument("--rate", type=float, metavar="HZ",
                   help="kinematics rate (default: supervisor.kinematics.rate_hz, 250); must "
                   "divide the servo rate")
    p.add_argument("--receive", choices=replica.RECEIVE, default="recv",
                   help="how the floor's replicas receive (recv: as the boards do)")
    p.add_argument("--out", type=Path, metavar="DIR",
                   help="output directory (default: runs/bench-cpu-TIME)")
    p.add_argument("--json", action="store_true", help="print the result as one JSON object")
    add_config_options(p)
    p.set_defaults(func=cmd_bench)


def cmd_bench(args: argparse.Namespace) -> int:
    if not args.duration > 0:
        raise ValueError(f"--duration must be > 0, got {args.duration}")
    rate = kinematics_rate(args.config, args.overrides, args.rate)
    out = args.out or Path("runs") / f"bench-cpu-{time.strftime('%Y%m%d-%H%M%S')}"
    result = measure(rate, args.duration, args.receive, args.config, args.overrides, out,
                     progress=not args.json)
    (out / "bench.json").write_text(json.dumps(result, indent=2) + "\n", encoding="utf-8")
    print(json.dumps(result, indent=2) if args.json else text(result))
    return 0 if result["ok"] else 1


# --------------------------------------------------------------------------------------------
# The traffic, from the recording


def key_rates(recording: Path, window_ns: tuple[int, int]) -> dict[str, dict[str, float]]:
    """{key below handarm/<deployment>/: {"msgs_per_s", "bytes", "bytes_per_s"}} of the bus
    messages the recorder received within `window_ns` (its receive times); `bytes` is the
    mean size on the wire (the recorder's count per channel)."""
    t0, t1 = window_ns
    span_s = (t1 - t0) * 1e-9
    if not span_s > 0:
        raise ValueError("the run's window is empty: nothing was measured")
    counts: Counter[str] = Counter()
    with open(recording, "rb") as f:
        for schema, channel, _ in make_reader(f).iter_messages(start_time=t0, end_time=t1,
                                                               log_time_order=False):
            if schema is None or not schema.name.startswith(reader.FOXGLOVE):
                counts[channel.topic] += 1  # the bus's (the scene is the recorder's own)
    channels = reader.stats(recording)["channels"]
    out = {}
    for topic, n in sorted(counts.items()):
        ch = channels[topic]
        size = ch["bytes"] / ch["messages"] if ch["messages"] else 0.0
        rel = topic.split("/", 2)[2]
        out[rel] = {"msgs_per_s": round(n / span_s, 2), "bytes": round(size, 1),
                    "bytes_per_s": round(n * size / span_s, 1)}
    return out


def messages_per_s(rates: dict[str, dict[str, float]]) -> dict[str, float]:
    """Per process, the messages it sends and receives per second (the router: every message
    in and every delivery out), by the key table's publishers and subscribers."""
    out = dict.fromkeys(MEASURED, 0.0)
    for rel, r in rates.items():
        s, _, _ = replica.stream_of(rel)
        publisher = replica.publisher_of(rel)
        readers = [role for role in replica.ROLES if role in s.subscribers]
        if publisher in out:
            out[publisher] += r["msgs_per_s"]
        for role in readers:
            out[role] += r["msgs_per_s"]
        out["router"] += r["msgs_per_s"] * (1 + len(readers))
    return {k: round(v, 1) for k, v in out.items()}


def _per_process(cpu: dict[str, float], switches: dict[str, dict[str, float]],
                 msgs: dict[str, float]) -> dict[str, dict[str, float]]:
    out = {}
    for name in MEASURED:
        if name not in cpu:
            continue
        sw = switches.get(name, {})
        rate = msgs.get(name, 0.0)
        out[name] = {"cpu_percent": cpu[name],
                     "switches_per_s": round(sum(sw.values()), 1), **sw,
                     "msgs_per_s": rate,
                     "cpu_us_per_message": round(cpu[name] * 1e4 / rate, 1) if rate else None}
    return out


# --------------------------------------------------------------------------------------------
# The floor


def run_floor(system: System, cfg: config.Config, rates: dict[str, dict[str, float]],
              duration: float, receive: str, out: Path) -> dict[str, Any]:
    """The replicas of every process on the system's router for `duration` s once all are
    up; their use and the router's over that window."""
    out.mkdir(parents=True, exist_ok=True)
    traffic = out / "traffic.json"
    traffic.write_text(json.dumps(rates, indent=2) + "\n", encoding="utf-8")
    procs: dict[str, Process] = {}
    try:
        for role in replica.ROLES:
            priority = capture_priority(cfg.realtime.priority) if role == "recorder" else \
                cfg.realtime.priority
            endpoint = system.endpoint if role == "recorder" else system.loop_endpoint
            args = ["replica", role, "--traffic", str(traffic), "--connect", endpoint,
                    "--deployment", DEPLOYMENT, "--receive", receive, "--tick-s",
                    repr(cfg.emulator.tick_s), "--realtime", str(priority)]
            if system.mesh_dir is not None:  # peers as the system's are, on sockets of start 0
                args += session.peer_arguments(
                    session.peer_socket(system.mesh_dir, role, 0),
                    [session.peer_socket(system.mesh_dir, other, 0) for other in procs])
            procs[role] = Process(args, out / f"replica-{role}.log", name=f"replica-{role}",
                                  nice=NICE.get(role, 0))
            if system.mesh_dir is not None:  # the next one links to it
                wait_socket(session.peer_socket(system.mesh_dir, role, 0), START_TIMEOUT_S,
                            lambda: _check_alive(procs))
        _wait_up(system.endpoint, procs)
        measured = {**procs, "router": system.processes["router"]}
        before = {name: u for name, p in measured.items() if (u := p.usage()) is not None}
        end = time.monotonic() + duration
        while (left := end - time.monotonic()) > 0:
            _check_alive(procs)
            time.sleep(min(left, 0.1))
        after = {name: u for name, p in measured.items() if (u := p.usage()) is not None}
    finally:
        for p in procs.values():
            p.signal(signal.SIGTERM)
        codes = {role: p.stop() for role, p in procs.items()}
    failed = [role for role, code in codes.items() if code != 0]
    if failed:
        raise RuntimeError("; ".join(f"replica {r} exited {codes[r]}:\n{procs[r].log_tail(10)}"
                                     for r in failed))
    return {name: after[name].since(before[name]) for name in before if name in after}


def _check_alive(procs: dict[str, Process]) -> None:
    for role, p in procs.items():
        if not p.alive():
            raise RuntimeError(f"replica {role} died (exit {p.returncode()}):\n"
                               f"{p.log_tail(10)}")


def _wait_up(endpoint: str, procs: dict[str, Process]) -> None:
    with session.open_session(session.make_config("client", [endpoint],
                                                  observer=True)) as zs:
        op = Operator(zs, DEPLOYMENT, "bench")
        try:
            op.wait(lambda o: set(procs) <= o.alive, START_TIMEOUT_S, "every replica's token",
                    lambda: _check_alive(procs))
        finally:
            op.close()


# --------------------------------------------------------------------------------------------
# The bench


def measure(rate: float, duration: float, receive: str, config_path: Path | None,
            overrides: list[str], out: Path, *, progress: bool = True) -> dict[str, Any]:
    """The system then the floor, `duration` s each; the bench's result."""
    found: dict[str, Any] = {}

    def floor(system: System, cfg: config.Config) -> dict[str, Any]:
        rates = key_rates(system.recording, system.window_ns)
        found["keys"] = rates
        if progress:
            print(f"floor: the system's traffic alone ({receive}) for {duration:g} s",
                  flush=True)
        found["floor"] = run_floor(system, cfg, rates, duration, receive, out / "floor")
        return {}

    summary = launch(SCENARIO, config_path,
                     [*overrides, f"supervisor.kinematics.rate_hz={rate!r}"], out, duration,
                     plots=False, progress=progress, between=floor)
    holds = summary["safe_holds"]
    error = summary["error"] or (f"safe hold during the run: {holds[0]}" if holds else None)
    result: dict[str, Any] = {"rate_hz": rate, "duration_s": duration, "scenario": SCENARIO,
                              "receive": receive, "out": str(out), "ok": error is None,
                              "error": error}
    if "keys" not in found:
        result["ok"] = False
        result["error"] = error or "the system's run measured nothing"
        return result
    rates = found["keys"]
    msgs = messages_per_s(rates)
    system = _per_process(summary["cpu_percent"], summary["switches_per_s"], msgs)
    floor_use = found["floor"]
    floor = _per_process({k: v.pop("cpu_percent") for k, v in floor_use.items()},
                         floor_use, msgs)
    total = round(sum(p["cpu_percent"] for p in system.values()), 1)
    floor_total = round(sum(p["cpu_percent"] for p in floor.values()), 1)
    result.update({
        "processes": system, "total_cpu_percent": total,
        "floor": {"processes": floor}, "floor_cpu_percent": floor_total,
        "ratio": round(total / floor_total, 2) if floor_total > 0 else None,
        "total_msgs_per_s": round(sum(r["msgs_per_s"] for r in rates.values()), 1),
        "keys": {k: {"msgs_per_s": r["msgs_per_s"], "bytes_per_s": r["bytes_per_s"]}
                 for k, r in rates.items()},
        "late_fraction": summary.get("late_fraction"),
        "loop_rate_hz": summary.get("loop_rate_hz")})
    if set(system) != set(MEASURED) or set(floor) != set(MEASURED):
        result["ok"] = False
        result["error"] = result["error"] or "a process was not measured (restarted or gone)"
    return result


def text(r: dict[str, Any]) -> str:
    """The result as tables: per process, system beside floor; per key."""
    lines = [f"CPU at {r['rate_hz']:g} Hz, {r['duration_s']:g} s each ({r['out']})"]
    if "processes" in r:
        rows = []
        for name in MEASURED:
            s, f = r["processes"].get(name, {}), r["floor"]["processes"].get(name, {})
            rows.append([name, s.get("cpu_percent"), s.get("switches_per_s"),
                         s.get("msgs_per_s"), s.get("cpu_us_per_message"),
                         f.get("cpu_percent"), f.get("switches_per_s"),
                         f.get("cpu_us_per_message")])
        rows.append(["total", r["total_cpu_percent"], None, None, None,
                     r["floor_cpu_percent"], None, None])
        lines.append(table(["process", "CPU %", "switches/s", "msgs/s", "us/msg",
                            "floor CPU %", "floor switches/s", "floor us/msg"], rows))
        lines.append(f"system / floor: {r['ratio']}; {r['total_msgs_per_s']:.0f} messages/s "
                     f"on the bus; floor receiving by {r['receive']}")
        lines.append(table(["key", "msgs/s", "bytes/s"],
                           [[k, v["msgs_per_s"], v["bytes_per_s"]]
                            for k, v in r["keys"].items()]))
    if r.get("error"):
        lines.append(f"error: {r['error']}")
    return "\n".join(lines)

