"""One step of the report's kinematic inversion (sec. 3-4): a pure function.

    qdot, state, diag = step(model, state, joint_state, reference, measured_force, params)

1. x = f(q), J (analytic); along force-controlled rows the reference is set by the force loop
   (`force.py`); e = x_ref - x (eq. 5). K_E = K_E I on position and distance rows and
   K_E l^2 on orientation rows (l = orientation_length_m): a task that mixes metres and radians
   is not dimensionally homogeneous (sec. 7), and with l = 1 m the Puma's orientation rows
   dominate the descent and the hand-object runs lag by 7 mm; l = 0.1 m (a hand's size)
   balances them.
2. The basic solution qdot_A = lambda J^T K_E e with lambda fixed (eq. 9), with the feed-forward
   term (eq. 8, regularised: + eps in the denominator) or adaptive (eq. 10-11, T = params.dt).
   The caller passes x_d at the END of the step (t + T), so the adaptive gain aims at the next
   sample's target (against the current one it halves the error: 0.53 -> 0.27 mm in a
   prototype of the modified scheme).
   Adaptive: lambda_n = min(eq. 11, step_cap / (T sigma_max^2)), sigma_max^2 the largest
   eigenvalue of K^1/2 J S J^T K^1/2. Eq. 11 is the exact line search along S J^T K_E e; it is
   optimal for that mixed direction, not per task mode, so it overshoots the stiffest mode and
   the error zig-zags, flipping joint velocities every step (37 % of the steps in planar-force
   with step_cap = 0). At step_cap = 1 no mode changes sign, and V still decreases (V is a
   parabola in lambda, decreasing on [0, 2 lambda_11]). Note that with S = I eq. 11 is a
   Rayleigh quotient, lambda_11 = |g|^2 / (T g^T J^T K J g) >= 1 / (T sigma_max^2), so at the
   default step_cap = 1 the cap always binds: the step is the largest gain for which no task
   mode overshoots, recomputed from J_n at every step; eq. 11 itself acts for step_cap in
   (1, 2) or 0 (off) and for a non-identity S.
3. Stuck (end of sec. 3): |J^T K_E e| <= stuck_ratio |J|_F |K_E e| while |e| > stuck_error_m,
   i.e. K_E e in Null(J^T). It is left by a joint-space move of `escape_speed` rad/s along the
   right singular vector of the smallest task singular value (the direction that changes the
   rank-deficient J), first signed towards mid-range, then keeping the sign of the previous
   escape step until the condition clears; reported as `stuck`.
4. qdot_S = qdot_A + a1 P_F qdot_A + a2 P_P qdot_A + a3 qdot_N3 (sec. 4.4, `gains.py`,
   `projectors.py`); J_F^+ and J_P^+ are damped only below `sigma_threshold` (reported).
   Above it (the usual case) they are exact and only applied to the vectors at hand through a
   QR factorisation; below it the terms come from the explicit SVD-based damped inverses.
5. Velocity limits: the whole step is scaled by one scalar <= 1 (S_n alone cannot enforce them:
   lambda_n(c S) = lambda_n(S) / c); then joints are clipped so q + T qdot stays inside the
   limits (reported as `limited`; it breaks exactness, so it is the last line, not a control).

The arithmetic runs in small numba kernels on the `Workspace` buffers (`_descent`,
`_adaptive_gain`, `projectors.add_null_space_terms`, `_limit`); the model is used only through
`model.kinematics`, `model.task_error` and its attributes, and the gain policy is any callable.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from functools import lru_cache

import numpy as np
from numba import njit

from . import gains, projectors
from .force import force_reference
from .linalg import damped_pinv, symmetric_eigenvalues
from .models.base import Model, ModelData, TaskLayout
from .solver_params import SolverParams


@dataclass(frozen=True)
class Reference:
    """What the task asks for at the end of this step (t + T)."""

    x: np.ndarray  # x_d (m,)
    xdot: np.ndarray | None = None  # xdot_d, used by eq. 8 (None = 0)
    force: np.ndarray | None = None  # F_d (m,), sensed convention (force.py); None = no force
    force_axes: np.ndarray | None = None  # bool (m,): rows under force control
    q_finger: np.ndarray | None = None  # eq. 19's q_Fd (None = the model's start posture)
    segment: int = 0  # a new segment releases the alpha latch


@dataclass(frozen=True)
class SolverState:
    latch: gains.LatchState = field(default_factory=gains.LatchState)
    segment: int = 0
    force_integral: np.ndarray | None = None
    stuck_steps: int = 0
    escape: np.ndarray | None = None  # the last escape velocity while stuck


@dataclass(frozen=True)
class Diagnostics:
    x: np.ndarray  # measured task position f(q) (m,)
    e: np.ndarray  # task error (m,)
    e_norm: float  # |e| over motion rows
    alpha: tuple[float, float, float]
    lam: float  # lambda used (1/s)
    latched: bool
    stuck: bool
    damped: bool  # a damped inverse acted this step
    velocity_scale: float  # <= 1
    limited: bool  # a joint was clipped at its limit
    x_ref: np.ndarray = field(repr=False)  # reference after the force loop


@dataclass
class Workspace:
    """Per-caller buffers (Pinocchio-style data) for one model.

    The compiled kernels allocate their own small temporaries: inside numba an allocation
    costs less than passing one more array into a kernel.
    """

    data: ModelData
    finger_threshold: np.ndarray  # (2, n_f) eq. 20 thresholds of the finger joints
    finger_qlim: np.ndarray  # (2, n_f)
    finger_q0: np.ndarray  # (n_f,) eq. 19's default q_Fd: the model's start posture
    all_rows: np.ndarray  # (m,) True: the motion rows without a force reference
    ones: np.ndarray  # (n,) S_n = I
    Ke: np.ndarray  # (m,) K_E e
    g: np.ndarray  # (n,) J^T K_E e
    direction: np.ndarray  # (n,) S J^T K_E e


def _read_only(a: np.ndarray) -> np.ndarray:
    a.setflags(write=False)
    return a


def make_workspace(model: Model) -> Workspace:
    n, m = model.n, model.m
    return Workspace(
        data=model.make_data(),
        finger_threshold=_read_only(model.threshold[:, model.finger]),
        finger_qlim=_read_only(model.qlim[:, model.finger]),
        finger_q0=_read_only(model.q0[model.finger]),
        all_rows=_read_only(np.ones(m, dtype=bool)), ones=_read_only(np.ones(n)),
        Ke=np.zeros(m), g=np.zeros(n), direction=np.zeros(n))


@lru_cache(maxsize=64)
def _task_stiffness(layout: TaskLayout, K_E: float, orientation_length_m: float) -> np.ndarray:
    """The diagonal of K_E: K_E on position and distance rows, K_E l^2 on orientation rows."""
    weights = np.full(layout.dim, K_E)
    if layout.orientation:
        weights[list(layout.orientation)] *= orientation_length_m**2
    return _read_only(weights)


@njit(cache=True)
def _all_finite(v: np.ndarray) -> bool:
    finite = True
    for value in v:
        finite &= math.isfinite(value)
    return finite


@njit(cache=True)
def _descent(J: np.ndarray, e: np.ndarray, K_E: np.ndarray, motion_rows: np.ndarray,
             Ke: np.ndarray, g: np.ndarray) -> tuple[float, float, float, float, float]:
    """Ke = K_E e and g = J^T K_E e; returns |e_motion|, |e|, |K_E e|, |g|, |J|_F."""
    m, n = J.shape
    e_motion2 = e2 = Ke2 = J2 = 0.0
    for r in range(m):
        Ke[r] = K_E[r] * e[r]
        e2 += e[r] * e[r]
        Ke2 += Ke[r] * Ke[r]
        if motion_rows[r]:
            e_motion2 += e[r] * e[r]
    g2 = 0.0
    for c in range(n):
        s = 0.0
        for r in range(m):
            s += J[r, c] * Ke[r]
            J2 += J[r, c] * J[r, c]
        g[c] = s
        g2 += s * s
    return math.sqrt(e_motion2), math.sqrt(e2), math.sqrt(Ke2), math.sqrt(g2), math.sqrt(J2)


@njit(cache=True)
def _adaptive_gain(J: np.ndarray, g: np.ndarray, S: np.ndarray, K_E: np.ndarray, dt: float,
                   step_cap: float, d: np.ndarray) -> float:
    """Eq. 11 along d = S g (into d), capped at step_cap / (T sigma_max^2) (0: no cap).

    sigma_max^2 is the largest eigenvalue of K^1/2 J S J^T K^1/2.
    """
    m, n = J.shape
    gd = 0.0
    for c in range(n):
        d[c] = S[c] * g[c]
        gd += g[c] * d[c]
    denominator = 0.0
    for r in range(m):
        Jd = 0.0
        for c in range(n):
            Jd += J[r, c] * d[c]
        denominator += Jd * (K_E[r] * Jd)
    if denominator <= 1e-300:
        return 0.0
    lam = gd / (dt * denominator)
    if step_cap > 0.0:
        A = np.empty((m, m))
        for r in range(m):
            for k in range(r + 1):
                s = 0.0
                for c in range(n):
                    s += J[r, c] * S[c] * J[k, c]
                A[r, k] = math.sqrt(K_E[r]) * s * math.sqrt(K_E[k])
        eigenvalues = np.empty(m)
        symmetric_eigenvalues(A, eigenvalues, np.empty(m))
        lam = min(lam, step_cap / (dt * eigenvalues.max()))
    return lam


def _lambda(params: SolverParams, J: np.ndarray, Ke: np.ndarray, g: np.ndarray,
            xdot: np.ndarray | None, K_E: np.ndarray, ws: Workspace,
            ) -> tuple[float, np.ndarray]:
    if params.lambda_mode == "fixed":
        return params.lam, g
    if params.lambda_mode == "feedforward":
        ff = 0.0 if xdot is None else float(Ke @ xdot) / (float(g @ g) + params.ff_eps)
        return params.lam + ff, g
    S = ws.ones if params.S is None else np.asarray(params.S, dtype=float)
    lam = _adaptive_gain(J, g, S, K_E, params.dt, params.step_cap, ws.direction)
    return lam, ws.direction


@njit(cache=True)
def _limit(qdot: np.ndarray, q: np.ndarray, qlim: np.ndarray, qdot_max: np.ndarray,
           dt: float, velocity_limits: bool) -> tuple[float, bool]:
    """Step 5 in place on qdot; returns (velocity scale, a joint was clipped)."""
    n = qdot.shape[0]
    scale = 1.0
    if velocity_limits:
        peak = 0.0
        for i in range(n):
            peak = max(peak, abs(qdot[i]) / qdot_max[i])
        if peak > 1.0:
            scale = 1.0 / peak
            for i in range(n):
                qdot[i] *= scale
    limited = False
    for i in range(n):
        lo = (qlim[0, i] - q[i]) / dt
        hi = (qlim[1, i] - q[i]) / dt
        if qdot[i] < lo or qdot[i] > hi:
            limited = True
    if limited:
        for i in range(n):
            lo = min((qlim[0, i] - q[i]) / dt, 0.0)
            hi = max((qlim[1, i] - q[i]) / dt, 0.0)
            qdot[i] = min(max(qdot[i], lo), hi)
    return scale, limited


def _add_damped_null_space_terms(J: np.ndarray, qdot_A: np.ndarray, arm: np.ndarray,
                                 finger: np.ndarray, alphas: gains.Alphas, rate: np.ndarray,
                                 params: SolverParams, qdot: np.ndarray) -> bool:
    """Step 4 near a singularity of J_F or J_P, from the explicit damped inverses (SVD)."""
    a1, a2, a3 = alphas
    damped = False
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
    return damped


def _escape(model: Model, J: np.ndarray, q: np.ndarray, speed: float,
            previous: np.ndarray | None) -> np.ndarray:
    """Joint-space escape velocity; keeps the sign of the previous escape step."""
    _, _, Vt = np.linalg.svd(J)
    v = Vt[min(J.shape) - 1]
    if previous is not None:
        sign = 1.0 if float(v @ previous) >= 0.0 else -1.0
    else:
        mid = 0.5 * (model.qlim[0] + model.qlim[1])
        sign = 1.0 if float(v @ (mid - q)) >= 0.0 else -1.0
    return sign * speed * v


def step(model: Model, state: SolverState, q: np.ndarray, reference: Reference,
         measured_force: np.ndarray | None, params: SolverParams,
         workspace: Workspace | None = None) -> tuple[np.ndarray, SolverState, Diagnostics]:
    """One solver step; returns (qdot, new state, diagnostics). No hidden state."""
    if not _all_finite(q):
        raise ValueError("joint state holds a non-finite value")
    ws = workspace or make_workspace(model)
    x, J = model.kinematics(q, ws.data)
    m = len(x)
    K_E = _task_stiffness(model.layout, params.K_E, params.orientation_length_m)

    # Force loop: the reference of the force rows.
    x_ref = np.array(reference.x, dtype=float)
    integral = state.force_integral if state.force_integral is not None else np.zeros(m)
    motion_rows = ws.all_rows
    if reference.force is not None:
        if measured_force is None:
            raise ValueError("a force reference needs a measured force")
        axes = np.asarray(reference.force_axes, dtype=bool)
        force_x, integral = force_reference(x_ref, x, integral, reference.force,
                                            measured_force, axes, params.K_F, params.force_ki,
                                            params.dt, params.force_lead_m)
        x_ref = np.where(axes, force_x, x_ref)
        motion_rows = ~axes
    if not _all_finite(x_ref):
        raise ValueError("reference holds a non-finite value")

    e = model.task_error(x_ref, x)
    Ke, g = ws.Ke, ws.g
    e_norm, full_e_norm, Ke_norm, g_norm, J_norm = _descent(J, e, K_E, motion_rows, Ke, g)

    # Stuck: K_E e in Null(J^T).
    stuck = full_e_norm > params.stuck_error_m and g_norm <= params.stuck_ratio * J_norm * Ke_norm

    lam, direction = _lambda(params, J, Ke, g, reference.xdot, K_E, ws)
    qdot_A = lam * direction

    # Behaviour: alpha gains and null-space terms.
    new_segment = reference.segment != state.segment
    latch = gains.LatchState() if new_segment else state.latch
    arm, finger = model.arm, model.finger
    damped = False
    alphas: tuple[float, float, float] = (0.0, 0.0, 0.0)
    qdot = qdot_A.copy()
    if len(arm) and len(finger):
        inputs = gains.GainInputs(
            q_finger=q[finger], threshold=ws.finger_threshold, qlim=ws.finger_qlim,
            e_norm=e_norm, e_max=params.e_max, mu=params.mu, nu=params.nu, beta=params.beta,
            gamma=params.gamma, handover_time_s=params.handover_time_s, dt=params.dt)
        alphas, latch = gains.policy(params.behaviour)(inputs, latch)
        a1, a2, a3 = alphas
        if a1 > 0.0 or a2 > 0.0 or a3 > 0.0:
            q_Fd = ws.finger_q0 if reference.q_finger is None else reference.q_finger
            rate = np.asarray(params.posture_gain * (q_Fd - q[finger]), dtype=float)
            if not projectors.add_null_space_terms(J, qdot_A, arm, finger, a1, a2, a3, rate,
                                                   params.sigma_threshold, qdot):
                damped = _add_damped_null_space_terms(J, qdot_A, arm, finger, alphas, rate,
                                                      params, qdot)

    escape = None
    if stuck:
        escape = _escape(model, J, q, params.escape_speed, state.escape)
        qdot += escape

    scale, limited = _limit(qdot, q, model.qlim, model.qdot_max, params.dt,
                            params.velocity_limits)
    if not _all_finite(qdot):
        raise FloatingPointError("solver produced a non-finite joint velocity")
    new_state = SolverState(latch=latch, segment=reference.segment, force_integral=integral,
                            stuck_steps=state.stuck_steps + 1 if stuck else 0, escape=escape)
    diag = Diagnostics(x=x.copy(), e=e.copy(), e_norm=e_norm, alpha=alphas, lam=lam,
                       latched=latch.latched, stuck=stuck, damped=damped,
                       velocity_scale=scale, limited=limited, x_ref=x_ref)
    return qdot, new_state, diag


def initial_state(model: Model) -> SolverState:
    return SolverState(force_integral=np.zeros(model.m))


def integrate(q: np.ndarray, qdot: np.ndarray, dt: float) -> np.ndarray:
    """q_{n+1} = q_n + T qdot_n: the ideal manipulator of the report's simulations."""
    return q + dt * qdot


__all__ = ["Diagnostics", "Reference", "SolverParams", "SolverState", "Workspace",
           "initial_state", "integrate", "make_workspace", "step"]
