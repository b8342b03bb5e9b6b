"""`handarm bench latency`: how fast the control loop closes, against what the bus alone costs.

One invocation, one router:

1. the whole system (`handarm launch --scenario hold`, the recorder included) runs for
   `--duration` s with the kinematics board at `--rate` Hz; the latency of every cycle,
   end to end and per hop, comes from its recording (`latency.LatencyJoin`: controller state
   sampled -> the set-point derived from it received by the controller);
2. then, on the same router, the baseline (`baseline.py`): a pure relay over the same four
   hops, with payloads of the same sizes, for as long;
3. the ratio end-to-end p50 / baseline p50: what the system adds to the bus (decoding,
   validation, the solver, the recorder, the other streams).

Timings are measured, never asserted; these machines are shared: compare figures of one
invocation, not across invocations.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path
from typing import Any

from handarm import config
from handarm.config import add_config_options
from handarm.console import table
from handarm.deploy.record.hops import HOPS, percentiles_us
from handarm.deploy.system.launch import NICE, System, kinematics_rate, launch

from . import relay


def register_bench(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("latency", help="the control loop's latency, end to end and per hop, "
                       "against a pure relay over the same hops (the baseline)",
                       description=__doc__.split("\n\n")[0])
    p.add_argument("--duration", type=float, default=60.0, metavar="S",
                   help="seconds of the system, then as many of the baseline")
    p.add_argument("--rate", type=float, metavar="HZ",
                   help="kinematics rate (default: supervisor.kinematics.rate_hz, "
                   f"{relay.DEFAULTS.supervisor.kinematics.rate_hz:g}); must divide the servo "
                   "rate")
    p.add_argument("--out", type=Path, metavar="DIR",
                   help="output directory (default: runs/bench-latency-TIME)")
    p.add_argument("--json", action="store_true", help="print the result as one JSON object")
    add_config_options(p)
    p.set_defaults(func=cmd_bench)


def cmd_bench(args: argparse.Namespace) -> int:
    if not args.duration > 0:
        raise ValueError(f"--duration must be > 0, got {args.duration}")
    rate = kinematics_rate(args.config, args.overrides, args.rate)
    out = args.out or Path("runs") / f"bench-latency-{time.strftime('%Y%m%d-%H%M%S')}"
    result = measure(rate, args.duration, args.config, args.overrides, out,
                     progress=not args.json)
    (out / "bench.json").write_text(json.dumps(result, indent=2) + "\n", encoding="utf-8")
    print(json.dumps(result, indent=2) if args.json else text(result))
    return 0 if result["ok"] else 1


def measure(rate: float, duration: float, config_path: Path | None, overrides: list[str],
            out: Path, *, progress: bool = True) -> dict[str, Any]:
    """The system then the baseline, `duration` s each; the bench's result."""

    def run_baseline(system: System, cfg: config.Config) -> dict[str, Any]:
        if progress:
            print(f"baseline: a pure relay over the same hops for {duration:g} s",
                  flush=True)
        b = relay.run(system.loop_endpoint, out / "baseline", rate, duration,
                         cfg.emulator.tick_s, NICE, system.mesh_dir, cfg.realtime.priority)
        return {"baseline": {**percentiles_us(b.samples["end_to_end"]),
                             "hops": {h: percentiles_us(b.samples[h]) for h in HOPS},
                             "overruns": b.overruns, "payload_bytes": b.payload_bytes}}

    summary = launch("hold", config_path, [*overrides, f"supervisor.kinematics.rate_hz={rate!r}"],
                     out, duration, plots=False, progress=progress, between=run_baseline)
    holds = summary["safe_holds"]
    result: dict[str, Any] = {"rate_hz": rate, "duration_s": duration, "out": str(out),
                              "ok": bool(summary["ok"]) and not holds,
                              "error": summary["error"] or (
                                  f"safe hold during the run: {holds[0]}" if holds else None),
                              "processes": summary["processes"],
                              "cpu_percent": summary.get("cpu_percent", {})}
    if "latency_us" not in summary:
        return result
    e2e = summary["latency_us"]
    result.update({
        "end_to_end": e2e, "hops": summary["latency_hops_us"],
        "late_fraction": summary.get("late_fraction", 1.0),
        "loop_rate_hz": summary.get("loop_rate_hz", 0.0),
        "overruns": summary["overruns"],
        "recording": summary["recording"]})
    base = summary.get("baseline")
    if base is not None:
        result["baseline"] = base
        result["ratio"] = e2e["p50"] / base["p50"] if base["p50"] > 0 else float("inf")
    if e2e["count"] == 0 or "ratio" not in result:
        result["ok"] = False
        result["error"] = result["error"] or "no complete control cycle was measured"
    return result


def text(r: dict[str, Any]) -> str:
    """The result as a table: system and baseline side by side (microseconds)."""
    lines = [f"latency at {r['rate_hz']:g} Hz, {r['duration_s']:g} s each (us; "
             f"{r['out']})"]
    if "end_to_end" in r:
        base = r.get("baseline", {})
        rows = []
        for name, sys_p, base_p in [("end to end", r["end_to_end"], base),
                                    *((h, r["hops"][h], base.get("hops", {}).get(h, {}))
                                      for h in HOPS)]:
            rows.append([name, *(sys_p.get(k) for k in ("p50", "p90", "p99", "max")),
                         sys_p.get("count"), base_p.get("p50"), base_p.get("p99")])
        lines.append(table(["", "p50", "p90", "p99", "max", "cycles", "baseline p50",
                            "baseline p99"], rows))
        lines.append(f"ratio end-to-end p50 / baseline p50: {r.get('ratio', float('nan')):.2f}"
                     f"; late cycles {100 * r['late_fraction']:.2f} %; loop "
                     f"{r['loop_rate_hz']:.0f} Hz; servo overruns {r['overruns']}")
    if r.get("cpu_percent"):
        lines.append("CPU % of a core while the system ran: " + ", ".join(
            f"{k} {v:.0f}" for k, v in r["cpu_percent"].items()))
    if r.get("error"):
        lines.append(f"error: {r['error']}")
    return "\n".join(lines)
