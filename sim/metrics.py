"""Metrics of one run, computed from its time series alone (no solver internals), and the
comparison tables of the scenarios that set an option of sec. 7 against the report's scheme."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np

from handarm.config import Config

from .runner import RunLog

CHATTER_LEVEL = 0.05  # fraction of a joint's velocity limit
CONVERGED_M = 1e-4  # converged: position and distance errors below 0.1 mm ...
CONVERGED_RAD = 1e-3  # ... and the orientation error below 1 mrad
HANDED_OVER = 0.01  # the handover is over once a1 is below this


def chatter_fraction(qdot: np.ndarray, qdot_max: np.ndarray) -> float:
    """Fraction of steps where a joint velocity reverses sign above 5 % of its limit."""
    if len(qdot) < 2:
        return 0.0
    prev, cur = qdot[:-1], qdot[1:]
    big = np.maximum(np.abs(prev), np.abs(cur)) > CHATTER_LEVEL * qdot_max
    return float(np.mean(np.any((prev * cur < 0.0) & big, axis=1)))


def _first_time(t: np.ndarray, mask: np.ndarray) -> float | None:
    return float(t[np.argmax(mask)]) if np.any(mask) else None


def accelerations(qdot: np.ndarray, dt: float) -> np.ndarray:
    """Each step's joint acceleration (qdot_k - qdot_{k-1}) / T, from rest before the first."""
    return np.diff(qdot, axis=0, prepend=np.zeros((1, qdot.shape[1]))) / dt


def convergence_time(t: np.ndarray, lin: np.ndarray, ang: np.ndarray) -> float | None:
    """The first time from which the errors stay within CONVERGED_M and CONVERGED_RAD to the
    end of the run; None if they are outside at the end."""
    outside = np.flatnonzero((lin >= CONVERGED_M) | (ang >= CONVERGED_RAD))
    if not len(outside):
        return float(t[0])
    return None if outside[-1] == len(t) - 1 else float(t[outside[-1] + 1])


def _errors(log: RunLog) -> tuple[np.ndarray, np.ndarray]:
    """Per-sample (position/distance error norm, orientation error norm) on motion rows."""
    model = log.spec.model
    e = np.array([model.task_error(log.x_d[k], log.x[k]) for k in range(len(log.t))])
    motion = np.ones(model.m, dtype=bool)
    force_rows = np.any(log.force_d != 0.0, axis=0)
    motion &= ~force_rows
    metric = [r for r in (*model.layout.position, *model.layout.distance) if motion[r]]
    ori = list(model.layout.orientation)
    lin = np.linalg.norm(e[:, metric], axis=1) if metric else np.zeros(len(e))
    ang = np.linalg.norm(e[:, ori], axis=1) if ori else np.zeros(len(e))
    return lin, ang


def run_metrics(log: RunLog) -> dict[str, Any]:
    spec, model = log.spec, log.spec.model
    t, q = log.t, log.q
    lin, ang = _errors(log)
    arm_moved = np.any(np.abs(q[:, model.arm] - q[0, model.arm]) > 1e-6, axis=1)
    excess = np.maximum(model.qlim[0] - q, q - model.qlim[1])
    acceleration = np.abs(accelerations(log.qdot, spec.params.dt)) / model.qddot_max
    latched = log.flags["latched"]
    handed = latched & (log.alpha[:, 0] < HANDED_OVER)
    latch_time, handed_time = _first_time(t, latched), _first_time(t, handed)
    out: dict[str, Any] = {
        "model": model.name,
        "behaviour": spec.params.behaviour,
        "duration_s": float(t[-1] + spec.params.dt),
        "max_tracking_error_m": float(lin.max()),
        "final_tracking_error_m": float(lin[-1]),
        "final_orientation_error_rad": float(ang[-1]),
        "convergence_time_s": convergence_time(t, lin, ang),
        "joint_travel_rad": np.abs(np.diff(q, axis=0)).sum(axis=0).tolist(),
        "arm_start_time_s": _first_time(t, arm_moved),
        "finger_final_offset_rad": (q[-1, model.finger] - q[0, model.finger]).tolist(),
        "max_joint_limit_violation_rad": float(max(0.0, excess.max())),
        "chatter_fraction": chatter_fraction(log.qdot, model.qdot_max),
        "peak_velocity_ratio": float((np.abs(log.qdot) / model.qdot_max).max()),
        "peak_acceleration_ratio": float(acceleration.max()),
        "steps_over_acceleration_limit": int(np.any(acceleration > 1.0, axis=1).sum()),
        "latch_time_s": latch_time,
        "handover_s": (None if latch_time is None or handed_time is None
                       else handed_time - latch_time),
        "steps": len(t),
        "steps_stuck": int(log.flags["stuck"].sum()),
        "steps_damped": int(log.flags["damped"].sum()),
        "steps_velocity_scaled": int(log.flags["scaled"].sum()),
        "steps_joint_limited": int(log.flags["limited"].sum()),
    }
    if model.layout.orientation:
        out["max_orientation_error_rad"] = float(ang.max())
    if np.any(log.force_d != 0.0):
        out.update(_force_metrics(log))
    if model.layout.distance:
        out.update(_object_metrics(log, lin, ang))
    return out


def _force_metrics(log: RunLog) -> dict[str, Any]:
    spec = log.spec
    rows = np.any(log.force_d != 0.0, axis=0)
    F, Fd = log.force[:, rows], log.force_d[:, rows]
    last = log.t >= log.t[-1] - 1.0 + 0.5 * spec.params.dt
    magnitude = np.linalg.norm(log.force, axis=1)
    return {
        "final_force_error_N": float(np.mean(np.linalg.norm(F[last] - Fd[last], axis=1))),
        "desired_force_N": float(np.linalg.norm(Fd[-1])),
        "final_force_N": float(np.mean(np.linalg.norm(F[last], axis=1))),
        "contact_time_s": _first_time(log.t, magnitude > 0.0),
        "max_force_N": float(magnitude.max()),
        "K_F": spec.params.K_F,
        "force_ki": spec.params.force_ki,
        "contact_stiffness_N_per_m": spec.plane.stiffness if spec.plane else None,
    }


def _object_metrics(log: RunLog, lin: np.ndarray, ang: np.ndarray) -> dict[str, Any]:
    layout = log.spec.model.layout
    pos, dist = list(layout.position), list(layout.distance)
    pos_err = np.linalg.norm(log.x_d[:, pos] - log.x[:, pos], axis=1)
    d = log.x[:, dist]
    return {
        "object_pose_error": {"position_m": float(pos_err.max()),
                              "orientation_rad": float(ang.max())},
        "max_fingertip_distance_change_m": np.abs(d - d[0]).max(axis=0).tolist(),
        "final_distance_error_m": np.abs(log.x_d[-1, dist] - d[-1]).tolist(),
    }


# ---------------------------------------------------------------- comparisons (sec. 7)


def capability_table(cfg: Config, runs: dict[str, dict[str, Any]]) -> dict[str, Any]:
    """dynamic-alpha: each rule's tracking, its peak joint velocity and acceleration against
    the limits, the handover, chatter."""
    keys = ("max_tracking_error_m", "final_tracking_error_m", "peak_velocity_ratio",
            "peak_acceleration_ratio", "steps_over_acceleration_limit",
            "steps_velocity_scaled", "latch_time_s", "handover_s", "chatter_fraction")
    return {"rows": [{"run": name, "behaviour": m["behaviour"], **{k: m[k] for k in keys}}
                     for name, m in runs.items()]}


def _done(m: dict[str, Any]) -> bool:
    return (m["final_tracking_error_m"] < CONVERGED_M
            and m["final_orientation_error_rad"] < CONVERGED_RAD)


def partition_table(cfg: Config, runs: dict[str, dict[str, Any]]) -> dict[str, Any]:
    """wrist-in-hand: each motion's travel of Puma joints 1-3 and of the whole Puma under
    each partition, whether it was done (converged at the end), and per partition the
    largest translation and rotation done with joints 1-3 still."""
    s = cfg.scenarios.wrist_in_hand
    rows, largest = [], {}
    for name, m in runs.items():
        partition, motion = name.split(".", 1)
        travel = m["joint_travel_rad"]
        still = max(travel[:3]) < s.still_rad
        rows.append({"partition": partition, "motion": motion,
                     "joints_1_3_travel_rad": sum(travel[:3]),
                     "puma_travel_rad": sum(travel[:6]),
                     "max_tracking_error_m": m["max_tracking_error_m"],
                     "max_orientation_error_rad": m["max_orientation_error_rad"],
                     "done": _done(m), "joints_1_3_still": still,
                     "latch_time_s": m["latch_time_s"]})
        kind = "translation" if motion.startswith("t") else "rotation"
        if still and _done(m):
            largest.setdefault(partition, {})[kind] = motion  # the sizes increase (config)
    return {"rows": rows, "largest_with_joints_1_3_still": largest}


def convergence_table(cfg: Config, runs: dict[str, dict[str, Any]]) -> dict[str, Any]:
    """lambda-matrix: each case's convergence time (to 0.1 mm and 1 mrad) and largest errors
    per lambda matrix, and its speed-up over the scalar gain."""
    rows = []
    for name, m in runs.items():
        case, matrix = name.split(".", 1)
        scalar = runs[f"{case}.scalar"]["convergence_time_s"]
        time = m["convergence_time_s"]
        rows.append({"case": case, "lambda_matrix": matrix, "convergence_time_s": time,
                     "speed_up": (scalar / time if scalar is not None and time else None),
                     "max_tracking_error_m": m["max_tracking_error_m"],
                     "max_orientation_error_rad": m.get("max_orientation_error_rad"),
                     "chatter_fraction": m["chatter_fraction"],
                     "steps_velocity_scaled": m["steps_velocity_scaled"]})
    return {"rows": rows}


COMPARISONS: dict[str, Callable[[Config, dict[str, dict[str, Any]]], dict[str, Any]]] = {
    "capability": capability_table,
    "partition": partition_table,
    "convergence": convergence_table,
}
