"""Metrics of one run, computed from its time series alone (no solver internals)."""

from __future__ import annotations

from typing import Any

import numpy as np

from .runner import RunLog

CHATTER_LEVEL = 0.05  # fraction of a joint's velocity limit


def chatter_fraction(qdot: np.ndarray, qdot_max: np.ndarray) -> float:
    """Fraction of steps where a joint velocity reverses sign above 5 % of its limit."""
    if len(qdot) < 2:
        return 0.0
    prev, cur = qdot[:-1], qdot[1:]
    big = np.maximum(np.abs(prev), np.abs(cur)) > CHATTER_LEVEL * qdot_max
    return float(np.mean(np.any((prev * cur < 0.0) & big, axis=1)))


def _first_time(t: np.ndarray, mask: np.ndarray) -> float | None:
    return float(t[np.argmax(mask)]) if np.any(mask) else None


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
    out: dict[str, Any] = {
        "model": model.name,
        "behaviour": spec.params.behaviour,
        "duration_s": float(t[-1] + spec.params.dt),
        "max_tracking_error_m": float(lin.max()),
        "final_tracking_error_m": float(lin[-1]),
        "joint_travel_rad": np.abs(np.diff(q, axis=0)).sum(axis=0).tolist(),
        "arm_start_time_s": _first_time(t, arm_moved),
        "finger_final_offset_rad": (q[-1, model.finger] - q[0, model.finger]).tolist(),
        "max_joint_limit_violation_rad": float(max(0.0, excess.max())),
        "chatter_fraction": chatter_fraction(log.qdot, model.qdot_max),
        "latch_time_s": _first_time(t, log.flags["latched"]),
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
