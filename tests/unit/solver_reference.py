"""The solver step as plain numpy, the oracle of test_solver_oracle.py.

`reference_step` is `solver.step` written from the module's docstring (steps 1-5) with numpy's
linear algebra: J^T K_E e as a product, the gain cap from `np.linalg.eigvalsh`, the null-space
terms from the explicit pseudo-inverses (`linalg.damped_pinv`, an SVD; exact where no damping
acts) and `projectors`' term functions, the force loop of `force.force_reference`, the limits
as array operations. x and J come from `model.task` and `model.task_jacobian`. The compiled
step must agree to rounding (1e-12).
"""

from __future__ import annotations

import numpy as np

from handarm.kinematics import gains, projectors
from handarm.kinematics.force import force_reference
from handarm.kinematics.linalg import damped_pinv
from handarm.kinematics.models import Model
from handarm.kinematics.solver import Diagnostics, Reference, SolverState
from handarm.kinematics.solver_params import SolverParams


def task_stiffness(model: Model, params: SolverParams) -> np.ndarray:
    K_E = np.full(model.m, params.K_E)
    K_E[list(model.layout.orientation)] *= params.orientation_length_m**2
    return K_E


def gain(model: Model, params: SolverParams, J: np.ndarray, Ke: np.ndarray, g: np.ndarray,
         xdot: np.ndarray | None, K_E: np.ndarray) -> tuple[float, np.ndarray]:
    """(lambda, the descent direction): eq. 9, eq. 8 or eq. 11 with its cap."""
    if params.lambda_mode == "fixed":
        return params.lam, g
    if params.lambda_mode == "feedforward":
        ff = 0.0 if xdot is None else float(Ke @ xdot) / (float(g @ g) + params.ff_eps)
        return params.lam + ff, g
    S = np.ones(model.n) if params.S is None else np.asarray(params.S, dtype=float)
    d = S * g
    Jd = J @ d
    denominator = float(Jd @ (K_E * Jd))
    if denominator <= 1e-300:
        return 0.0, d
    lam = float(g @ d) / (params.dt * denominator)
    if params.step_cap > 0.0:
        B = np.sqrt(K_E)[:, None] * J
        sigma2 = np.linalg.eigvalsh((B * S) @ B.T)[-1]
        lam = min(lam, params.step_cap / (params.dt * sigma2))
    return lam, d


def limit(qdot: np.ndarray, q: np.ndarray, model: Model, params: SolverParams,
          ) -> tuple[np.ndarray, float, bool]:
    """Step 5: (qdot, velocity scale, a joint was clipped)."""
    scale = 1.0
    if params.velocity_limits:
        peak = float(np.max(np.abs(qdot) / model.qdot_max))
        if peak > 1.0:
            scale = 1.0 / peak
            qdot = qdot * scale
    lo = (model.qlim[0] - q) / params.dt
    hi = (model.qlim[1] - q) / params.dt
    limited = bool(np.any((qdot < lo) | (qdot > hi)))
    if limited:
        qdot = np.clip(qdot, np.minimum(lo, 0.0), np.maximum(hi, 0.0))
    return qdot, scale, limited


def escape(model: Model, J: np.ndarray, q: np.ndarray, speed: float,
           previous: np.ndarray | None) -> np.ndarray:
    v = np.linalg.svd(J)[2][min(J.shape) - 1]
    towards = previous if previous is not None else 0.5 * (model.qlim[0] + model.qlim[1]) - q
    return (1.0 if float(v @ towards) >= 0.0 else -1.0) * speed * v


def reference_step(model: Model, state: SolverState, q: np.ndarray, reference: Reference,
                   measured_force: np.ndarray | None, params: SolverParams,
                   ) -> tuple[np.ndarray, SolverState, Diagnostics]:
    if not np.all(np.isfinite(q)):
        raise ValueError("joint state holds a non-finite value")
    x, J = model.task(q), model.task_jacobian(q)
    K_E = task_stiffness(model, params)
    x_ref = np.array(reference.x, dtype=float)
    integral = state.force_integral if state.force_integral is not None else np.zeros(model.m)
    motion = np.ones(model.m, dtype=bool)
    if reference.force is not None:
        axes = np.asarray(reference.force_axes, dtype=bool)
        force_x, integral = force_reference(x_ref, x, integral, reference.force,
                                            measured_force, axes, params.K_F, params.force_ki,
                                            params.dt, params.force_lead_m)
        x_ref = np.where(axes, force_x, x_ref)
        motion = ~axes
    if not np.all(np.isfinite(x_ref)):
        raise ValueError("reference holds a non-finite value")
    e = model.task_error(x_ref, x)
    Ke = K_E * e
    g = J.T @ Ke
    e_norm = float(np.linalg.norm(e[motion]))
    stuck = bool(np.linalg.norm(e) > params.stuck_error_m and np.linalg.norm(g)
                 <= params.stuck_ratio * np.linalg.norm(J) * np.linalg.norm(Ke))
    lam, direction = gain(model, params, J, Ke, g, reference.xdot, K_E)
    qdot_A = lam * direction

    latch = gains.LatchState() if reference.segment != state.segment else state.latch
    alphas: tuple[float, float, float] = (0.0, 0.0, 0.0)
    qdot = qdot_A.copy()
    damped = False
    arm, finger = model.arm, model.finger
    if len(arm) and len(finger):
        inputs = gains.GainInputs(
            q_finger=q[finger], threshold=model.threshold[:, finger], qlim=model.qlim[:, finger],
            e_norm=e_norm, e_max=params.e_max, mu=params.mu, nu=params.nu, beta=params.beta,
            gamma=params.gamma, handover_time_s=params.handover_time_s, dt=params.dt,
            qdot_max=model.qdot_max[finger], velocity_margin=params.velocity_margin,
            arm_response_s=float(np.max(model.qdot_max[arm] / model.qddot_max[arm])))
        alphas, latch = gains.policy(params.behaviour)(inputs, latch)
        a1, a2, a3 = alphas
        q_Fd = model.q0[finger] if reference.q_finger is None else reference.q_finger
        rate = params.posture_gain * (q_Fd - q[finger])
        if a1 > 0.0:
            JF = damped_pinv(J[:, finger], params.sigma_threshold, params.damping_max)
            damped |= JF.damped
            qdot += a1 * projectors.arm_blocking_term(J, qdot_A, arm, finger, JF.matrix)
        if a2 > 0.0 or a3 > 0.0:
            JP = damped_pinv(J[:, arm], params.sigma_threshold, params.damping_max)
            damped |= JP.damped
            if a2 > 0.0:
                qdot += a2 * projectors.finger_blocking_term(J, qdot_A, arm, finger, JP.matrix)
            if a3 > 0.0:
                qdot += a3 * projectors.posture_term(J, rate, arm, finger, JP.matrix)
    escape_velocity = None
    if stuck:
        escape_velocity = escape(model, J, q, params.escape_speed, state.escape)
        qdot = qdot + escape_velocity
    qdot, scale, limited = limit(qdot, q, model, params)
    if not np.all(np.isfinite(qdot)):
        raise FloatingPointError("solver produced a non-finite joint velocity")
    new_state = SolverState(latch=latch, segment=reference.segment, force_integral=integral,
                            stuck_steps=state.stuck_steps + 1 if stuck else 0,
                            escape=escape_velocity)
    diag = Diagnostics(x=x, e=e, e_norm=e_norm, alpha=alphas, lam=lam, latched=latch.latched,
                       stuck=stuck, damped=damped, velocity_scale=scale, limited=limited,
                       x_ref=x_ref)
    return qdot, new_state, diag
