"""The report's simulations: the solver closed on an ideal manipulator (q += T qdot).

As in sec. 5, the manipulator/control system is modelled by its forward kinematics; contact is
a stiff spring on the task point (`kinematics.contact`). One run records every step.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from handarm.kinematics import solver
from handarm.kinematics.contact import Plane
from handarm.kinematics.models import Model
from handarm.kinematics.solver import Reference
from handarm.kinematics.solver_params import SolverParams

ReferenceLaw = Callable[[float], Reference]
Progress = Callable[[float], None]


@dataclass(frozen=True)
class RunSpec:
    name: str
    model: Model
    params: SolverParams
    q0: np.ndarray
    reference: ReferenceLaw  # t -> what the task asks for at t
    duration: float
    plane: Plane | None = None  # contact on the task point (POINT tasks)
    notes: str = ""


@dataclass
class RunLog:
    """Time series of one run; every array has one row per step."""

    spec: RunSpec
    t: np.ndarray
    q: np.ndarray
    qdot: np.ndarray
    x: np.ndarray
    x_d: np.ndarray
    x_ref: np.ndarray
    force: np.ndarray
    force_d: np.ndarray
    alpha: np.ndarray
    lam: np.ndarray
    e_norm: np.ndarray
    flags: dict[str, np.ndarray] = field(default_factory=dict)


def contact_force(model: Model, plane: Plane | None, x: np.ndarray) -> np.ndarray:
    """The sensed contact force in task coordinates (position rows only)."""
    F = np.zeros(model.m)
    if plane is None:
        return F
    p = np.zeros(3)
    rows = model.layout.position
    p[: len(rows)] = x[list(rows)]
    f3 = plane.force(p)
    F[list(rows)] = f3[: len(rows)]
    return F


def run(spec: RunSpec, progress: Progress | None = None) -> RunLog:
    model, params = spec.model, spec.params
    steps = round(spec.duration / params.dt)
    n, m = model.n, model.m
    log = RunLog(
        spec=spec, t=np.arange(steps) * params.dt, q=np.zeros((steps, n)),
        qdot=np.zeros((steps, n)), x=np.zeros((steps, m)), x_d=np.zeros((steps, m)),
        x_ref=np.zeros((steps, m)), force=np.zeros((steps, m)), force_d=np.zeros((steps, m)),
        alpha=np.zeros((steps, 3)), lam=np.zeros(steps), e_norm=np.zeros(steps),
        flags={k: np.zeros(steps, dtype=bool)
               for k in ("latched", "stuck", "damped", "limited", "scaled")})
    ws = solver.make_workspace(model)
    state = solver.initial_state(model)
    q = np.array(spec.q0, dtype=float)
    F = contact_force(model, spec.plane, model.kinematics(q, ws.data)[0])
    now = spec.reference(0.0)
    every = max(1, steps // 100)
    for k in range(steps):
        t = k * params.dt
        nxt = spec.reference(t + params.dt)
        qdot, state, diag = solver.step(model, state, q, nxt, F, params, ws)
        log.q[k], log.qdot[k], log.x[k], log.x_d[k] = q, qdot, diag.x, now.x
        log.x_ref[k], log.force[k] = diag.x_ref, F
        if now.force is not None:
            log.force_d[k] = now.force
        log.alpha[k], log.lam[k], log.e_norm[k] = diag.alpha, diag.lam, diag.e_norm
        for name, value in (("latched", diag.latched), ("stuck", diag.stuck),
                            ("damped", diag.damped), ("limited", diag.limited),
                            ("scaled", diag.velocity_scale < 1.0)):
            log.flags[name][k] = value
        q = solver.integrate(q, qdot, params.dt)
        if spec.plane is not None:
            F = contact_force(model, spec.plane, model.kinematics(q, ws.data)[0])
        now = nxt
        if progress is not None and (k % every == 0 or k == steps - 1):
            progress((k + 1) / steps)
    return log
