"""`handarm report RUN_DIR`: the summary and the plots of a launched run, from its recording.

Everything comes from the MCAP file alone: the solver's diagnostics and the set-points of the
task (rebuilt into the simulations' `RunLog`, so that the same metrics and the same figures
apply on the bus: `sim.metrics.run_metrics`, `sim.plots`), the encoder positions (the
measured tracking error), the latency of every control cycle (`latency.LatencyJoin`), the
controllers' counters and the recorder's own counts.

The servos beside the algorithm: the measured error |x_d - f(q_encoders)| of the task, each
joint's hold error at the task's end (the controller's command less its encoder, in rad and
encoder counts), and `servo.png`: every joint's command and encoder position over the run,
with the difference in counts; `animation.gif`: the Puma and the hand at their encoders'
positions through the task, beside the hand alone (sim/animation.py).
"""

from __future__ import annotations

import argparse
import bisect
import json
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np

from handarm import config
from handarm.console import table
from handarm.kinematics import models
from handarm.protocol import messages as msg
from handarm.servo_emulator import plant
from handarm.sim import animation, plots
from handarm.sim.metrics import run_metrics
from handarm.sim.runner import RunLog, RunSpec
from handarm.supervisor.task import MODEL_JOINTS, parse

from . import reader
from .hops import LatencyJoin

FLAGS = ("latched", "stuck", "damped")


class ReportError(ValueError):
    """The recording cannot give the summary (missing, cut short, or holds no task)."""


def _read(path: Path, window_ns: tuple[int, int] | None = None) -> dict[str, Any]:
    """One pass over the recording: what the summary needs, grouped; the latency of the
    cycles whose origin lies within `window_ns` (None: all)."""
    diag: list[dict[str, Any]] = []
    servo: dict[str, list[tuple[int, list[float], list[float]]]] = {}
    setpoints: dict[int, dict[str, Any]] = {}
    forces: dict[int, list[float]] = {}
    status: dict[str, dict[str, Any]] = {}
    tasks: list[str] = []
    join = LatencyJoin(window_ns)
    for topic, _, m in reader.messages(path):
        if not reader.has_header(m):
            continue  # a liveliness token, or a malformed message someone put on a key
        kind = topic.split("/", 2)[2]
        join.add(topic, m)
        if kind == "sys/diag":
            diag.append(m)
        elif kind == "sys/setpoint":
            setpoints[m["tick"]] = m
        elif kind == "sys/forces":
            forces[m["tick"]] = m["tips"][:3]
        elif kind.startswith("ctrl/") and kind.endswith("/status"):
            status[m["controller"]] = m
        elif kind.startswith("ctrl/") and kind.endswith("/state"):
            servo.setdefault(m["controller"], []).append((m["tick"], m["q_cmd"], m["q"]))
        elif kind == "ops/command" and m["command"] == "task":
            tasks.append(m["argument"])
    return {"diag": diag, "setpoints": setpoints, "forces": forces, "status": status,
            "tasks": tasks, "join": join, "servo": servo}


def servo_series(servo: dict[str, list[tuple[int, list[float], list[float]]]], first: int,
                 last: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(ticks, q_cmd, q_meas) of the 15 joints over ticks first..last: at each tick that every
    controller's state reported, each controller's command and encoder position."""
    by_tick: list[dict[int, tuple[list[float], list[float]]]] = []
    for name in msg.CONTROLLER_SLICES:
        by_tick.append({k: (c, q) for k, c, q in servo.get(name, []) if first <= k <= last})
    ticks = sorted(set.intersection(*(set(d) for d in by_tick))) if by_tick else []
    q_cmd = np.array([np.concatenate([d[k][0] for d in by_tick]) for k in ticks])
    q_meas = np.array([np.concatenate([d[k][1] for d in by_tick]) for k in ticks])
    return np.array(ticks, dtype=np.int64), q_cmd.reshape(-1, 15), q_meas.reshape(-1, 15)


def hold_errors(q_cmd: np.ndarray, q_meas: np.ndarray) -> dict[str, Any]:
    """Each joint's hold error at the last common tick: command less encoder, rad and counts.
    A joint in contact (a finger pressing on a surface or squeezing the object) holds the
    difference its force asks for: there it is the compliance, not an error."""
    names = models.get("hand-arm").joint_names
    if not len(q_cmd):
        return {}
    error = q_cmd[-1] - q_meas[-1]
    counts = np.round(error / plant.hand_arm_params().resolution, 3)
    return {"joints": list(names), "error_rad": error.tolist(),
            "error_counts": counts.tolist(),
            "max_counts": {"puma": float(np.abs(counts[:6]).max()),
                           "hand": float(np.abs(counts[6:]).max())}}


def _newest(forces: dict[int, list[float]], ticks: list[int]) -> np.ndarray:
    """Per cycle tick, the newest filtered forces of a tick at or before it (sys/forces
    comes at the kinematics rate, a tick before each cycle's: what the cycle took); zero
    before the first."""
    have = sorted(forces)
    out = np.zeros((len(ticks), 3))
    for i, tick in enumerate(ticks):
        j = bisect.bisect_right(have, tick) - 1
        if j >= 0:
            out[i] = forces[have[j]]
    return out


def _runlog(rows: list[dict[str, Any]], setpoints: dict[int, dict[str, Any]],
            forces: dict[int, list[float]], task_text: str, cfg: config.Config
            ) -> tuple[RunLog, np.ndarray]:
    """The task's cycles as the simulations' RunLog (the model's joints only), and
    f(q_measured) of each cycle."""
    task = parse(task_text)
    model = models.get(task.model)
    joints = MODEL_JOINTS[task.model]
    rate = cfg.supervisor.kinematics.rate_hz
    params = replace(cfg.solver, dt=1.0 / rate, behaviour=rows[-1]["behaviour"])
    rows = [r for r in rows if r["tick"] in setpoints]
    k = len(rows)
    q = np.array([np.asarray(setpoints[r["tick"]]["q"])[joints] for r in rows])
    qdot = np.array([np.asarray(setpoints[r["tick"]]["qdot"])[joints] for r in rows])
    x_d = np.array([r["x_d"] for r in rows])
    F = np.zeros((k, model.m))
    Fd = np.zeros((k, model.m))
    if task.kind == "force":
        n = np.asarray(task.normal) / np.linalg.norm(task.normal)
        Fd[:, list(model.layout.position)] = task.force_N * n
        F[:, list(model.layout.position)] = _newest(forces, [r["tick"] for r in rows])
    spec = RunSpec(name="bus", model=model, params=params, q0=q[0],
                   reference=lambda t: None, duration=k * params.dt)  # type: ignore[arg-type]
    log = RunLog(spec=spec, t=np.array([r["task_t"] for r in rows]) - rows[0]["task_t"],
                 q=q, qdot=qdot, x=np.array([r["x"] for r in rows]), x_d=x_d, x_ref=x_d,
                 force=F, force_d=Fd, alpha=np.array([r["alpha"] for r in rows]),
                 lam=np.array([r["lam"] for r in rows]),
                 e_norm=np.array([r["e_norm"] for r in rows]),
                 flags={f: np.array([r[f] for r in rows]) for f in FLAGS})
    log.flags["limited"] = np.zeros(k, dtype=bool)
    log.flags["scaled"] = np.array([r["velocity_scale"] < 1.0 for r in rows])
    return log, np.array([r["x_meas"] for r in rows])


def summarise(path: Path, plots_dir: Path | None = None, cfg: config.Config | None = None,
              window_ns: tuple[int, int] | None = None) -> dict[str, Any]:
    """The run's summary from its recording; figures into `plots_dir` (None: none); the
    latency over the cycles whose origin_ns (their controller state's sampling time,
    time.monotonic_ns() of the emulator's host) lies within `window_ns` (None: every one)."""
    if not path.exists():
        raise ReportError(f"{path}: no such recording")
    try:
        stats = reader.stats(path)
        data = _read(path, window_ns)
    except ValueError as e:
        raise ReportError(str(e)) from None
    cfg = cfg or config.Config()
    lat = data["join"].summary()
    diag = data["diag"]
    out: dict[str, Any] = {
        "recording": {"path": str(path), "messages": stats["totals"]["messages"],
                      "sequence_gaps": stats["totals"]["sequence_gaps"],
                      "stale": stats["totals"]["stale"]},
        "latency_us": lat["end_to_end"], "latency_hops_us": lat["hops"],
        "controllers": {c: {"mode": s["mode"], "fault": s["fault"],
                            "applied": s["applied"], "rejected": {
                                k.removeprefix("rejected_"): s[k] for k in (
                                    "rejected_stale", "rejected_foreign", "rejected_invalid",
                                    "rejected_limits", "rejected_mode")},
                            "missed_periods": s["missed_periods"], "overruns": s["overruns"]}
                        for c, s in sorted(data["status"].items())},
        "overruns": max((s["overruns"] for s in data["status"].values()), default=0),
    }
    if diag:
        span_s = (diag[-1]["t_ns"] - diag[0]["t_ns"]) * 1e-9
        cycles = diag[-1]["cycles"] - diag[0]["cycles"]
        out["loop_rate_hz"] = cycles / span_s if span_s > 0 else 0.0
        out["late_cycles"] = diag[-1]["late"] - diag[0]["late"]  # while a task ran
        out["late_fraction"] = out["late_cycles"] / max(cycles, 1)
    if not data["tasks"]:
        return out
    text = data["tasks"][-1]
    name = parse(text).name
    rows = [r for r in diag if r["task"] == name]
    if len(rows) < 2:
        raise ReportError(f"{path}: the task {name} ran for {len(rows)} cycle(s)")
    log, x_meas = _runlog(rows, data["setpoints"], data["forces"], text, cfg)
    metrics = run_metrics(log)
    pos = list(log.spec.model.layout.position)
    measured = np.linalg.norm(log.x_d[:, pos] - x_meas[:, pos], axis=1)
    ticks, q_cmd, q_meas = servo_series(data["servo"], rows[0]["tick"], rows[-1]["tick"])
    out["task"] = name
    out["metrics"] = metrics
    out["tracking"] = {
        "max_error_m": metrics["max_tracking_error_m"],
        "final_error_m": metrics["final_tracking_error_m"],
        "measured_max_error_m": float(measured.max()),
        "measured_final_error_m": float(measured[-1]),
    }
    out["hold"] = hold_errors(q_cmd, q_meas)
    if plots_dir is not None:
        made = _figures(log, x_meas, name, plots_dir)
        if len(ticks):
            made.append(plots.servo((ticks - ticks[0]) * cfg.emulator.tick_s, q_cmd, q_meas,
                                    models.get("hand-arm").joint_names,
                                    plant.hand_arm_params().resolution,
                                    f"{name} on the bus: command and encoder, every joint",
                                    plots_dir / "servo.png"))
            made.append(_animation(log, (ticks - ticks[0]) * cfg.emulator.tick_s, q_meas,
                                   text, cfg, plots_dir / "animation.gif"))
        out["files"] = [str(p.name) for p in made]
    return out


def _figures(log: RunLog, x_meas: np.ndarray, name: str, out: Path) -> list[Path]:
    measured = replace(log, x=x_meas, spec=replace(log.spec, name="measured (encoders)"))
    setpoint = replace(log, spec=replace(log.spec, name="set-point f(q_s)"))
    made = [plots.task([setpoint, measured],
                       f"{name} on the bus: task space", out / "task.png"),
            plots.joints(log, f"{name} on the bus: set-point joints", out / "joints.png")]
    if np.any(log.force_d != 0.0):
        made.append(plots.force([log], f"{name} on the bus: desired and sensed force",
                                out / "force.png"))
    return made


def _animation(log: RunLog, t: np.ndarray, q_meas: np.ndarray, task_text: str,
               cfg: config.Config, path: Path) -> Path:
    """The hand-arm at its encoders' positions, the task's desired path; a force task's
    surface."""
    task = parse(task_text)
    model = models.get("hand-arm")
    path_d = log.x_d[:, list(log.spec.model.layout.position)]
    plane = cfg.world.plane if task.kind == "force" and cfg.emulator.plane_contact else None
    held = cfg.emulator.held_object
    motions = [animation.Motion("Puma and hand (encoders)", model, t, q_meas, path_d, plane,
                                held_object=held),
               animation.Motion("the hand", model, t, q_meas, path_d, plane, hand=True,
                                held_object=held)]
    return animation.animate(motions, f"{task.name} on the bus", path)


def run_config(run_dir: Path) -> config.Config:
    """The configuration a launch ran with (its launch.json), or the defaults."""
    meta = run_dir / "launch.json"
    if not meta.exists():
        return config.Config()
    m = json.loads(meta.read_text(encoding="utf-8"))
    return config.load(None if m["config"] is None else Path(m["config"]), m["overrides"])


def text(summary: dict[str, Any]) -> str:
    """The summary as the launch prints it."""
    rows = [["processes", ", ".join(f"{k} {v}" for k, v in summary.get("processes",
                                                                         {}).items())]]
    if "tracking" in summary:
        t = summary["tracking"]
        rows += [["task", summary["task"]],
                 ["max error (algorithm) mm", 1e3 * t["max_error_m"]],
                 ["final error (algorithm) mm", 1e3 * t["final_error_m"]],
                 ["max error (measured) mm", 1e3 * t["measured_max_error_m"]],
                 ["final error (measured) mm", 1e3 * t["measured_final_error_m"]],
                 ["arm start s", summary["metrics"]["arm_start_time_s"]],
                 ["finger final offset rad", max(abs(v) for v in summary["metrics"][
                     "finger_final_offset_rad"])]]
        if summary.get("hold"):
            worst = summary["hold"]["max_counts"]
            rows.append(["hold error counts, Puma / hand", f"{worst['puma']:.1f} / "
                         f"{worst['hand']:.1f}"])
        if "final_force_error_N" in summary["metrics"]:
            rows.append(["force error N (last 1 s)", summary["metrics"]["final_force_error_N"]])
    if "latency_us" in summary:
        lat = summary["latency_us"]
        rows.append(["latency us p50/p99/max", f"{lat['p50']:.0f} / {lat['p99']:.0f} / "
                     f"{lat['max']:.0f}"])
    if "loop_rate_hz" in summary:
        rows.append(["loop rate Hz", summary["loop_rate_hz"]])
        rows.append(["late cycles", summary["late_cycles"]])
    if summary.get("cpu_percent"):
        rows.append(["CPU % of a core", ", ".join(f"{k} {v:.0f}" for k, v in
                                                   summary["cpu_percent"].items())])
    if "recording" in summary:
        r = summary["recording"]
        rows.append(["recording", f"{r['messages']} messages, {r['sequence_gaps']} gaps, "
                     f"{r['path']}"])
    if summary.get("error"):
        rows.append(["error", summary["error"]])
    return table(["", ""], rows)


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("report", help="rebuild a launched run's summary and plots from its "
                       "recording")
    p.add_argument("run_dir", type=Path, metavar="RUN_DIR",
                   help="the launch's output directory (holding recording.mcap)")
    p.add_argument("--json", action="store_true", help="print the summary as JSON")
    p.set_defaults(func=cmd_report)


def cmd_report(args: argparse.Namespace) -> int:
    path = args.run_dir / "recording.mcap"
    if not args.run_dir.is_dir():
        raise ReportError(f"{args.run_dir}: not a directory")
    summary = summarise(path, args.run_dir, run_config(args.run_dir))
    print(json.dumps(summary, indent=2) if args.json else text(summary))
    return 0

