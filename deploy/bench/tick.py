"""`handarm bench tick`: the emulator's CPU per servo tick, in process: its tick and its writes.

Each round measures CPU time (time.thread_time_ns, over whole loops: one call costs ~2 us on
a VM) per tick, after a warm-up of WARMUP ticks:

- hold: `Hardware(cfg.emulator, cfg.world.plane)` of the default configuration, no set-point
  (every controller READY): `Hardware.tick` alone;
- sway: the same hardware with the fingertips 2 mm into a damped plane and around the held
  object, and set-points at the kinematics' default 250 Hz (every 4th tick) swaying every
  joint about its held position: `Hardware.tick` and `Hardware.setpoint`, per tick;
- write: `process.Emulator`'s write path of a tick at hold (the three ControllerStates, the
  SensorSample and the GroundTruth block of every tick at the default periods, the statuses at
  10 Hz, the heartbeat), repeated with the tick count advancing, on a peer session that no one
  listens to.

`--against REV` measures revision REV of this repository too, in the same run: its tree (`git
archive`) imported in a second process instead of this one, the rounds alternated between the
two; it prints the ratios this tree / REV and the largest difference between the two trees'
sway traces (the plant's state, the contact forces and the sensor readings of every tick).
Both processes run this file as a module of their own (`bench_tick_worker`), so that it
measures an older tree with the same code.
"""

from __future__ import annotations

import argparse
import contextlib
import io
import json
import logging
import math
import os
import shutil
import subprocess
import sys
import tarfile
import tempfile
import time
import tomllib
from pathlib import Path
from typing import IO, Any

import numpy as np

WARMUP = 2000
KINEMATICS_EVERY = 4  # ticks between set-points: the kinematics' 250 Hz at the 1 kHz servo rate
MEASURES = ("hold", "sway", "write")
WORKER = "bench_tick_worker"


# ---------------------------------------------------------------- the measures (worker side)

def _touching_plane() -> Any:
    """A damped plane 2 mm into the first fingertip at the start posture."""
    from handarm.kinematics import models
    from handarm.kinematics.contact import Plane

    model = models.get("hand-arm")
    data = model.make_data()
    model.kinematics(model.q0, data)
    return Plane(point=(float(data.tips[0, 0, 3]) - 0.002, 0.0, 0.0), normal=(-1.0, 0.0, 0.0),
                 stiffness=1e4, damping=5.0)


class _Sway:
    """Set-points swaying each controller's joints about the position it held when it started
    (bumpless: the first one is that position); one every KINEMATICS_EVERY ticks."""

    def __init__(self, hw: Any) -> None:
        self.hw = hw
        self.seq = 0
        self.origin = {c: ctrl.hold_q.copy() for c, ctrl in hw.controllers.items()}
        self.amplitude = {c: (0.01 if c == "puma" else 0.08) * np.linspace(1.0, 0.5, len(q))
                          for c, q in self.origin.items()}

    def __call__(self, k: int) -> None:
        if k % KINEMATICS_EVERY:
            return
        t = self.seq * KINEMATICS_EVERY * 1e-3
        self.seq += 1
        for c, q0 in self.origin.items():
            w = 2.0 * math.pi * (0.7 if c == "puma" else 1.5)
            a = self.amplitude[c]
            self.hw.setpoint(c, {"sender": "bench", "epoch": 1, "seq": self.seq,
                                 "q": q0 + a * (1.0 - math.cos(w * t)),
                                 "qdot": a * w * math.sin(w * t), "origin_ns": 0}, 0)


def _cpu_per_tick(ticks: int, tick: Any) -> float:
    """CPU microseconds per call of tick(k), over `ticks` calls."""
    t0 = time.thread_time_ns()
    for k in range(ticks):
        tick(k)
    return (time.thread_time_ns() - t0) / ticks / 1e3


class Worker:
    """The measures on whichever `handarm` this process imports."""

    def __init__(self) -> None:
        from handarm.config import load
        from handarm.protocol import session
        from handarm.servo_emulator import process

        self.cfg = load()
        process.warm_up(self.cfg)
        session.use_lean_runtime()
        self._exit = contextlib.ExitStack()
        zs = self._exit.enter_context(session.open_session(session.make_config(
            "peer", listen=["tcp/127.0.0.1:0"])))
        self.emulator = process.Emulator(self.cfg, zs, False, logging.getLogger("bench-tick"))

    def close(self) -> None:
        self._exit.close()

    def _hardware(self, plane: Any) -> Any:
        from handarm.servo_emulator.hardware import Hardware

        hw = Hardware(self.cfg.emulator, plane)
        hw.tick()  # INIT -> READY: the sway starts from the held positions
        return hw

    def sway(self) -> tuple[Any, _Sway]:
        hw = self._hardware(_touching_plane())
        return hw, _Sway(hw)

    def measure(self, ticks: int) -> dict[str, float]:
        hw = self._hardware(self.cfg.world.plane)
        _cpu_per_tick(WARMUP, lambda k: hw.tick())
        out = {"hold": _cpu_per_tick(ticks, lambda k: hw.tick())}
        hw, drive = self.sway()

        def sway(k: int) -> None:
            drive(k)
            hw.tick()

        _cpu_per_tick(WARMUP, sway)
        out["sway"] = _cpu_per_tick(ticks, lambda k: sway(WARMUP + k))
        emulator = self.emulator
        for _ in range(WARMUP):
            emulator.hw.tick()
        result = emulator.hw.tick()

        def write(k: int) -> None:
            emulator._write(result, False)
            emulator.hw.tick_count += 1

        _cpu_per_tick(WARMUP, write)
        out["write"] = _cpu_per_tick(ticks, write)
        return out

    def trace(self, ticks: int, path: str) -> None:
        """The sway's plant state, contact forces and sensor readings of every tick (.npz)."""
        hw, drive = self.sway()
        rows: dict[str, list[np.ndarray]] = {"x": [], "forces": [], "reading": []}
        for k in range(ticks):
            drive(k)
            r = hw.tick()
            rows["x"].append(hw.state.x.copy())
            rows["forces"].append(np.concatenate([r.tips.ravel(), r.palm]))
            rows["reading"].append(np.full(13, np.nan) if r.reading is None else np.concatenate(
                [r.reading.tips.ravel(), r.reading.palm, [r.reading.sample]]))
        np.savez(path, **{k: np.array(v) for k, v in rows.items()})


def serve(stdin: IO[str], stdout: IO[str]) -> None:
    """Answer the parent's requests, one JSON line each: ["measure", ticks] -> the per-tick
    microseconds; ["trace", ticks, path] -> null; ["quit"]."""
    worker = Worker()
    print(json.dumps("ready"), file=stdout, flush=True)
    try:
        for line in stdin:
            request = json.loads(line)
            if request[0] == "quit":
                break
            answer = worker.measure(request[1]) if request[0] == "measure" \
                else worker.trace(request[1], request[2])
            print(json.dumps(answer), file=stdout, flush=True)
    finally:
        worker.close()


# ---------------------------------------------------------------- the parent

def _repository() -> Path:
    here = Path(__file__).resolve().parent
    top = subprocess.run(["git", "-C", str(here), "rev-parse", "--show-toplevel"],
                         capture_output=True, text=True)
    if top.returncode:
        raise ValueError("--against needs this package as a git checkout")
    return Path(top.stdout.strip())


def export_tree(revision: str, into: Path) -> Path:
    """Revision `revision`'s `handarm` package laid out for import (pyproject.toml's
    package-dir: the design card's folders under handarm/) in `into`; returns the directory to
    put on PYTHONPATH."""
    repo = _repository()
    archive = subprocess.run(["git", "-C", str(repo), "archive", revision], capture_output=True)
    if archive.returncode:
        raise ValueError(f"--against {revision}: {archive.stderr.decode().strip()}")
    src = into / "src"
    with tarfile.open(fileobj=io.BytesIO(archive.stdout)) as tar:
        tar.extractall(src, filter="data")
    dirs = tomllib.loads((src / "pyproject.toml").read_text())["tool"]["setuptools"][
        "package-dir"]
    top = into / "pkg"
    shutil.copytree(src / dirs["handarm"], top / "handarm")
    for name, folder in dirs.items():
        if name != "handarm":
            shutil.copytree(src / folder, top / name.replace(".", "/"))
    return top


class _Process:
    """A worker process importing `handarm` from `path` (None: this environment's)."""

    def __init__(self, path: Path | None, scratch: Path) -> None:
        home = scratch / ("worker-base" if path else "worker")
        home.mkdir()
        shutil.copy(__file__, home / f"{WORKER}.py")
        env = dict(os.environ, PYTHONPATH=os.pathsep.join(
            [str(home)] + ([str(path)] if path else [])))
        self.p = subprocess.Popen([sys.executable, "-m", WORKER], cwd=home, env=env, text=True,
                                  stdin=subprocess.PIPE, stdout=subprocess.PIPE)
        self.ask(None)

    def ask(self, request: list[Any] | None) -> Any:
        assert self.p.stdin is not None and self.p.stdout is not None
        if request is not None:
            self.p.stdin.write(json.dumps(request) + "\n")
            self.p.stdin.flush()
        line = self.p.stdout.readline()
        if not line:
            raise RuntimeError(f"the bench worker exited ({self.p.wait()})")
        return json.loads(line)

    def close(self) -> None:
        try:
            assert self.p.stdin is not None
            self.p.stdin.write(json.dumps(["quit"]) + "\n")
            self.p.stdin.close()
            self.p.wait(30)
        except (OSError, subprocess.TimeoutExpired):
            self.p.kill()


def bench(ticks: int, rounds: int, against: str | None,
          progress: Any | None = None) -> dict[str, Any]:
    with tempfile.TemporaryDirectory(prefix="bench-tick-") as tmp:
        scratch = Path(tmp)
        names = ["this tree"] + ([against] if against else [])
        paths = [None] + ([export_tree(against, scratch / "base")] if against else [])
        workers: list[_Process] = []
        try:
            for path in paths:
                workers.append(_Process(path, scratch))
            runs: list[list[dict[str, float]]] = [[] for _ in workers]
            for r in range(rounds):
                for i in (range(len(workers)) if r % 2 == 0 else reversed(range(len(workers)))):
                    runs[i].append(workers[i].ask(["measure", ticks]))
                if progress:
                    progress.update("bench tick", (r + 1) / rounds)
            result: dict[str, Any] = {"ticks": ticks, "rounds": rounds, "trees": names,
                                      "us_per_tick": {}}
            for name, tree_runs in zip(names, runs, strict=True):
                result["us_per_tick"][name] = {m: [x[m] for x in tree_runs] for m in MEASURES}
            if against:
                traces = []
                for i, w in enumerate(workers):
                    w.ask(["trace", ticks, str(scratch / f"trace{i}.npz")])
                    traces.append(np.load(scratch / f"trace{i}.npz"))
                result["ratio"] = {m: [a[m] / b[m] for a, b in zip(*runs, strict=True)]
                                   for m in MEASURES}
                result["trace_max_abs_diff"] = {
                    k: float(np.nanmax(np.abs(traces[0][k] - traces[1][k]), initial=0.0))
                    for k in ("x", "forces", "reading")}
                result["trace_identical"] = all(
                    traces[0][k].tobytes() == traces[1][k].tobytes()
                    for k in ("x", "forces", "reading"))
        finally:
            for w in workers:
                w.close()
    return result


def register_bench(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("tick", help="the emulator's CPU per servo tick in process: "
                       "Hardware.tick (at hold, in a sway) and the write path")
    p.add_argument("--ticks", type=int, default=5000, help="timed ticks per measure and round")
    p.add_argument("--rounds", type=int, default=5, help="rounds (alternated with --against)")
    p.add_argument("--against", metavar="REV", help="also measure this git revision of the "
                   "repository, alternated, and compare the two trees' sway traces")
    p.add_argument("--json", action="store_true", help="print the result as JSON")
    p.set_defaults(func=cmd_bench)


def cmd_bench(args: argparse.Namespace) -> int:
    from handarm.console import ProgressLine, table

    if args.ticks < 1 or args.rounds < 1:
        raise ValueError("--ticks and --rounds must be >= 1")
    r = bench(args.ticks, args.rounds, args.against, None if args.json else ProgressLine())
    if args.json:
        print(json.dumps(r, indent=2))
        return 0
    rows = []
    for m in MEASURES:
        row: list[object] = [m]
        for name in r["trees"]:
            runs = r["us_per_tick"][name][m]
            row.append(f"{np.median(runs):.1f} ({min(runs):.1f}-{max(runs):.1f})")
        if "ratio" in r:
            ratios = r["ratio"][m]
            row.append(f"{np.median(ratios):.2f} ({min(ratios):.2f}-{max(ratios):.2f})")
        rows.append(row)
    headers = ["CPU us per tick", *(f"{n}: median (range)" for n in r["trees"])]
    if "ratio" in r:
        headers.append(f"ratio this tree / {args.against}")
    print(table(headers, rows))
    print(f"{r['rounds']} rounds of {r['ticks']} ticks per measure")
    if "trace_identical" in r:
        same = "bit for bit the same" if r["trace_identical"] else \
            "different: largest |difference| " + ", ".join(
                f"{k} {v:.3g}" for k, v in r["trace_max_abs_diff"].items())
        print(f"sway traces ({r['ticks']} ticks) of the two trees: {same}")
    return 0


if __name__ == "__main__":
    serve(sys.stdin, sys.stdout)
