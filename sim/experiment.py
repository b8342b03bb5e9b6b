"""Run one scenario end to end: every run, its CSV, metrics.json and the figures."""

from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from handarm.config import Config

from . import animation, plots
from .metrics import COMPARISONS, accelerations, run_metrics
from .runner import RunLog, run
from .scenarios import SCENARIOS

ProgressFn = Callable[[str, float], None]


def write_csv(log: RunLog, path: Path) -> Path:
    """One row per step: time, joints, velocities, task, references, forces, gains, flags."""
    model = log.spec.model
    columns: list[tuple[str, np.ndarray]] = [("t", log.t[:, None])]
    columns += [(f"q_{n}", log.q[:, [j]]) for j, n in enumerate(model.joint_names)]
    columns += [(f"qdot_{n}", log.qdot[:, [j]]) for j, n in enumerate(model.joint_names)]
    for prefix, data in (("x", log.x), ("xd", log.x_d), ("xref", log.x_ref), ("F", log.force),
                         ("Fd", log.force_d)):
        columns += [(f"{prefix}_{n}", data[:, [r]]) for r, n in enumerate(model.task_names)]
    columns += [(f"alpha{i + 1}", log.alpha[:, [i]]) for i in range(3)]
    columns += [("lambda", log.lam[:, None]), ("e_norm", log.e_norm[:, None])]
    columns += [(name, flag[:, None].astype(float)) for name, flag in log.flags.items()]
    header = ",".join(name for name, _ in columns)
    np.savetxt(path, np.hstack([c for _, c in columns]), delimiter=",", header=header,
               comments="", fmt="%.9g")
    return path


def figures(name: str, logs: list[RunLog], out: Path,
            comparison: dict[str, Any] | None = None) -> list[Path]:
    scenario = SCENARIOS[name]
    made: list[Path] = []
    if scenario.kind == "capability":
        made.append(plots.capability(
            logs, [accelerations(log.qdot, log.spec.params.dt) for log in logs],
            f"{name}: the report's eq. 20-22 against the dynamic rule ({scenario.figure})",
            out / "capability.png"))
        for log in logs:
            made.append(plots.joints(log, f"{name}: joints, {log.spec.name} rule",
                                     out / f"joints_{log.spec.name}.png"))
    if scenario.kind == "partition" and comparison is not None:
        made.append(plots.partition(comparison["rows"], f"{name}: object motions, "
                                    "finger-first, per partition", out / "partition.png"))
        largest = comparison["largest_with_joints_1_3_still"]
        for log in logs:  # each partition's largest motion done with joints 1-3 still
            partition, motion = log.spec.name.split(".", 1)
            if motion in largest.get(partition, {}).values():
                made.append(plots.grasp(log, f"{name} {log.spec.name}: joints 1-3 still",
                                        out / f"object_{log.spec.name}.png"))
    if scenario.kind == "convergence":
        for case in dict.fromkeys(log.spec.notes for log in logs):
            made.append(plots.convergence(
                [log for log in logs if log.spec.notes == case],
                f"{name} {case}: the error in each task direction", out / f"{case}.png"))
    if scenario.kind in ("line", "force"):
        made.append(plots.task(logs, f"{name}: task space ({scenario.figure})",
                               out / "task.png"))
        for log in logs:
            made.append(plots.joints(log, f"{name}: joints, {log.spec.name} scheme",
                                     out / f"joints_{log.spec.name}.png"))
    if scenario.kind == "force":
        made.append(plots.force(logs, f"{name}: desired and applied force (Fig. 10)",
                                out / "force.png"))
    if scenario.kind == "object":
        for log in logs:
            made.append(plots.grasp(log, f"{name} {log.spec.name}: {log.spec.notes}",
                                    out / f"object_{log.spec.name}.png"))
    made.append(animate(name, logs, out / "animation.gif"))
    return made


def animate(name: str, logs: list[RunLog], path: Path) -> Path:
    """animation.gif: each run's robot side by side with its desired path (a held object's
    runs: the hand)."""
    motions = [animation.Motion(
        log.spec.name, log.spec.model, log.t, log.q,
        log.x_d[:, list(log.spec.model.layout.position)], log.spec.plane,
        hand=SCENARIOS[name].kind == "object", held_object=SCENARIOS[name].kind == "object")
        for log in logs]
    return animation.animate(motions, f"{name} ({SCENARIOS[name].figure})", path)


def run_scenario(name: str, cfg: Config, out: Path, progress: ProgressFn | None = None,
                 ) -> dict[str, Any]:
    """Run every run of a scenario, write the outputs into `out`, return the metrics."""
    if name not in SCENARIOS:
        raise ValueError(f"unknown scenario {name!r}; known: {', '.join(SCENARIOS)}")
    out.mkdir(parents=True, exist_ok=True)
    logs, runs = [], {}
    for spec in SCENARIOS[name].build(cfg):
        label = f"{name} {spec.name}"
        log = run(spec, None if progress is None else (lambda f, lb=label: progress(lb, f)))
        logs.append(log)
        runs[spec.name] = run_metrics(log)
        write_csv(log, out / f"{spec.name}.csv")
    compare = COMPARISONS.get(SCENARIOS[name].kind)
    comparison = None if compare is None else compare(cfg, runs)
    made = figures(name, logs, out, comparison)
    metrics = {"scenario": name, "figure": SCENARIOS[name].figure, "runs": runs,
               "files": sorted(p.name for p in [*made, *out.glob("*.csv")])}
    if comparison is not None:
        metrics["comparison"] = comparison
    (out / "metrics.json").write_text(json.dumps(metrics, indent=2) + "\n", encoding="utf-8")
    return metrics
