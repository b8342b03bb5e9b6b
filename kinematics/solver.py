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
   Lambda as a joint-space matrix (sec. 7; `lambda_matrix`, adaptive mode only):
   qdot_A = lambda_n Lambda_n J^T K_E e, lambda_n eq. 11 along Lambda_n g capped at
   step_cap / (T mu_max), mu_max the largest eigenvalue of K^1/2 J Lambda_n J^T K^1/2 (the
   same no-overshoot bound). diagonal: Lambda_n = diag(J^T K_E J)^-1, eq. 11's S_n
   recomputed from J_n at every step (each joint's column normalised); full: Lambda_n =
   (J^T K_E J + delta^2 I)^-1, every task mode well above delta at the same rate
   (`_adaptive_gain_matrix`). K_E (with l) weighs the task rows, Lambda the joints: the
   scalar gain's slowest mode converges at lambda_n s_min^2 = step_cap s_min^2 / (T
   s_max^2), which l trades between the position and the orientation rows but cannot lift
   for both; the full matrix removes the ratio, and with it l's effect on convergence
   (J^T K^1/2 (K^1/2 J J^T K^1/2)^-1 K^1/2 = J^T (J J^T)^-1 for delta -> 0).
3. Stuck (end of sec. 3): |J^T K_E e| <= stuck_ratio |J|_F |K_E e| while |e| > stuck_error_m,
   i.e. K_E e in Null(J^T). It is left by a joint-space move of `escape_speed` rad/s along the
   right singular vector of the smallest task singular value (the direction that changes the
   rank-deficient J), first signed towards mid-range, then keeping the sign of the previous
   escape step until the condition clears; reported as `stuck`.
4. qdot_S = qdot_A + a1 P_F qdot_A + a2 P_P qdot_A + a3 qdot_N3 (sec. 4.4, `gains.py`,
   `projectors.py`); J_F^+ and J_P^+ are damped only below `sigma_threshold` (reported).
   Above it (the usual case) they are exact and only applied to the vectors at hand through a
   QR factorisation; below it the terms come from the explicit SVD-based damped inverses.
   `params.partition` says which joints P_F blocks (`arm_blocking_split`): the model's arm,
   or with wrist-in-hand Puma joints 1-3 alone, the wrist moving with the hand.
5. Velocity limits: the whole step is scaled by one scalar <= 1 (S_n alone cannot enforce them:
   lambda_n(c S) = lambda_n(S) / c); then joints are clipped so q + T qdot stays inside the
   limits (reported as `limited`; it breaks exactness, so it is the last line, not a control).

A step is one compiled call on the `Workspace` (Pinocchio's model/data split: the model is
immutable, the workspace holds one caller's buffers): `_step` runs the kinematics, the force
loop, e, K_E e and J^T K_E e, the stuck test, lambda, the gain policy (a `gains.Constant` or
`gains.finger_first`, evaluated there with their arithmetic), qdot_A, the null-space terms
and the velocity limits. A policy that is any other callable runs in Python between two
compiled calls, `_front` (up to lambda) and `_back` (from qdot_A on), and so do eq. 8's two
dot products (numpy's) and eq. 19's q_Fd from the reference. Python keeps what needs numpy's
LAPACK or a Python object: the escape's SVD (a stuck step returns after the front part), the
damped inverses, the records returned. A model whose `kinematics` is not `Model.kinematics`
(the Pinocchio peer of `handarm bench solver`) is evaluated by its own method, and the step
goes on from its x and J. `warm_up` makes each compiled entry's first call.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from functools import lru_cache
from typing import NamedTuple

import numpy as np
from numba import njit

from . import gains, projectors
from .linalg import cholesky, cholesky_solve, damped_pinv, largest_eigenvalue
from .models.base import Model, ModelData, TaskKind, TaskLayout, evaluate
from .rotations import orientation_error
from .solver_params import LAMBDA_MATRICES, LAMBDA_MODES, PARTITIONS, SolverParams


@dataclass(frozen=True)
class Reference:
    """What the task asks for at the end of this step (t + T)."""

    x: np.ndarray  # x_d (m,)
    xdot: np.ndarray | None = None  # xdot_d, used by eq. 8 (None = 0)
    force: np.ndarray | None = None  # F_d (m,), sensed convention (force.py); None = no force
    force_axes: np.ndarray | None = None  # bool (m,): rows under force control
    q_finger: np.ndarray | None = None  # eq. 19's q_Fd (None = the model's start posture)
    segment: int = 0  # a new segment releases the alpha latch


# SolverState and Diagnostics are built at every step: immutable records as named tuples,
# which are built in a fraction of a frozen dataclass's time.


class SolverState(NamedTuple):
    latch: gains.LatchState = gains.LatchState()
    segment: int = 0
    force_integral: np.ndarray | None = None
    stuck_steps: int = 0
    escape: np.ndarray | None = None  # the last escape velocity while stuck


class Diagnostics(NamedTuple):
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
    x_ref: np.ndarray  # reference after the force loop


_UNLATCHED = gains.LatchState()
_F64 = np.dtype(np.float64)
# A named tuple from one tuple of its fields, in one C call: the class's own __new__ and
# _make are Python functions (a step builds three records).
_record = tuple.__new__

# The workspace's two arrays (`Workspace.tables`, int64, and `Workspace.work`, float64) hold
# every number of the step: a header of sizes and offsets at the start of `tables`, then the
# arrays below, each at the offset the header gives (`make_workspace` lays them out).
(_KIND, _N, _TIPS, _M, _ARM_N, _FINGER_N, _POINT_N, _ORIENTATION, _ORIENTATION_ROWS, _FUSED,
 _PF_ARM_N, _PF_HAND_N, _PF_SPLIT,
 # in `tables`: the model's indices (ancestor: K x n, 0/1), P_F's blocks (`arm_blocking_split`)
 _PARENT, _TIP_PARENT, _ANCESTOR, _POINT_AXES, _ARM, _FINGER, _PF_ARM, _PF_HAND,
 # in `work`: the model's constants, the gains (scalars, diagonals of K_E and S), the buffers
 _DH, _ALPHA_TRIG, _PRE, _TIP_TOOL, _QLIM, _QDOT_MAX, _FINGER_Q0, _FINGER_THRESHOLD,
 _FINGER_QLIM, _GAIN, _K_E, _S, _JOINT_AXES, _FRAMES, _TIP_FRAMES, _X, _J, _KE, _G, _DIRECTION,
 _QDOT_A, _RATE) = range(43)
_HEADER = 43
# The gains' scalars, at `_GAIN` in `work`: the solver's, then the gain policy's (its kind,
# a constant policy's alphas, eq. 20-22's parameters).
(_DT, _MODE, _LAM, _STEP_CAP, _STUCK_RATIO, _STUCK_ERROR, _SIGMA_THRESHOLD, _POSTURE_GAIN,
 _VELOCITY_LIMITS, _K_F, _FORCE_KI, _FORCE_LEAD, _LAMBDA_MATRIX, _LAMBDA_DAMPING, _POLICY, _A1,
 _A2, _A3, _E_MAX, _MU, _NU, _BETA, _GAMMA, _HANDOVER) = range(24)
_GAINS = 24
_ADAPTIVE = LAMBDA_MODES.index("adaptive")
_SCALAR, _DIAGONAL, _FULL = (LAMBDA_MATRICES.index(k) for k in ("scalar", "diagonal", "full"))
# The gain policy: a Python call between the two compiled calls, or evaluated inside one.
_PYTHON_POLICY, _CONSTANT_POLICY, _FINGER_FIRST = range(3)

# What the compiled calls report (the front part's refusals first).
_OK, _Q_NOT_FINITE, _REFERENCE_NOT_FINITE, _DAMPED, _QDOT_NOT_FINITE = range(5)


@njit(cache=True)
def _ints(tables: np.ndarray, at: int, size: int) -> np.ndarray:
    """The integers at header entry `at`."""
    o = tables[at]
    return tables[o:o + size]


@njit(cache=True)
def _floats(tables: np.ndarray, work: np.ndarray, at: int, size: int) -> np.ndarray:
    """The floats at header entry `at`."""
    o = tables[at]
    return work[o:o + size]


@njit(cache=True)
def _matrix(tables: np.ndarray, work: np.ndarray, at: int, rows: int, cols: int,
            ) -> np.ndarray:
    o = tables[at]
    return work[o:o + rows * cols].reshape((rows, cols))


@njit(cache=True)
def _transforms(tables: np.ndarray, work: np.ndarray, at: int, count: int) -> np.ndarray:
    """`count` 4 x 4 transforms at header entry `at`."""
    o = tables[at]
    return work[o:o + 16 * count].reshape((count, 4, 4))


@dataclass(slots=True, eq=False)
class Workspace:
    """Per-caller buffers (Pinocchio-style data) for one model, with the model's and the
    gains' numbers packed for the compiled calls.

    Each array passed into a compiled call adds to its dispatch, a view of one inside the
    call costs next to nothing, so the calls take two of the workspace's: `tables` (its
    integers: sizes, offsets, the model's indices) and `work` (its floats: the model's
    constants, the gains, packed again only when `params` is another object, and the step's
    buffers; `data` and the views below are slices of it). Inside numba an allocation costs
    less than one more argument: the kernels allocate their small temporaries there.
    """

    data: ModelData
    fused: bool  # Model.kinematics: evaluated inside the compiled call
    tables: np.ndarray
    work: np.ndarray
    gains: np.ndarray  # the gains' part of `work`
    x: np.ndarray
    J: np.ndarray
    Ke: np.ndarray  # K_E e
    g: np.ndarray  # J^T K_E e
    qdot_A: np.ndarray
    rate: np.ndarray  # eq. 19's K (q_Fd - q_F)
    qlim: np.ndarray  # (2, n), and qdot_max: the views the compiled calls pass to `_limit`
    qdot_max: np.ndarray
    n: int
    m: int
    partition: str  # the partition P_F's blocks (in `tables` too) were packed for
    pf_arm: np.ndarray  # the joints P_F blocks
    pf_hand: np.ndarray  # the joints P_F moves
    finger: np.ndarray
    finger_threshold: np.ndarray  # (2, n_f) eq. 20 thresholds of the finger joints
    finger_qlim: np.ndarray  # (2, n_f)
    finger_q0: np.ndarray  # (n_f,) eq. 19's default q_Fd: the model's start posture
    finger_qdot_max: np.ndarray  # (n_f,)
    arm_response_s: float  # tau_a of the dynamic alpha rule (gains.py)
    null_space: bool  # the model has arm and finger joints: the alpha terms apply
    params: SolverParams | None = None  # what `gains` and the fields below were packed from
    policy: gains.GainPolicy | None = None
    compiled_policy: bool = False  # a Constant or finger_first: evaluated in the compiled call
    policy_constants: tuple[float | np.ndarray, ...] = ()  # GainInputs' fields after e_norm
    feedforward: bool = False


def _read_only(a: np.ndarray) -> np.ndarray:
    a.setflags(write=False)
    return a


def _lay_out(header: np.ndarray, parts: list[tuple[int, np.ndarray | int]], start: int,
             dtype: type) -> np.ndarray:
    """The parts (header entry, array or size) one after the other from `start`, their offsets
    into the header; returns the array they fill (zeros for a size)."""
    offset = start
    for at, part in parts:
        header[at] = offset
        offset += part if isinstance(part, int) else part.size
    out = np.zeros(offset, dtype=dtype)
    for at, part in parts:
        if not isinstance(part, int):
            out[header[at]:header[at] + part.size] = part.ravel()
    return out


def arm_blocking_split(model: Model, partition: str) -> tuple[np.ndarray, np.ndarray]:
    """(the joints P_F blocks, the joints it moves) under `partition` (PARTITIONS).

    standard: the model's arm and hand. wrist-in-hand (sec. 7, "the arm would have only the
    responsibility to position the hand"): P_F / P_H blocks Puma joints 1-3 alone, and the
    wrist (joints 4-6) moves with the hand, J_F = [J_wrist  J_H] in eq. 15 (3 x 6 for
    puma-finger, 9 x 12 for hand-arm: full row rank, so P_F stays exact). P_P and eq. 19
    keep the model's split: blocking the fingers leaves the whole Puma to carry the task
    (three joints cannot orient the object, and eq. 18 would lose its exactness), and the
    fingers alone have eq. 20's thresholds and a start posture to return to.
    """
    if partition not in PARTITIONS:
        raise ValueError(f"unknown partition {partition!r}; known: {', '.join(PARTITIONS)}")
    if partition == "standard":
        return model.arm, model.finger
    if not (len(model.wrist) and len(model.finger)):
        raise ValueError(f"partition {partition} needs an arm with a wrist and a hand "
                         f"(puma-finger, hand-arm); model {model.name} has "
                         f"{'no wrist' if not len(model.wrist) else 'no hand'}")
    return (np.setdiff1d(model.arm, model.wrist),
            np.concatenate([model.wrist, model.finger]))


def make_workspace(model: Model, partition: str = "standard") -> Workspace:
    """The workspace of `model`, P_F's blocks as `partition` says (a step re-packs it for its
    params' partition)."""
    pf_arm, pf_hand = arm_blocking_split(model, partition)
    n, m, k, nf = model.n, model.m, len(model.tip_parent), len(model.finger)
    layout = model.layout
    orientation = layout.orientation
    if orientation and orientation != tuple(range(orientation[0], orientation[0] + 3)):
        raise ValueError(f"model {model.name}: orientation rows must be 3 consecutive rows")
    fused = type(model).kinematics is Model.kinematics
    header = np.zeros(_HEADER, dtype=np.int64)
    header[[_KIND, _N, _TIPS, _M, _ARM_N, _FINGER_N, _POINT_N, _ORIENTATION, _ORIENTATION_ROWS,
            _FUSED, _PF_ARM_N, _PF_HAND_N, _PF_SPLIT]] = (
        int(model.kind), n, k, m, len(model.arm), nf, len(layout.position),
        orientation[0] if orientation else 0, len(orientation), fused, len(pf_arm),
        len(pf_hand), partition != "standard")
    work = _lay_out(header, [
        (_DH, model.dh), (_ALPHA_TRIG, model.alpha_trig), (_PRE, model.pre),
        (_TIP_TOOL, model.tip_tool), (_QLIM, model.qlim), (_QDOT_MAX, model.qdot_max),
        (_FINGER_Q0, model.q0[model.finger]),
        (_FINGER_THRESHOLD, model.threshold[:, model.finger]),
        (_FINGER_QLIM, model.qlim[:, model.finger]), (_GAIN, _GAINS),
        (_K_E, m), (_S, n), (_JOINT_AXES, 16 * n), (_FRAMES, 16 * n), (_TIP_FRAMES, 16 * k),
        (_X, m), (_J, m * n), (_KE, m), (_G, n), (_DIRECTION, n), (_QDOT_A, n), (_RATE, nf),
    ], 0, np.float64)
    tables = _lay_out(header, [
        (_PARENT, model.parent), (_TIP_PARENT, model.tip_parent),
        (_ANCESTOR, model.ancestor.astype(np.int64)),
        (_POINT_AXES, np.asarray(layout.position, dtype=np.int64)), (_ARM, model.arm),
        (_FINGER, model.finger), (_PF_ARM, pf_arm), (_PF_HAND, pf_hand)], _HEADER, np.int64)
    tables[:_HEADER] = header

    def view(at: int, *shape: int) -> np.ndarray:
        return work[header[at]:header[at] + math.prod(shape)].reshape(shape)

    x, J = view(_X, m), view(_J, m, n)
    data = ModelData(axes=view(_JOINT_AXES, n, 4, 4), frames=view(_FRAMES, n, 4, 4),
                     tips=view(_TIP_FRAMES, k, 4, 4), x=x, J=J) if fused else model.make_data()
    return Workspace(
        data=data, fused=fused, tables=_read_only(tables), work=work,
        gains=view(_GAIN, _GAINS + m + n), x=x, J=J, Ke=view(_KE, m), g=view(_G, n),
        qdot_A=view(_QDOT_A, n), rate=view(_RATE, nf), qlim=view(_QLIM, 2, n),
        qdot_max=view(_QDOT_MAX, n), n=n, m=m, partition=partition, pf_arm=_read_only(pf_arm),
        pf_hand=_read_only(pf_hand), finger=model.finger,
        finger_threshold=_read_only(model.threshold[:, model.finger]),
        finger_qlim=_read_only(model.qlim[:, model.finger]),
        finger_q0=view(_FINGER_Q0, nf),
        finger_qdot_max=_read_only(model.qdot_max[model.finger]),
        arm_response_s=float(np.max(model.qdot_max[model.arm] / model.qddot_max[model.arm],
                                    initial=0.0)),
        null_space=len(model.arm) > 0 and nf > 0)


@lru_cache(maxsize=64)
def _task_stiffness(layout: TaskLayout, K_E: float, orientation_length_m: float) -> np.ndarray:
    """The diagonal of K_E: K_E on position and distance rows, K_E l^2 on orientation rows."""
    weights = np.full(layout.dim, K_E)
    if layout.orientation:
        weights[list(layout.orientation)] *= orientation_length_m**2
    return _read_only(weights)


def _use_params(model: Model, ws: Workspace, params: SolverParams) -> None:
    """Pack `params` into the workspace (once per SolverParams object); another partition
    re-packs the whole workspace (the index arrays and the buffers sized by them)."""
    if params.partition != ws.partition:
        fresh = make_workspace(model, params.partition)
        for name in Workspace.__slots__:
            setattr(ws, name, getattr(fresh, name))
    S = np.ones(model.n) if params.S is None else np.asarray(params.S, dtype=float)
    if S.shape != (model.n,):
        raise ValueError(f"S has {S.size} entries, model {model.name} has {model.n} joints")
    scalars = np.zeros(_GAINS)
    scalars[[_DT, _MODE, _LAM, _STEP_CAP, _STUCK_RATIO, _STUCK_ERROR, _SIGMA_THRESHOLD,
             _POSTURE_GAIN, _VELOCITY_LIMITS, _K_F, _FORCE_KI, _FORCE_LEAD, _LAMBDA_MATRIX,
             _LAMBDA_DAMPING]] = (
        params.dt, LAMBDA_MODES.index(params.lambda_mode), params.lam, params.step_cap,
        params.stuck_ratio, params.stuck_error_m, params.sigma_threshold, params.posture_gain,
        float(params.velocity_limits), params.K_F, params.force_ki, params.force_lead_m,
        LAMBDA_MATRICES.index(params.lambda_matrix), params.lambda_damping)
    K_E = _task_stiffness(model.layout, params.K_E, params.orientation_length_m)
    policy = gains.policy(params.behaviour)
    kind, alphas = _PYTHON_POLICY, (0.0, 0.0, 0.0)
    if policy is gains.finger_first:
        kind = _FINGER_FIRST
    elif isinstance(policy, gains.Constant):
        kind, alphas = _CONSTANT_POLICY, policy.alphas
    scalars[[_POLICY, _A1, _A2, _A3, _E_MAX, _MU, _NU, _BETA, _GAMMA, _HANDOVER]] = (
        kind, *alphas, params.e_max, params.mu, params.nu, params.beta, params.gamma,
        params.handover_time_s)
    ws.gains[:] = np.concatenate([scalars, K_E, S])
    ws.policy = policy
    ws.compiled_policy = kind != _PYTHON_POLICY
    ws.policy_constants = (params.e_max, params.mu, params.nu, params.beta, params.gamma,
                           params.handover_time_s, params.dt, ws.finger_qdot_max,
                           ws.arm_response_s, params.velocity_margin)
    ws.feedforward = params.lambda_mode == "feedforward"
    ws.params = params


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
def _line_search(J: np.ndarray, g: np.ndarray, K_E: np.ndarray, dt: float, d: np.ndarray,
                 ) -> float:
    """Eq. 11 along d: g^T d / (T (J d)^T K_E (J d)), 0 where J d vanishes."""
    m, n = J.shape
    gd = 0.0
    for c in range(n):
        gd += g[c] * d[c]
    denominator = 0.0
    for r in range(m):
        Jd = 0.0
        for c in range(n):
            Jd += J[r, c] * d[c]
        denominator += Jd * (K_E[r] * Jd)
    if denominator <= 1e-300:
        return 0.0
    return gd / (dt * denominator)


@njit(cache=True)
def _adaptive_gain(J: np.ndarray, g: np.ndarray, S: np.ndarray, K_E: np.ndarray, dt: float,
                   step_cap: float, d: np.ndarray) -> float:
    """Eq. 11 along d = S g (into d), capped at step_cap / (T sigma_max^2) (0: no cap).

    sigma_max^2 is the largest eigenvalue of K^1/2 J S J^T K^1/2, from
    `linalg.largest_eigenvalue`: the cap needs that one eigenvalue, not all of them.
    """
    m, n = J.shape
    for c in range(n):
        d[c] = S[c] * g[c]
    lam = _line_search(J, g, K_E, dt, d)
    if lam > 0.0 and step_cap > 0.0:
        JS = np.empty((m, n))  # J S and K^1/2, formed once for the m (m + 1) / 2 entries
        root_K = np.empty(m)
        for r in range(m):
            root_K[r] = math.sqrt(K_E[r])
            for c in range(n):
                JS[r, c] = J[r, c] * S[c]
        A = np.empty((m, m))
        for r in range(m):
            for k in range(r + 1):
                s = 0.0
                for c in range(n):
                    s += JS[r, c] * J[k, c]
                A[r, k] = root_K[r] * s * root_K[k]
        lam = min(lam, step_cap / (dt * largest_eigenvalue(A, np.empty(m), np.empty(m))))
    return lam


@njit(cache=True)
def _jacobi_weights(J: np.ndarray, K_E: np.ndarray) -> np.ndarray:
    """The diagonal Lambda_n: 1 / (J^T K_E J)_jj, 0 for a joint whose column is ~0."""
    m, n = J.shape
    c = np.zeros(n)
    for j in range(n):
        for r in range(m):
            c[j] += K_E[r] * J[r, j] * J[r, j]
    floor = 1e-12 * c.max()
    for j in range(n):
        c[j] = 1.0 / c[j] if c[j] > floor else 0.0
    return c


@njit(cache=True)
def _adaptive_gain_matrix(J: np.ndarray, g: np.ndarray, Ke: np.ndarray, K_E: np.ndarray,
                          dt: float, step_cap: float, damping: float, d: np.ndarray) -> float:
    """Eq. 11 along d = Lambda_n g (into d) with the full Lambda_n = (J^T K J + delta^2 I)^-1,
    capped at step_cap / (T mu_max), mu_max the largest eigenvalue of K^1/2 J Lambda_n J^T
    K^1/2 (0: no cap).

    With A = K^1/2 J, d = A^T (A A^T + delta^2 I)^-1 K^1/2 e (push-through: m x m, not
    n x n, and J^T K J's null space never inverted) and K^1/2 J Lambda_n J^T K^1/2 =
    A A^T (A A^T + delta^2 I)^-1, whose eigenvalues are s^2 / (s^2 + delta^2) for the
    singular values s of A: mu_max = s_max^2 / (s_max^2 + delta^2). Every task mode with
    s >> delta then gets the same share of the step, the largest one's.
    """
    m, n = J.shape
    A = np.empty((m, n))
    y = np.empty(m)
    for r in range(m):
        root = math.sqrt(K_E[r])
        y[r] = Ke[r] / root  # K^1/2 e
        for c in range(n):
            A[r, c] = root * J[r, c]
    G = np.empty((m, m))
    for r in range(m):
        for k in range(r + 1):
            s = 0.0
            for c in range(n):
                s += A[r, c] * A[k, c]
            G[r, k] = s
    L = np.empty((m, m))
    if not cholesky(G, damping * damping, L):
        d[:] = 0.0
        return 0.0
    z = np.empty(m)
    cholesky_solve(L, y, z)
    for c in range(n):
        s = 0.0
        for r in range(m):
            s += A[r, c] * z[r]
        d[c] = s
    lam = _line_search(J, g, K_E, dt, d)
    if lam > 0.0 and step_cap > 0.0:
        s2 = largest_eigenvalue(G, np.empty(m), np.empty(m))
        lam = min(lam, step_cap * (s2 + damping * damping) / (dt * s2))
    return lam


@njit(cache=True)
def _force_loop(x_ref: np.ndarray, x: np.ndarray, z: np.ndarray, F_d: np.ndarray,
                F: np.ndarray, axes: np.ndarray, K_F: float, ki: float, dt: float,
                lead_m: float, z_out: np.ndarray) -> None:
    """`force.force_reference` in place on x_ref's force rows (its anchor), the new integral
    into z_out: the same arithmetic, row by row (np.clip's order: max with lo, then min with
    hi, a NaN kept)."""
    rate = dt * ki
    for i in range(x_ref.shape[0]):
        if not axes[i]:
            z_out[i] = 0.0
            continue
        e_F = F_d[i] - F[i]
        zi = z[i] + rate * e_F
        anchor = x_ref[i]
        ref = anchor - K_F * (e_F + zi)
        lo, hi = x[i] - lead_m, x[i] + lead_m
        clamped = ref if math.isnan(ref) or ref > lo else lo
        clamped = clamped if math.isnan(clamped) or clamped < hi else hi
        if clamped != ref:  # the integral stops winding up while the reference is clamped
            zi = (anchor - clamped) / K_F - e_F
        x_ref[i] = clamped
        z_out[i] = zi


@njit(cache=True)
def _front_kernel(tables: np.ndarray, work: np.ndarray, q: np.ndarray, x_ref: np.ndarray,
                  out: np.ndarray, force: bool, F_d: np.ndarray, F: np.ndarray,
                  axes: np.ndarray, z: np.ndarray, z_out: np.ndarray,
                  ) -> tuple[int, float, float, bool]:
    """Steps 1-3 and lambda: (status, |e| over the motion rows, lambda, stuck).

    x and J come from the model's kinematics (a fused workspace) or are in the buffers
    already; out receives [qdot (left for `_back`); x; e]. Feed-forward lambda is left at
    params.lam, its direction g: the caller adds eq. 8's term.
    """
    if not _all_finite(q):
        return _Q_NOT_FINITE, 0.0, 0.0, False
    n, m = tables[_N], tables[_M]
    gain, K_E, S = (_floats(tables, work, _GAIN, _GAINS), _floats(tables, work, _K_E, m),
                    _floats(tables, work, _S, n))
    x, J = _floats(tables, work, _X, m), _matrix(tables, work, _J, m, n)
    Ke, g, direction = (_floats(tables, work, _KE, m), _floats(tables, work, _G, n),
                        _floats(tables, work, _DIRECTION, n))
    if tables[_FUSED]:
        k = tables[_TIPS]
        evaluate(tables[_KIND], _matrix(tables, work, _DH, n, 4),
                 _matrix(tables, work, _ALPHA_TRIG, 2, n), _ints(tables, _PARENT, n),
                 _transforms(tables, work, _PRE, n), _ints(tables, _TIP_PARENT, k),
                 _transforms(tables, work, _TIP_TOOL, k),
                 _ints(tables, _ANCESTOR, k * n).reshape((k, n)),
                 _ints(tables, _POINT_AXES, tables[_POINT_N]), q,
                 _transforms(tables, work, _JOINT_AXES, n), _transforms(tables, work, _FRAMES, n),
                 _transforms(tables, work, _TIP_FRAMES, k), x, J)
    motion_rows = np.ones(m, dtype=np.bool_)
    if force:
        _force_loop(x_ref, x, z, F_d, F, axes, gain[_K_F], gain[_FORCE_KI], gain[_DT],
                    gain[_FORCE_LEAD], z_out)
        for r in range(m):
            motion_rows[r] = not axes[r]
    if not _all_finite(x_ref):
        return _REFERENCE_NOT_FINITE, 0.0, 0.0, False
    # e = x_ref - x, orientation rows as log(R_d R^T) (Model.task_error).
    e = out[n + m:]
    for r in range(m):
        out[n + r] = x[r]
        e[r] = x_ref[r] - x[r]
    o, rows = tables[_ORIENTATION], tables[_ORIENTATION_ROWS]
    if rows:
        orientation_error(x_ref[o:o + rows], x[o:o + rows], e[o:o + rows])
    e_norm, full_e_norm, Ke_norm, g_norm, J_norm = _descent(J, e, K_E, motion_rows, Ke, g)
    # Stuck: K_E e in Null(J^T).
    stuck = (full_e_norm > gain[_STUCK_ERROR]
             and g_norm <= gain[_STUCK_RATIO] * J_norm * Ke_norm)
    if gain[_MODE] == _ADAPTIVE and gain[_LAMBDA_MATRIX] == _SCALAR:
        lam = _adaptive_gain(J, g, S, K_E, gain[_DT], gain[_STEP_CAP], direction)
    elif gain[_MODE] == _ADAPTIVE and gain[_LAMBDA_MATRIX] == _DIAGONAL:
        lam = _adaptive_gain(J, g, _jacobi_weights(J, K_E), K_E, gain[_DT], gain[_STEP_CAP],
                             direction)
    elif gain[_MODE] == _ADAPTIVE:
        lam = _adaptive_gain_matrix(J, g, Ke, K_E, gain[_DT], gain[_STEP_CAP],
                                    gain[_LAMBDA_DAMPING], direction)
    else:
        lam = gain[_LAM]
        direction[:] = g
    return _OK, e_norm, lam, stuck


@njit(cache=True)
def _front(tables: np.ndarray, work: np.ndarray, q: np.ndarray, x_ref: np.ndarray,
           out: np.ndarray) -> tuple[int, float, float, bool]:
    """`_front_kernel` without a force reference."""
    no_rows = x_ref[:0]
    return _front_kernel(tables, work, q, x_ref, out, False, no_rows, no_rows,
                         np.zeros(0, dtype=np.bool_), no_rows, no_rows)


@njit(cache=True)
def _front_force(tables: np.ndarray, work: np.ndarray, q: np.ndarray, x_ref: np.ndarray,
                 out: np.ndarray, F_d: np.ndarray, F: np.ndarray, axes: np.ndarray,
                 z: np.ndarray, z_out: np.ndarray) -> tuple[int, float, float, bool]:
    """`_front_kernel` with the force loop on the rows `axes`."""
    return _front_kernel(tables, work, q, x_ref, out, True, F_d, F, axes, z, z_out)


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


@njit(cache=True)
def _back_kernel(tables: np.ndarray, work: np.ndarray, q: np.ndarray, out: np.ndarray,
                 lam: float, a1: float, a2: float, a3: float, q_Fd: np.ndarray, stuck: bool,
                 escape: np.ndarray) -> tuple[int, float, bool]:
    """qdot_A = lam S g, steps 4 (the compiled null-space terms) and 5 into out[:n];
    returns (status, velocity scale, limited).

    _DAMPED: a J^+ the terms need would be damped; out[:n] holds qdot_A and the caller goes on
    with the damped inverses.
    """
    n, m, nf = tables[_N], tables[_M], tables[_FINGER_N]
    gain = _floats(tables, work, _GAIN, _GAINS)
    arm, finger = _ints(tables, _ARM, tables[_ARM_N]), _ints(tables, _FINGER, nf)
    J, direction = _matrix(tables, work, _J, m, n), _floats(tables, work, _DIRECTION, n)
    qdot_A, rate = _floats(tables, work, _QDOT_A, n), _floats(tables, work, _RATE, nf)
    qdot = out[:n]
    for i in range(n):
        qdot_A[i] = lam * direction[i]
        qdot[i] = qdot_A[i]
    if arm.shape[0] and nf and (a1 > 0.0 or a2 > 0.0 or a3 > 0.0):
        posture_gain = gain[_POSTURE_GAIN]
        for i in range(nf):
            rate[i] = posture_gain * (q_Fd[i] - q[finger[i]])
        threshold = gain[_SIGMA_THRESHOLD]
        if tables[_PF_SPLIT] and a1 > 0.0:  # P_F on its own blocks, into a copy: a damped
            # inverse in either call leaves qdot (= qdot_A) to the caller untouched
            pf_arm = _ints(tables, _PF_ARM, tables[_PF_ARM_N])
            pf_hand = _ints(tables, _PF_HAND, tables[_PF_HAND_N])
            terms = qdot.copy()
            if not (projectors.add_null_space_terms(J, qdot_A, pf_arm, pf_hand, a1, 0.0, 0.0,
                                                    rate, threshold, terms)
                    and projectors.add_null_space_terms(J, qdot_A, arm, finger, 0.0, a2, a3,
                                                        rate, threshold, terms)):
                return _DAMPED, 1.0, False
            qdot[:] = terms
        elif not projectors.add_null_space_terms(J, qdot_A, arm, finger, a1, a2, a3, rate,
                                                 threshold, qdot):
            return _DAMPED, 1.0, False
    if stuck:
        for i in range(n):
            qdot[i] += escape[i]
    scale, limited = _limit(qdot, q, _matrix(tables, work, _QLIM, 2, n),
                            _floats(tables, work, _QDOT_MAX, n), gain[_DT],
                            gain[_VELOCITY_LIMITS] != 0.0)
    if not _all_finite(qdot):
        return _QDOT_NOT_FINITE, scale, limited
    return _OK, scale, limited


@njit(cache=True)
def _back(tables: np.ndarray, work: np.ndarray, q: np.ndarray, out: np.ndarray, lam: float,
          a1: float, a2: float, a3: float) -> tuple[int, float, bool]:
    """`_back_kernel` not stuck, with eq. 19's q_Fd at the model's start posture."""
    return _back_kernel(tables, work, q, out, lam, a1, a2, a3,
                        _floats(tables, work, _FINGER_Q0, tables[_FINGER_N]), False, out[:0])


@njit(cache=True)
def _back_with(tables: np.ndarray, work: np.ndarray, q: np.ndarray, out: np.ndarray,
               lam: float, a1: float, a2: float, a3: float, q_Fd: np.ndarray, stuck: bool,
               escape: np.ndarray) -> tuple[int, float, bool]:
    """`_back_kernel` with a q_Fd or an escape velocity."""
    return _back_kernel(tables, work, q, out, lam, a1, a2, a3, q_Fd, stuck, escape)


@njit(cache=True)
def _compiled_policy(tables: np.ndarray, work: np.ndarray, q: np.ndarray, e_norm: float,
                     latched: bool, alpha1: float) -> tuple[float, float, float, bool, float]:
    """The alphas and the latch (latched, alpha1) of a `gains.Constant` or of
    `gains.finger_first` with `gains.eq20`: their arithmetic and comparisons in their order
    (Python's min(a, b) is b if b < a else a, max(a, b) b if b > a else a)."""
    gain = _floats(tables, work, _GAIN, _GAINS)
    if gain[_POLICY] == _CONSTANT_POLICY:
        return gain[_A1], gain[_A2], gain[_A3], latched, alpha1
    nf = tables[_FINGER_N]
    finger = _ints(tables, _FINGER, nf)
    threshold = _matrix(tables, work, _FINGER_THRESHOLD, 2, nf)
    qlim = _matrix(tables, work, _FINGER_QLIM, 2, nf)
    dq = 0.0
    q_broken = False
    for i in range(nf):
        qi = q[finger[i]]
        if qi < threshold[0, i]:
            side_t, side_l = threshold[0, i], qlim[0, i]
        elif qi > threshold[1, i]:
            side_t, side_l = threshold[1, i], qlim[1, i]
        else:
            continue
        q_broken = True
        to_limit = abs(qi - side_l)
        ratio = math.inf if to_limit <= 1e-12 else abs(qi - side_t) / to_limit
        if ratio > dq:
            dq = ratio
    e_broken = e_norm >= gain[_E_MAX]
    if not (q_broken or e_broken):
        if not latched:
            return 1.0, 0.0, 0.0, latched, alpha1
        value = 1.0
    else:
        exponent = 0.0
        if q_broken:
            exponent += gain[_MU] * dq
        if e_broken:
            exponent += gain[_NU] * (e_norm - gain[_E_MAX])
        value = math.exp(-exponent)
    previous = (alpha1 if latched else 1.0) * math.exp(-gain[_DT] / gain[_HANDOVER])
    a1 = value if value < previous else previous
    return a1, (1.0 - a1) * gain[_BETA], (1.0 - a1) * gain[_GAMMA], True, a1


@njit(cache=True)
def _step_kernel(tables: np.ndarray, work: np.ndarray, q: np.ndarray, x_ref: np.ndarray,
                 out: np.ndarray, force: bool, F_d: np.ndarray, F: np.ndarray,
                 axes: np.ndarray, z: np.ndarray, z_out: np.ndarray, latched: bool,
                 alpha1: float) -> tuple:
    """`_front_kernel`, the compiled gain policy and `_back_kernel` in one call: (status,
    |e| over the motion rows, lambda, stuck, a1, a2, a3, latched, alpha1, velocity scale,
    limited). A stuck step returns after `_front_kernel`: the escape is the caller's."""
    status, e_norm, lam, stuck = _front_kernel(tables, work, q, x_ref, out, force, F_d, F,
                                               axes, z, z_out)
    if status or stuck:
        return status, e_norm, lam, stuck, 0.0, 0.0, 0.0, latched, alpha1, 1.0, False
    a1 = a2 = a3 = 0.0
    if tables[_ARM_N] and tables[_FINGER_N]:
        a1, a2, a3, latched, alpha1 = _compiled_policy(tables, work, q, e_norm, latched, alpha1)
    status, scale, limited = _back_kernel(
        tables, work, q, out, lam, a1, a2, a3,
        _floats(tables, work, _FINGER_Q0, tables[_FINGER_N]), False, out[:0])
    return status, e_norm, lam, stuck, a1, a2, a3, latched, alpha1, scale, limited


@njit(cache=True)
def _step(tables: np.ndarray, work: np.ndarray, q: np.ndarray, x_ref: np.ndarray,
          out: np.ndarray, latched: bool, alpha1: float) -> tuple:
    """`_step_kernel` without a force reference."""
    no_rows = x_ref[:0]
    return _step_kernel(tables, work, q, x_ref, out, False, no_rows, no_rows,
                        np.zeros(0, dtype=np.bool_), no_rows, no_rows, latched, alpha1)


@njit(cache=True)
def _step_force(tables: np.ndarray, work: np.ndarray, q: np.ndarray, x_ref: np.ndarray,
                out: np.ndarray, F_d: np.ndarray, F: np.ndarray, axes: np.ndarray,
                z: np.ndarray, z_out: np.ndarray, latched: bool, alpha1: float) -> tuple:
    """`_step_kernel` with the force loop on the rows `axes`."""
    return _step_kernel(tables, work, q, x_ref, out, True, F_d, F, axes, z, z_out, latched,
                        alpha1)


def _add_damped_null_space_terms(J: np.ndarray, qdot_A: np.ndarray, arm: np.ndarray,
                                 finger: np.ndarray, pf_arm: np.ndarray, pf_hand: np.ndarray,
                                 alphas: gains.Alphas, rate: np.ndarray, params: SolverParams,
                                 qdot: np.ndarray) -> bool:
    """Step 4 near a singularity of J_F or J_P, from the explicit damped inverses (SVD); P_F
    on its own blocks (`arm_blocking_split`)."""
    a1, a2, a3 = alphas
    damped = False
    if a1 > 0.0:
        JF = damped_pinv(J[:, pf_hand], params.sigma_threshold, params.damping_max)
        damped |= JF.damped
        qdot += a1 * projectors.arm_blocking_term(J, qdot_A, pf_arm, pf_hand, JF.matrix)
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
    """One solver step; returns (qdot, new state, diagnostics). No hidden state: the
    workspace holds buffers and what it packed from the model and `params`."""
    ws = make_workspace(model) if workspace is None else workspace
    if params is not ws.params:
        _use_params(model, ws, params)
    n, m, tables, work = ws.n, ws.m, ws.tables, ws.work
    x_d = reference.x
    if type(x_d) is np.ndarray and x_d.dtype is _F64 and x_d.shape == (m,):
        x_ref = x_d.copy()  # np.array(x_d, dtype=float), without parsing a dtype
    else:
        x_ref = np.array(x_d, dtype=float)
        if x_ref.shape != (m,):
            raise ValueError(f"reference x has shape {x_ref.shape}, expected ({m},)")
    out = np.empty(n + 2 * m)  # qdot, x, e
    if not ws.fused:
        if not _all_finite(q):
            raise ValueError("joint state holds a non-finite value")
        x, J = model.kinematics(q, ws.data)
        ws.x[:] = x
        ws.J[:] = J
    integral = state.force_integral
    if integral is None:
        integral = np.zeros(m)
    latch = state.latch if reference.segment == state.segment else _UNLATCHED
    # One compiled call where the policy is compiled and Python has no part before the null
    # space terms (eq. 8's numpy dot products, a q_Fd to convert); else two, the policy between.
    one_call = ws.compiled_policy and reference.q_finger is None and not (
        ws.feedforward and reference.xdot is not None)
    force = reference.force
    if force is not None:
        if measured_force is None:
            raise ValueError("a force reference needs a measured force")
        # Copies: the compiled calls' argument types stay those `warm_up` loads (a read-only
        # or strided array would be compiled for anew at its first step).
        F_d, F = np.array(force, dtype=float), np.array(measured_force, dtype=float)
        axes = np.array(reference.force_axes, dtype=bool)
        z, integral = integral, np.empty(m)
        if not F_d.shape == F.shape == axes.shape == z.shape == (m,):
            raise ValueError(f"force reference, measured force, force axes and the force "
                             f"integral need shape ({m},)")
    if one_call:
        if force is None:
            result = _step(tables, work, q, x_ref, out, latch.latched, latch.alpha1)
        else:
            result = _step_force(tables, work, q, x_ref, out, F_d, F, axes, z, integral,
                                 latch.latched, latch.alpha1)
        status, e_norm, lam, stuck = result[:4]
    elif force is None:
        status, e_norm, lam, stuck = _front(tables, work, q, x_ref, out)
    else:
        status, e_norm, lam, stuck = _front_force(tables, work, q, x_ref, out, F_d, F, axes, z,
                                                  integral)
    if status and status <= _REFERENCE_NOT_FINITE:  # the refusals of the front part
        raise ValueError("joint state holds a non-finite value" if status == _Q_NOT_FINITE
                         else "reference holds a non-finite value")
    escape = None
    if one_call and not stuck:
        status, _, _, _, a1, a2, a3, latched, alpha1, scale, limited = result
        alphas = (a1, a2, a3)
        if latched:
            latch = _record(gains.LatchState, (True, alpha1, None))
    else:
        if ws.feedforward and reference.xdot is not None:
            g = ws.g
            lam += float(ws.Ke @ reference.xdot) / (float(g @ g) + params.ff_eps)
        # Behaviour: alpha gains and null-space terms.
        alphas = (0.0, 0.0, 0.0)
        if ws.null_space:
            inputs = _record(gains.GainInputs, (q[ws.finger], ws.finger_threshold,
                                                ws.finger_qlim, e_norm, *ws.policy_constants))
            alphas, latch = ws.policy(inputs, latch)
        a1, a2, a3 = alphas
        if stuck or reference.q_finger is not None:
            q_Fd = ws.finger_q0
            if reference.q_finger is not None:
                q_Fd = np.array(reference.q_finger, dtype=float)
                if q_Fd.shape != ws.finger_q0.shape:
                    raise ValueError(f"q_finger has shape {q_Fd.shape}, expected "
                                     f"{ws.finger_q0.shape}")
            if stuck:
                escape = _escape(model, ws.J, q, params.escape_speed, state.escape)
            status, scale, limited = _back_with(tables, work, q, out, lam, a1, a2, a3, q_Fd,
                                                stuck, out[:0] if escape is None else escape)
        else:
            status, scale, limited = _back(tables, work, q, out, lam, a1, a2, a3)
    qdot = out[:n]
    damped = False
    if status:
        if status == _DAMPED:
            damped = _add_damped_null_space_terms(ws.J, ws.qdot_A, model.arm, model.finger,
                                                  ws.pf_arm, ws.pf_hand, alphas, ws.rate,
                                                  params, qdot)
            if escape is not None:
                qdot += escape
            scale, limited = _limit(qdot, q, ws.qlim, ws.qdot_max, params.dt,
                                    params.velocity_limits)
        if status == _QDOT_NOT_FINITE or not _all_finite(qdot):
            raise FloatingPointError("solver produced a non-finite joint velocity")
    new_state = _record(SolverState, (latch, reference.segment, integral,
                                      state.stuck_steps + 1 if stuck else 0, escape))
    diag = _record(Diagnostics, (out[n:n + m], out[n + m:], e_norm, alphas, lam, latch.latched,
                                 stuck, damped, scale, limited, x_ref))
    return qdot, new_state, diag


def _no_alphas(inputs: gains.GainInputs, state: gains.LatchState,
               ) -> tuple[gains.Alphas, gains.LatchState]:
    return (0.0, 0.0, 0.0), state


def warm_up(model: Model, params: SolverParams) -> None:
    """Call, once, every compiled entry a step of `model` may make, on a scratch workspace:
    numba loads (or compiles) a kernel at its first call, and a step that first takes a path
    in a live loop (a stuck step, a damped one) would stall it there. The kernels' argument
    types are the same for every model and every SolverParams."""
    ws = make_workspace(model)
    state, q = initial_state(model), model.q0.copy()
    x = model.task(q)
    references = [Reference(x=x)]
    if model.kind is TaskKind.POINT:
        axes = np.zeros(model.m, dtype=bool)
        axes[0] = True
        references.append(Reference(x=x, force=np.zeros(model.m), force_axes=axes))
    for behaviour in (params.behaviour, _no_alphas):  # one compiled call, then two
        for ref in references:
            step(model, state, q, ref, np.zeros(model.m), replace(params, behaviour=behaviour),
                 ws)
    n, out = ws.n, np.zeros(ws.n + 2 * ws.m)
    _back_with(ws.tables, ws.work, q, out, 0.0, 0.0, 0.0, 0.0, ws.finger_q0, True,
               np.zeros(n))  # a stuck step, or one with eq. 19's q_Fd
    _limit(out[:n], q, ws.qlim, ws.qdot_max, params.dt, params.velocity_limits)  # damped
    _all_finite(out[:n])


def initial_state(model: Model) -> SolverState:
    return SolverState(force_integral=np.zeros(model.m))


def integrate(q: np.ndarray, qdot: np.ndarray, dt: float) -> np.ndarray:
    """q_{n+1} = q_n + T qdot_n: the ideal manipulator of the report's simulations."""
    return q + dt * qdot


__all__ = ["Diagnostics", "Reference", "SolverParams", "SolverState", "Workspace",
           "arm_blocking_split", "initial_state", "integrate", "make_workspace", "step",
           "warm_up"]
