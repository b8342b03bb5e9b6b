"""`handarm bench imports`: how long each process of the system takes to start, and what it loads.

For each process's command line (`handarm board kinematics --help`, ...) in a fresh
interpreter under `python -X importtime`: the wall time of the whole command and the sum of its
modules' own import times, medians over `--runs`, and whether the heavy packages (matplotlib,
numba) were loaded. The commands run in turn, round after round, so that a machine that
drifts affects each alike.
"""

from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
import time
from typing import Any

from handarm.console import table

COMMANDS = (("board", "kinematics"), ("board", "servo_comm"), ("board", "force_acq"),
            ("emulator",), ("record",), ("router",), ("relay",), ("ctl",), ("launch",))
HEAVY = ("matplotlib", "numba")


def register_bench(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("imports", help="each process's start-up: wall time, import time, "
                       "matplotlib and numba loaded or not", description=__doc__.split("\n\n")[0])
    p.add_argument("--runs", type=int, default=5, help="rounds over every command")
    p.add_argument("--json", action="store_true", help="print the result as one JSON object")
    p.set_defaults(func=cmd_bench)


def once(argv: tuple[str, ...]) -> tuple[float, float, set[str]]:
    """(wall s, sum of the modules' own import times s, top-level packages loaded)."""
    t0 = time.perf_counter()
    proc = subprocess.run([sys.executable, "-X", "importtime", "-m", "handarm.cli", *argv,
                           "--help"], capture_output=True, text=True, timeout=300)
    wall = time.perf_counter() - t0
    if proc.returncode != 0:
        raise RuntimeError(f"handarm {' '.join(argv)} --help exited {proc.returncode}: "
                           f"{proc.stderr[-500:]}")
    own_us, packages = 0, set()
    for line in proc.stderr.splitlines():
        if line.startswith("import time:") and "self [us]" not in line:
            own, _, name = line[len("import time:"):].split("|")
            own_us += int(own)
            packages.add(name.strip().split(".")[0])
    return wall, own_us / 1e6, packages


def measure(runs: int) -> dict[str, Any]:
    samples: dict[str, list[tuple[float, float, set[str]]]] = {}
    for _ in range(runs):
        for argv in COMMANDS:
            samples.setdefault(" ".join(argv), []).append(once(argv))
    return {"runs": runs, "commands": {
        name: {"wall_s": round(statistics.median(s[0] for s in got), 3),
               "imports_s": round(statistics.median(s[1] for s in got), 3),
               "loads": [p for p in HEAVY if any(p in s[2] for s in got)]}
        for name, got in samples.items()}}


def cmd_bench(args: argparse.Namespace) -> int:
    if args.runs < 1:
        raise ValueError(f"--runs must be >= 1, got {args.runs}")
    result = measure(args.runs)
    if args.json:
        print(json.dumps(result, indent=2))
    else:
        print(table(["handarm ... --help", "wall s", "imports s", "loads"],
                    [[name, r["wall_s"], r["imports_s"], ", ".join(r["loads"]) or "-"]
                     for name, r in result["commands"].items()]))
        print(f"medians of {args.runs} rounds")
    return 0
