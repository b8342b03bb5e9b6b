"""`handarm demo`, the README's main command: the report's experiments, in process and on the bus.

1. Every simulation of the report, in process (`handarm sim`: Figs. 6-13 and sec. 4.6).
2. The whole system launched (router, emulated hardware, the three boards, the recorder:
   `handarm launch`) through `puma-finger-line` (Figs. 11-13 on the real bus) and
   `puma-finger-force` (the fingertip pushing on a surface).

A live progress line, then one summary table per part; figures, CSVs, recordings and logs
under OUT/sim/<scenario>/ and OUT/bus/<scenario>/. Exit status 0 only if everything ran.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path
from typing import Any

from handarm import config
from handarm.config import add_config_options
from handarm.console import ProgressLine, table
from handarm.sim.experiment import run_scenario
from handarm.sim.scenarios import SCENARIOS as SIMULATIONS
from handarm.sim.sim_cli import summary

from .launch import launch

ON_THE_BUS = ("puma-finger-line", "puma-finger-force")


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("demo", help="the main job: every simulation in process, then the "
                       "whole system on the bus; summaries and plots",
                       description=__doc__.split("\n\n")[0])
    p.add_argument("--out", type=Path, metavar="DIR",
                   help="output directory (default: runs/demo-TIME)")
    p.add_argument("--bus-only", action="store_true", help="skip the in-process simulations")
    add_config_options(p)
    p.set_defaults(func=cmd_demo)


def cmd_demo(args: argparse.Namespace) -> int:
    cfg = config.load(args.config, args.overrides)  # a bad file or key: exit 2 at once
    root = args.out or Path("runs") / f"demo-{time.strftime('%Y%m%d-%H%M%S')}"
    if root.exists() and any(root.iterdir()):
        raise ValueError(f"--out {root}: not empty (a run is never overwritten)")
    progress = ProgressLine()
    if not args.bus_only:
        sims = [run_scenario(name, cfg, root / "sim" / name, progress.update)
                for name in SIMULATIONS]
        print("The report's simulations, in process:")
        print(summary(sims))
    runs = [launch(name, args.config, args.overrides, root / "bus" / name)
            for name in ON_THE_BUS]
    print("\nThe whole system on the bus (router, hardware, 3 boards, recorder):")
    print(bus_summary(runs))
    print(f"\nfigures, CSVs, metrics, recordings and logs under {root}/")
    return 0 if all(r["ok"] for r in runs) else 1


def bus_summary(runs: list[dict[str, Any]]) -> str:
    rows = []
    for r in runs:
        t, m, lat = r.get("tracking", {}), r.get("metrics", {}), r.get("latency_us", {})
        rec = r.get("recording", {})
        force = m.get("final_force_error_N")
        # in a force task the joints in contact hold what the force asks for: no hold error
        hold = None if force is not None else r.get("hold", {}).get("max_counts")
        rows.append([
            r["scenario"], "ok" if r["ok"] else f"FAILED: {r['error']}",
            _mm(t.get("max_error_m")), _mm(t.get("measured_max_error_m")),
            _mm(t.get("measured_final_error_m")),
            f"{hold['puma']:.1f} / {hold['hand']:.1f}" if hold else None,
            m.get("arm_start_time_s"), force,
            f"{lat.get('p50', 0):.0f} / {lat.get('p99', 0):.0f}" if lat else None,
            r.get("loop_rate_hz"),
            f"{rec.get('messages')} / {rec.get('sequence_gaps')}" if rec else None])
    return table(["scenario", "status", "algorithm err mm", "measured err mm",
                  "measured final mm", "hold counts puma / hand", "arm start s",
                  "force err N", "latency p50/p99 us", "loop Hz", "recorded / gaps"], rows)


def _mm(v: float | None) -> float | None:
    return None if v is None else 1e3 * v
