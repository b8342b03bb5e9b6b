"""`handarm sim SCENARIO`: one of the report's simulations in process (`handarm demo` runs them
all, deploy/system/demo.py)."""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

from handarm import config
from handarm.console import ProgressLine, table

from .scenarios import SCENARIOS


def default_out(name: str) -> Path:
    return Path("runs") / f"{name}-{time.strftime('%Y%m%d-%H%M%S')}"


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("sim", help="run one of the report's simulations in process",
                       description="Run one of the report's simulations in process: "
                                   + ", ".join(f"{n} ({s.figure})" for n, s in
                                               SCENARIOS.items()))
    p.add_argument("scenario", choices=list(SCENARIOS), metavar="SCENARIO",
                   help="one of: " + ", ".join(SCENARIOS))
    p.add_argument("--out", type=Path, metavar="DIR",
                   help="output directory (default: runs/SCENARIO-TIME)")
    p.add_argument("--json", action="store_true", help="print the metrics as JSON on stdout")
    config.add_config_options(p)
    p.set_defaults(func=cmd_sim)


def cmd_sim(args: argparse.Namespace) -> int:
    cfg = config.load(args.config, args.overrides)
    # imported once the configuration is valid: a bad --set or --config is answered before
    # matplotlib loads (0.3 s, not 1 s)
    from .experiment import run_scenario

    out = args.out or default_out(args.scenario)
    progress = ProgressLine()
    metrics = run_scenario(args.scenario, cfg, out, progress.update)
    if args.json:
        print(json.dumps(metrics, indent=2))
    else:
        print(summary([metrics]) if "comparison" not in metrics
              else comparison(metrics["comparison"]))
        print(f"wrote {out}/ ({', '.join(metrics['files'])})")
    return 0


def comparison(result: dict) -> str:
    """A sec. 7 scenario's comparison table (metrics.COMPARISONS): lengths in mm, angles in
    mrad, joint travel in rad."""
    rows = result["rows"]
    units = [_unit(k) for k in rows[0]]
    lines = [table([heading for heading, _ in units],
                   [[v * scale if isinstance(v, float) else v
                     for v, (_, scale) in zip(r.values(), units, strict=True)] for r in rows])]
    for partition, largest in result.get("largest_with_joints_1_3_still", {}).items():
        lines.append(f"{partition}: largest motions done with joints 1-3 still: "
                     + ", ".join(f"{kind} {motion}" for kind, motion in largest.items()))
    return "\n".join(lines)


# (a key's ending, its unit, the scale to it), the first that matches: joint travel stays in
# rad, other angles go to mrad, lengths to mm
_UNITS = (("travel_rad", "rad", 1.0), ("_m", "mm", 1e3), ("_rad", "mrad", 1e3), ("_s", "s", 1.0))


def _unit(key: str) -> tuple[str, float]:
    """(column heading, scale) of a comparison key, by its unit suffix."""
    for ending, unit, scale in _UNITS:
        if key.endswith(ending):
            name = key[:key.rindex("_")]
            return f"{name.replace('_', ' ')} {unit}", scale
    return key.replace("_", " "), 1.0


def summary(all_metrics: list[dict]) -> str:
    rows = []
    for metrics in all_metrics:
        for run, m in metrics["runs"].items():
            force = m.get("final_force_error_N")
            dist = m.get("final_distance_error_m")
            rows.append([
                metrics["scenario"], run, m["behaviour"], 1e3 * m["max_tracking_error_m"],
                m["arm_start_time_s"], max((abs(v) for v in m["finger_final_offset_rad"]),
                                           default=None),
                m["chatter_fraction"], None if force is None else force,
                None if dist is None else 1e3 * max(dist)])
    return table(["scenario", "run", "behaviour", "max err mm", "arm start s",
                  "finger offset rad", "chatter", "force err N", "dist err mm"], rows)
