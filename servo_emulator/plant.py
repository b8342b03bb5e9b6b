"""Joint-level plants of the emulated Unimation controllers: data + pure functions, no I/O.

One `JointPlantParams` describes n decoupled joints (the Puma's 6, the hand's 9, or all 15 of
`models.get("hand-arm")`, in its order); a `PlantState` holds the true and the measured state.
Per servo tick (1 kHz) the emulator calls

    tau = pd_torque(params, state, q_cmd, qd_cmd, ...)             # the joint processors' law
    step(params, state, tau, tau_ext, dt, substeps, out=state)     # physics until the next tick

Plant of joint j (decoupled, constant inertia):

    I qdd = sat(tau) + tau_ext - B qd - F_c(qd) - tau_g(q)

- sat: the amplifier clips the motor torque to +-tau_max, whatever the caller sends.
- tau_g: the Puma's gravity HOLDING torque (Corke's `gravload` convention: the torque the motor
  must supply to hold still; gravity itself exerts -tau_g on the joint), see "Gravity" below.
  The hand's gravity is neglected: finger link masses are in no source; ~30 g per finger at
  <= 60 mm gives <= 0.02 N m, a few per cent of the fingers' torque limits (an uncompensated
  finger would sag by a few 0.01 rad, which this model does not show). The hand is no payload
  of the Puma either unless `puma_params(payload_mass=...)` says so (default 0: no source).
- Coulomb friction with stiction (Karnopp-style, no chatter): a joint at rest (qd == 0.0
  exactly) stays exactly at rest while the net non-friction torque d = sat(tau) + tau_ext -
  tau_g (- a JointSpring's torque) lies in [Tc-, Tc+]; otherwise it slides, friction -Tc+ while
  qd > 0 and -Tc- while qd < 0 (Tc- <= 0, Corke's signed convention). A velocity that would
  change sign inside a sub-step is set to exactly 0: the joint stops, and the next sub-step
  decides whether it sticks or breaks away.
- Integration: semi-implicit (symplectic) Euler in `substeps` sub-steps of h = dt / substeps,
  qd+ = (qd + h (d - F_c) / I) / (1 + h (B + c) / I), then q+ = q + h qd+, with the viscous B
  and a JointSpring's damping c implicit. The motor torque is held over the tick (the joint
  processor's zero-order hold); gravity and the external torque are re-evaluated at every
  sub-step on the true state. A stiffness k on an inertia I is stable only for h sqrt(k / I)
  < 2: a stiff contact needs the sub-steps (1 kHz alone suffices only for k < 4e6 I).
- tau_ext: None, an (n,) array held for the tick, or a callable f(q, qd) -> (n,) evaluated at
  EVERY sub-step with read-only views of the true state (copy them to keep them). A
  `JointSpring` (per-joint linear spring-damper about an anchor) is evaluated inside the
  compiled kernel at every sub-step: the fast path for a stiff per-joint contact.
- Hard stops at qlim: the position is clamped and the velocity into the stop zeroed
  (inelastic); a velocity away from the stop is kept.
- Encoder: q_meas = round(q / res) * res, to the NEAREST count (|q_meas - q| <= res / 2),
  counted from q = 0 (absolute after the potentiometer calibration). At a stop q_meas may
  round to half a count beyond the limit.
- Measured velocity: backward difference of q_meas over the tick through a first-order
  low-pass at `velocity_filter_hz` (alpha = 1 - exp(-2 pi f dt)), updated once per `step`
  (the joint processor reads its encoder once per servo tick). Its half-tick lag makes the
  sampled loop overshoot a little LESS than the continuous prediction (measured: Puma 4.0-4.3 %
  for 4.6 %; fingers 2.8-3.1 % at wn dt = 0.126).
- Velocity limits `qd_max` are data for the controller's checks; the plant does not enforce
  them (no back-EMF model).
- Cost: pd_torque and step are compiled (numba), a few microseconds a tick for 15 joints
  (docs/measurements.md); a Python callable tau_ext adds its own cost at every sub-step.

Servo law, per joint at the servo tick (the joint processors'; e = q_cmd - q_meas):

    tau = clip(Kp e + Kd (qd_cmd - qd_meas) + Tc_hat sat(qd_cmd / v_ff) + g_hat + i, +-tau_max)

- PD at its core: gains from a target natural frequency wn and damping zeta on the joint's
  inertia: Kp = I wn^2, Kd = 2 zeta wn I - B (the joint's own viscous friction supplies the
  rest: the closed loop I s^2 + (Kd + B) s + Kp has exactly wn, zeta). The Puma's wn (8, 8,
  10, 12, 12, 12 Hz) is as stiff as the encoder, the 1 kHz tick and the torque limits allow
  with margin: wn dt <= 0.075; a count of velocity jitter through the 200 Hz filter moves the
  torque by less than 5 % of tau_max; a 0.01 rad error plus the worst gravity over the joint
  ranges (46.0 N m on joint 2, 8.8 N m on joint 3) stays within tau_max (0.95, 0.84, 0.51,
  0.45, 0.49, 0.52 of it); larger errors (a start far from the command) are clipped.
- g_hat = tau_g(q_meas): the Puma's gravity at the MEASURED position (the controller knows only
  the encoder) on the arm joints, if gravity_compensation.
- Coulomb friction feed-forward: the controller's own estimate Tc_hat, symmetric and
  deliberately low (FRICTION_FF_FRACTION = 0.8 of the mean of |Tc+| and |Tc-|: an
  identification that averages the two directions and stays under the friction, so that it
  never pushes a joint on by itself), in the direction the command asks the joint to go:
  sat(qd_cmd / v_ff + e / e_ff), in full from a commanded speed of v_ff = 0.01 rad/s or a
  position error of e_ff = 4 encoder counts, linear below (no switching at a velocity reversal
  or at the target). At rest it leaves the integrator only the estimate's shortfall to climb.
- The integrator i (N m) acts at rest and near the target, as industrial position loops' integral
  action does: it integrates Ki e (Ki = Kp / Ti, Ti = 4 / (zeta wn), well above the loop's
  stability bound 1 / (2 zeta wn)) only while the command is at rest (|qd_cmd| below 0.01
  rad/s, where the friction feed-forward is not yet in full: a force loop's slow creep counts
  as rest) and |e| is within twice the PD's Coulomb dead band max|Tc| / Kp, so that a
  move's transient never winds it up and a step overshoots as the PD does; it is clamped to
  1.5 max|Tc| (what a friction dead band needs, with margin: in contact, where a finger's
  command lies inside the surface on purpose, it adds at most that to the force the supervisor's
  force loop regulates), frozen while the output saturates in the direction of e (anti-windup), held
  while the command moves, and cleared while its controller is not READY or RUNNING (INIT,
  SAFE_HOLD after a watchdog trip or an estop: a reset starts from zero, bumpless).

Without the integrator a static error e sticks when |Kp e + friction feed-forward| < Tc: the
PD alone leaves a dead band of Tc / Kp (Puma joint 1: 2.7 mrad = 107 counts for +, 2.9 mrad for
-; fingers 1.6-5 mrad); the integrator closes it to a few counts (docs/measurements.md).

Tags: [src] a cited source (Armstrong, Khatib & Burdick 1986 via Corke's Robotics Toolbox and
Corke & Armstrong-Helouvry 1994; joint and velocity limits via the kinematics models),
[derived] computed from [src], [choice] this project's documented choice.

Puma 560, joint-side values (motor values times |G|, or G^2 for B). I: joint-space inertia
diagonal at qn, armature included, held constant. res: encoder resolution 2 pi / (4000 |G|),
a 1000-line quadrature encoder on each motor.

| quantity | unit | j1 | j2 | j3 | j4 | j5 | j6 | tag |
|---|---|---|---|---|---|---|---|---|
| I | kg m^2 | 3.66 | 4.41 | 0.938 | 0.193 | 0.171 | 0.194 | [derived] |
| gear ratio G | - | -62.61 | 107.82 | -53.71 | 76.04 | 71.92 | 76.69 | [src] |
| B = B_m G^2 | N m s/rad | 5.80 | 9.50 | 3.98 | 0.412 | 0.427 | 0.216 | [derived] |
| Tc+ = Tc+_m abs(G) | N m | 24.73 | 13.59 | 7.09 | 0.852 | 0.666 | 0.304 | [derived] |
| Tc- = Tc-_m abs(G) | N m | -27.24 | -7.66 | -5.64 | -1.285 | -1.043 | -0.805 | [derived] |
| tau_max | N m | 97.6 | 186.4 | 89.4 | 24.2 | 20.1 | 21.3 | [src] |
| qlim | deg | +-160 | -45..225 | -225..45 | -110..170 | +-100 | +-266 | [src] |
| qd_max | rad/s | 1.92 | 1.51 | 2.40 | 5.34 | 5.09 | 5.74 | [src] |
| res | urad/count | 25.09 | 14.57 | 29.25 | 20.66 | 21.84 | 20.48 | [choice] |
| wn / (2 pi) | Hz | 8 | 8 | 10 | 12 | 12 | 12 | [choice] |
| zeta | - | 0.7 | 0.7 | 0.7 | 0.7 | 0.7 | 0.7 | [choice] |
| Kp = I wn^2 | N m/rad | 9247 | 11142 | 3703 | 1097 | 972 | 1103 | [derived] |
| Kd = 2 zeta wn I - B | N m s/rad | 251.8 | 300.8 | 78.5 | 20.0 | 17.6 | 20.3 | [derived] |
| Ki = Kp zeta wn / 4 | N m/(rad s) | 81345 | 98014 | 40717 | 14477 | 12827 | 14552 | [derived] |
| Tc_hat (friction feed-forward) | N m | 20.79 | 8.50 | 5.09 | 0.855 | 0.684 | 0.444 | [derived] |
| velocity filter | Hz | 200 | 200 | 200 | 200 | 200 | 200 | [choice] |

Tc+ applies when the JOINT velocity is positive, whatever the sign of G (as Corke's toolbox
applies Link.Tc[0]). The inertia is the joint-space diagonal at qn held constant: the joints
are decoupled and configuration-independent, a documented simplification (the true diagonal
varies with q and the off-diagonal terms couple the joints).

Salisbury hand, each of the three identical fingers, all [choice] (the encoder: 512 lines x4
on each motor, 25:1 from motor to joint):

| quantity | unit | abd | flex1 | flex2 |
|---|---|---|---|---|
| inertia I (links + tendon-drive armature) | kg m^2 | 8e-5 | 6e-5 | 2.5e-5 |
| viscous B (tendon sheaths) | N m s/rad | 2e-4 | 2e-4 | 2e-4 |
| Coulomb Tc+ / Tc- (tendon friction) | N m | +2e-3 / -2e-3 | +2e-3 / -2e-3 | +2e-3 / -2e-3 |
| torque limit tau_max | N m | 0.6 | 0.8 | 0.5 |
| joint limits (kinematics model) | rad | -0.8..0.8 | -0.6..1.8 | 0.15..2.2 |
| velocity limit (kinematics model) | rad/s | 6 | 6 | 6 |
| encoder res = 2 pi / (4 x 512 x 25) | urad/count | 122.7 | 122.7 | 122.7 |
| wn / (2 pi) | Hz | 20 | 20 | 20 |
| zeta | - | 0.7 | 0.7 | 0.7 |
| Kp = I wn^2 | N m/rad | 1.263 | 0.947 | 0.395 |
| Kd = 2 zeta wn I - B | N m s/rad | 0.01387 | 0.01036 | 0.00420 |
| Ki = Kp zeta wn / 4 | N m/(rad s) | 27.8 | 20.8 | 8.68 |
| Tc_hat (friction feed-forward) | N m | 1.6e-3 | 1.6e-3 | 1.6e-3 |
| velocity filter | Hz | 300 | 300 | 300 |

The fingers' 20 Hz is well above the Puma's 3-6 Hz and still a fair continuous-time design at
1 kHz (wn dt = 0.126). The inertias include the reflected motor rotors of the tendon drive
(e.g. 2e-6 kg m^2 rotors at 25:1 give 5e-5 kg m^2 before the links' and cables' share).

Gravity (`puma_gravity`). Data [src]: Corke, Robotics Toolbox for Python,
models/DH/Puma560.py (Armstrong, Khatib & Burdick 1986): link masses m and centre-of-mass
positions r in each link's own DH frame (frame j, after joint j's transform), gravity
9.81 m/s^2 along -z of the base:

| link | m (kg) | r (m) in frame j |
|---|---|---|
| 1 | 0 | (0, 0, 0) |
| 2 | 17.4 | (-0.3638, 0.006, 0.2275) |
| 3 | 4.8 | (-0.0203, -0.0141, 0.070) |
| 4 | 0.82 | (0, 0.019, 0) |
| 5 | 0.34 | (0, 0, 0) |
| 6 | 0.09 | (0, 0, 0.032) |

Frames: the `puma560` model's DH table (d1 = 0.6718 m includes the pedestal; a vertical
offset does not change gravity) through `kinematics.tree.forward` (after editing a kernel in
another module, `make clean-cache`: numba's cache does not see it). With M_i the mass of
links i..6 and C_i = sum m_k p_k their first moment (base frame), gravity exerts
z_{i-1} . ((C_i - M_i o_{i-1}) x g), g = (0, 0, -9.81), on joint i; tau_g is its negative.
At qz: (0, 37.48, 0.249, 0, 0, 0) N m, from those masses and centres of mass [derived];
joint 1's axis is vertical, so tau_g[0] = 0 at any q. A payload rigidly fixed to link 6 (the
hand) is folded into link 6 by `with_payload` (exact for gravity).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
from numba import njit

from handarm.kinematics import models, tree

# --- Puma gravity -------------------------------------------------------------------------------
GRAVITY = 9.81  # m/s^2, Corke's default
PUMA_MASS = np.array([0.0, 17.4, 4.8, 0.82, 0.34, 0.09])
PUMA_COM = np.array([[0.0, 0.0, 0.0],
                     [-0.3638, 0.006, 0.2275],
                     [-0.0203, -0.0141, 0.070],
                     [0.0, 0.019, 0.0],
                     [0.0, 0.0, 0.0],
                     [0.0, 0.0, 0.032]])
for _a in (PUMA_MASS, PUMA_COM):
    _a.setflags(write=False)


def with_payload(mass: np.ndarray, com: np.ndarray, payload_mass: float,
                 payload_com: np.ndarray | tuple[float, float, float] = (0.0, 0.0, 0.0),
                 ) -> tuple[np.ndarray, np.ndarray]:
    """Link masses and centres of mass with a payload rigidly fixed to the last link."""
    mass = np.array(mass, dtype=float)
    com = np.array(com, dtype=float)
    if payload_mass < 0:
        raise ValueError(f"payload mass must be >= 0, got {payload_mass}")
    total = mass[-1] + payload_mass
    if total > 0:
        com[-1] = (mass[-1] * com[-1] + payload_mass * np.asarray(payload_com, float)) / total
    mass[-1] = total
    return mass, com


@njit(cache=True)
def gravity_kernel(dh: np.ndarray, parent: np.ndarray, pre: np.ndarray, mass: np.ndarray,
                   com: np.ndarray, g: float, q: np.ndarray, axes: np.ndarray,
                   frames: np.ndarray, out: np.ndarray) -> None:
    """Holding torque tau_g (len(mass)) of a serial chain at q into out (axes, frames: work)."""
    no_tools = np.empty((0, 4, 4))
    tree.forward(dh, parent, pre, np.empty(0, dtype=np.int64), no_tools, q, axes, frames,
                 no_tools)
    frames_gravity(mass, com, g, axes, frames, out)


@njit(cache=True)
def frames_gravity(mass: np.ndarray, com: np.ndarray, g: float, axes: np.ndarray,
                   frames: np.ndarray, out: np.ndarray) -> None:
    """Holding torque tau_g (len(mass)) of a serial chain from its joint frames
    (`tree.forward`'s axes and frames; link i's are entry i)."""
    n = mass.shape[0]
    m_acc = 0.0
    cx = 0.0
    cy = 0.0
    for i in range(n - 1, -1, -1):
        F = frames[i]
        r0, r1, r2 = com[i, 0], com[i, 1], com[i, 2]
        m = mass[i]
        cx += m * (F[0, 0] * r0 + F[0, 1] * r1 + F[0, 2] * r2 + F[0, 3])
        cy += m * (F[1, 0] * r0 + F[1, 1] * r1 + F[1, 2] * r2 + F[1, 3])
        m_acc += m
        A = axes[i]
        dx = cx - m_acc * A[0, 3]
        dy = cy - m_acc * A[1, 3]
        # exerted = z . (d x (0, 0, -g)) = z . (-g dy, g dx, 0); tau_g = -exerted
        out[i] = g * (A[0, 2] * dy - A[1, 2] * dx)


def puma_gravity(q6: np.ndarray, mass: np.ndarray = PUMA_MASS, com: np.ndarray = PUMA_COM,
                 out: np.ndarray | None = None) -> np.ndarray:
    """Gravity holding torque (6,) N m of the Puma 560 at joint angles q6 (rad)."""
    q = np.ascontiguousarray(q6, dtype=float)
    if q.shape != (6,):
        raise ValueError(f"q6 must have shape (6,), got {q.shape}")
    m = models.get("puma560")
    if out is None:
        out = np.empty(6)
    gravity_kernel(m.dh, m.parent, m.pre, np.ascontiguousarray(mass, dtype=float),
                   np.ascontiguousarray(com, dtype=float), GRAVITY, q, np.empty((6, 4, 4)),
                   np.empty((6, 4, 4)), out)
    return out


TICK_S = 1e-3
DEFAULT_SUBSTEPS = 10
TWO_PI = 2.0 * math.pi

# --- Puma 560 [src] Armstrong 1986 via Corke, Corke 1996 -------------------------------------
PUMA_INERTIA = (3.66, 4.41, 0.938, 0.193, 0.171, 0.194)  # kg m^2, diagonal at qn [derived]
PUMA_GEAR = (-62.61, 107.82, -53.71, 76.04, 71.92, 76.69)
PUMA_B_MOTOR = (1.48e-3, 0.817e-3, 1.38e-3, 71.2e-6, 82.6e-6, 36.7e-6)  # N m s/rad at the motor
PUMA_TC_MOTOR = ((0.395, -0.435), (0.126, -0.071), (0.132, -0.105), (11.2e-3, -16.9e-3),
                 (9.26e-3, -14.5e-3), (3.96e-3, -10.5e-3))  # N m at the motor, (+, -)
PUMA_TAU_MAX = (97.6, 186.4, 89.4, 24.2, 20.1, 21.3)  # N m
# [choice]
PUMA_ENCODER_COUNTS = 4000  # 1000-line quadrature encoder on each motor
PUMA_WN_HZ = (8.0, 8.0, 10.0, 12.0, 12.0, 12.0)
PUMA_ZETA = 0.7
PUMA_VELOCITY_FILTER_HZ = 200.0

# --- Salisbury finger (abd, flex1, flex2), all [choice] ---------------------------------------
FINGER_INERTIA = (8e-5, 6e-5, 2.5e-5)  # kg m^2
FINGER_B = (2e-4, 2e-4, 2e-4)  # N m s/rad
FINGER_TC = ((2e-3, -2e-3), (2e-3, -2e-3), (2e-3, -2e-3))  # N m
FINGER_TAU_MAX = (0.6, 0.8, 0.5)  # N m
FINGER_ENCODER_COUNTS = 4 * 512 * 25  # 512-line quadrature on the motor, 25:1 to the joint
FINGER_WN_HZ = 20.0
FINGER_ZETA = 0.7
FINGER_VELOCITY_FILTER_HZ = 300.0

# --- the servo law beside the PD, every joint, all [choice] (module docstring, "Servo law") ----
INTEGRAL_TIME_FACTOR = 4.0  # Ti = factor / (zeta wn)
FRICTION_FF_FRACTION = 0.8  # the controller's Coulomb estimate: this share of the mean |Tc|
FRICTION_FF_RAD_S = 0.01  # the feed-forward's full value from this commanded speed on
FRICTION_FF_COUNTS = 4.0  # ... or from this position error (encoder counts) on
INTEGRAL_BAND_FACTOR = 2.0  # integrate while |e| < factor x the PD's dead band
INTEGRAL_LIMIT_FACTOR = 1.5  # |integral| <= factor x max|Tc|: it closes a friction dead band
REST_RAD_S = FRICTION_FF_RAD_S  # a command slower than this is at rest (for the integrator)

# Rows of JointPlantParams.table (what the compiled kernels read).
_I, _B, _TCP, _TCN, _TMAX, _QMIN, _QMAX, _RES, _WV, _KP, _KD, _KI, _TCF, _BAND, _IMAX, \
    _VREST = range(16)
# Rows of PlantState.x.
Q, QD, Q_MEAS, QD_MEAS, TAU = range(5)


def _ro(a: np.ndarray | tuple | list, dtype: type = float) -> np.ndarray:
    a = np.array(a, dtype=dtype)
    a.setflags(write=False)
    return a


@dataclass(frozen=True, eq=False)
class JointPlantParams:
    """Per-joint plant and PD data (arrays of length n, SI units, joint side).

    `arm` lists the indices of the six Puma joints (in order, for gravity) or is empty;
    `link_mass`, `link_com` are the Puma's gravity data (module docstring). kp, kd, the servo
    law's ki, friction_ff, band, integral_max, rest_speed (module docstring, "Servo law") and
    the packed `table` are derived from wn, zeta, inertia, friction, resolution and tau_max.
    """

    names: tuple[str, ...]
    inertia: np.ndarray  # kg m^2, link + armature
    viscous: np.ndarray  # N m s/rad
    coulomb_pos: np.ndarray  # N m, >= 0: friction magnitude while qd > 0
    coulomb_neg: np.ndarray  # N m, <= 0: friction torque while qd < 0 (Corke's Tc-)
    tau_max: np.ndarray  # N m
    qlim: np.ndarray  # (2, n) rad
    qd_max: np.ndarray  # rad/s (for the controller; not enforced by the plant)
    resolution: np.ndarray  # rad per encoder count
    wn: np.ndarray  # rad/s, closed-loop natural frequency target
    zeta: np.ndarray  # closed-loop damping ratio target
    velocity_filter_hz: np.ndarray  # Hz, measured-velocity low-pass
    arm: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))
    link_mass: np.ndarray = field(default_factory=lambda: PUMA_MASS)
    link_com: np.ndarray = field(default_factory=lambda: PUMA_COM)
    friction_ff_fraction: float = FRICTION_FF_FRACTION  # 0: the PD without friction feed-forward
    kp: np.ndarray = field(init=False)  # N m/rad
    kd: np.ndarray = field(init=False)  # N m s/rad
    ki: np.ndarray = field(init=False)  # N m/(rad s)
    friction_ff: np.ndarray = field(init=False)  # N m, the controller's Coulomb estimate
    band: np.ndarray = field(init=False)  # rad, |e| below which the integral acts
    integral_max: np.ndarray = field(init=False)  # N m
    rest_speed: np.ndarray = field(init=False)  # rad/s
    table: np.ndarray = field(init=False, repr=False)

    def __post_init__(self) -> None:
        n = len(self.names)
        for name in ("inertia", "viscous", "coulomb_pos", "coulomb_neg", "tau_max", "qd_max",
                     "resolution", "wn", "zeta", "velocity_filter_hz"):
            a = _ro(getattr(self, name))
            if a.shape != (n,):
                raise ValueError(f"plant params: {name} has shape {a.shape}, expected ({n},)")
            object.__setattr__(self, name, a)
        qlim = _ro(self.qlim)
        if qlim.shape != (2, n) or not np.all(qlim[0] < qlim[1]):
            raise ValueError("plant params: qlim must be (2, n) with low < high")
        object.__setattr__(self, "qlim", qlim)
        arm = _ro(self.arm, np.int64)
        if (arm.shape not in ((0,), (6,)) or np.any((arm < 0) | (arm >= n))
                or np.any(np.diff(arm) <= 0)):
            raise ValueError("plant params: arm must list the 6 Puma joints in increasing "
                             "order, or be empty")
        object.__setattr__(self, "arm", arm)
        object.__setattr__(self, "link_mass", _ro(self.link_mass))
        object.__setattr__(self, "link_com", _ro(self.link_com))
        if self.link_mass.shape != (6,) or self.link_com.shape != (6, 3):
            raise ValueError("plant params: link_mass (6,), link_com (6, 3)")
        checks = {
            "inertia > 0": self.inertia > 0, "viscous >= 0": self.viscous >= 0,
            "coulomb_pos >= 0": self.coulomb_pos >= 0, "coulomb_neg <= 0": self.coulomb_neg <= 0,
            "tau_max > 0": self.tau_max > 0, "resolution > 0": self.resolution > 0,
            "wn > 0": self.wn > 0, "zeta > 0": self.zeta > 0,
            "velocity_filter_hz > 0": self.velocity_filter_hz > 0,
        }
        for what, ok in checks.items():
            if not np.all(ok):
                raise ValueError(f"plant params: need {what}")
        kp = self.inertia * self.wn ** 2
        kd = 2.0 * self.zeta * self.wn * self.inertia - self.viscous
        if np.any(kd < 0):
            bad = [self.names[j] for j in np.flatnonzero(kd < 0)]
            raise ValueError(f"plant params: zeta too small for the viscous friction of {bad}")
        ki = kp * self.zeta * self.wn / INTEGRAL_TIME_FACTOR
        if not 0.0 <= self.friction_ff_fraction <= 1.0:
            raise ValueError("plant params: friction_ff_fraction must be within 0-1, got "
                             f"{self.friction_ff_fraction}")
        friction_ff = self.friction_ff_fraction * 0.5 * (self.coulomb_pos - self.coulomb_neg)
        band = INTEGRAL_BAND_FACTOR * np.maximum(self.coulomb_pos, -self.coulomb_neg) / kp
        integral_max = INTEGRAL_LIMIT_FACTOR * np.maximum(self.coulomb_pos, -self.coulomb_neg)
        rest_speed = np.full(n, REST_RAD_S)
        for name, value in (("kp", kp), ("kd", kd), ("ki", ki), ("friction_ff", friction_ff),
                            ("band", band), ("integral_max", integral_max),
                            ("rest_speed", rest_speed)):
            object.__setattr__(self, name, _ro(value))
        table = np.stack([self.inertia, self.viscous, self.coulomb_pos, self.coulomb_neg,
                          self.tau_max, qlim[0], qlim[1], self.resolution,
                          TWO_PI * self.velocity_filter_hz, kp, kd, ki, friction_ff, band,
                          integral_max, rest_speed])
        object.__setattr__(self, "table", _ro(np.ascontiguousarray(table)))

    @property
    def n(self) -> int:
        return len(self.names)


@dataclass(frozen=True, eq=False)
class JointSpring:
    """Per-joint linear spring-damper tau = -k (q - anchor) - c qd, evaluated every sub-step."""

    stiffness: np.ndarray  # N m/rad
    damping: np.ndarray  # N m s/rad
    anchor: np.ndarray  # rad
    table: np.ndarray = field(init=False, repr=False)

    def __post_init__(self) -> None:
        table = np.ascontiguousarray(np.stack([np.asarray(self.stiffness, float),
                                               np.asarray(self.damping, float),
                                               np.asarray(self.anchor, float)]))
        if table.ndim != 2 or np.any(table[:2] < 0):
            raise ValueError("spring: stiffness and damping must be (n,) arrays >= 0")
        table.setflags(write=False)
        object.__setattr__(self, "table", table)


@dataclass(eq=False)
class PlantState:
    """True and measured joint state; rows of `x`: q, qd, q_meas, qd_meas, tau (applied)."""

    x: np.ndarray  # (5, n)

    @property
    def q(self) -> np.ndarray:
        return self.x[Q]

    @property
    def qd(self) -> np.ndarray:
        return self.x[QD]

    @property
    def q_meas(self) -> np.ndarray:
        return self.x[Q_MEAS]

    @property
    def qd_meas(self) -> np.ndarray:
        return self.x[QD_MEAS]

    @property
    def tau(self) -> np.ndarray:
        """The motor torque applied during the last step (after the amplifier's clip)."""
        return self.x[TAU]

    def copy(self) -> PlantState:
        return PlantState(self.x.copy())


# --- parameter sets ----------------------------------------------------------------------------

def puma_params(wn_hz: tuple[float, ...] | float = PUMA_WN_HZ, zeta: float = PUMA_ZETA,
                payload_mass: float = 0.0,
                payload_com: tuple[float, float, float] = (0.0, 0.0, 0.0)) -> JointPlantParams:
    """The Puma 560's six joints (module docstring table); payload fixed to link 6."""
    m = models.get("puma560")
    gear = np.abs(np.array(PUMA_GEAR))
    tc = np.array(PUMA_TC_MOTOR)
    mass, com = with_payload(PUMA_MASS, PUMA_COM, payload_mass, payload_com)
    return JointPlantParams(
        names=m.joint_names, inertia=PUMA_INERTIA, viscous=np.array(PUMA_B_MOTOR) * gear ** 2,
        coulomb_pos=tc[:, 0] * gear, coulomb_neg=tc[:, 1] * gear, tau_max=PUMA_TAU_MAX,
        qlim=m.qlim, qd_max=m.qdot_max, resolution=TWO_PI / (PUMA_ENCODER_COUNTS * gear),
        wn=TWO_PI * np.broadcast_to(np.asarray(wn_hz, float), (6,)), zeta=np.full(6, zeta),
        velocity_filter_hz=np.full(6, PUMA_VELOCITY_FILTER_HZ), arm=np.arange(6),
        link_mass=mass, link_com=com)


def hand_params(wn_hz: float = FINGER_WN_HZ, zeta: float = FINGER_ZETA) -> JointPlantParams:
    """The Salisbury hand's nine joints (three identical fingers), `salisbury-hand` order."""
    m = models.get("salisbury-hand")
    n = m.n
    tc = np.tile(np.array(FINGER_TC), (3, 1))
    return JointPlantParams(
        names=m.joint_names, inertia=np.tile(FINGER_INERTIA, 3), viscous=np.tile(FINGER_B, 3),
        coulomb_pos=tc[:, 0], coulomb_neg=tc[:, 1], tau_max=np.tile(FINGER_TAU_MAX, 3),
        qlim=m.qlim, qd_max=m.qdot_max, resolution=np.full(n, TWO_PI / FINGER_ENCODER_COUNTS),
        wn=np.full(n, TWO_PI * wn_hz), zeta=np.full(n, zeta),
        velocity_filter_hz=np.full(n, FINGER_VELOCITY_FILTER_HZ))


def concat(first: JointPlantParams, *others: JointPlantParams) -> JointPlantParams:
    """Joints of several parameter sets in order (at most one may hold the Puma's joints)."""
    parts = (first, *others)
    arms = [p.arm + sum(q.n for q in parts[:k]) for k, p in enumerate(parts) if p.arm.size]
    if len(arms) > 1:
        raise ValueError("concat: only one part may hold the Puma joints")
    owner = next((p for p in parts if p.arm.size), first)
    if len({p.friction_ff_fraction for p in parts}) > 1:
        raise ValueError("concat: the parts' friction_ff_fraction differ")

    def cat(name: str) -> np.ndarray:
        return np.concatenate([getattr(p, name) for p in parts], axis=-1)

    return JointPlantParams(
        names=sum((p.names for p in parts), ()), inertia=cat("inertia"), viscous=cat("viscous"),
        coulomb_pos=cat("coulomb_pos"), coulomb_neg=cat("coulomb_neg"), tau_max=cat("tau_max"),
        qlim=cat("qlim"), qd_max=cat("qd_max"), resolution=cat("resolution"), wn=cat("wn"),
        zeta=cat("zeta"), velocity_filter_hz=cat("velocity_filter_hz"),
        arm=arms[0] if arms else np.zeros(0, dtype=np.int64),
        link_mass=owner.link_mass, link_com=owner.link_com,
        friction_ff_fraction=first.friction_ff_fraction)


def hand_arm_params(payload_mass: float = 0.0) -> JointPlantParams:
    """All 15 joints in `models.get("hand-arm")` order: puma1..6, f1_abd .. f3_flex2."""
    params = concat(puma_params(payload_mass=payload_mass), hand_params())
    if params.names != models.get("hand-arm").joint_names:
        raise AssertionError("hand-arm joint order changed")
    return params


def make_state(params: JointPlantParams, q0: np.ndarray, qd0: np.ndarray | None = None,
               ) -> PlantState:
    """A state at q0 (clamped into qlim), velocity qd0 (default 0), encoder read at q0."""
    n = params.n
    x = np.zeros((5, n))
    x[Q] = np.clip(np.asarray(q0, float), params.qlim[0], params.qlim[1])
    if qd0 is not None:
        x[QD] = qd0
        x[QD_MEAS] = qd0
    res = params.resolution
    x[Q_MEAS] = np.floor(x[Q] / res + 0.5) * res
    return PlantState(x)


# --- the controller's PD law -------------------------------------------------------------------

@njit(cache=True)
def _arm_gravity(arm: np.ndarray, q: np.ndarray, dh: np.ndarray, parent: np.ndarray,
                 pre: np.ndarray, mass: np.ndarray, com: np.ndarray, q6: np.ndarray,
                 axes: np.ndarray, frames: np.ndarray, g6: np.ndarray) -> None:
    for k in range(6):
        q6[k] = q[arm[k]]
    gravity_kernel(dh, parent, pre, mass, com, GRAVITY, q6, axes, frames, g6)


@njit(cache=True)
def pd_kernel(table: np.ndarray, arm: np.ndarray, dh: np.ndarray, parent: np.ndarray,
              pre: np.ndarray, mass: np.ndarray, com: np.ndarray, x: np.ndarray,
              q_cmd: np.ndarray, qd_cmd: np.ndarray, gcomp: bool, integral: np.ndarray,
              enable: np.ndarray, dt: float, out: np.ndarray) -> None:
    """The servo law of every joint (module docstring, "Servo law") into out; `integral` (N m)
    is the joint processors' integrator, updated in place: zero where `enable` is 0."""
    n = table.shape[1]
    for j in range(n):
        v_ff = (qd_cmd[j] / FRICTION_FF_RAD_S
                + (q_cmd[j] - x[Q_MEAS, j]) / (FRICTION_FF_COUNTS * table[_RES, j]))
        v_ff = min(max(v_ff, -1.0), 1.0)
        out[j] = (table[_KP, j] * (q_cmd[j] - x[Q_MEAS, j])
                  + table[_KD, j] * (qd_cmd[j] - x[QD_MEAS, j]) + table[_TCF, j] * v_ff)
    if gcomp and arm.shape[0] == 6:
        g6 = np.empty(6)
        _arm_gravity(arm, x[Q_MEAS], dh, parent, pre, mass, com, np.empty(6),
                     np.empty((6, 4, 4)), np.empty((6, 4, 4)), g6)
        for k in range(6):
            out[arm[k]] += g6[k]
    for j in range(n):
        t = table[_TMAX, j]
        if enable[j] == 0.0:
            integral[j] = 0.0
        else:
            e = q_cmd[j] - x[Q_MEAS, j]
            if abs(qd_cmd[j]) <= table[_VREST, j] and abs(e) < table[_BAND, j]:
                limit = table[_IMAX, j]
                trial = min(max(integral[j] + table[_KI, j] * e * dt, -limit), limit)
                total = out[j] + trial
                if not (abs(total) > t and e * total > 0.0):  # anti-windup at tau_max
                    integral[j] = trial
        out[j] = min(max(out[j] + integral[j], -t), t)


def pd_torque(params: JointPlantParams, state: PlantState, q_cmd: np.ndarray,
              qd_cmd: np.ndarray, gravity_compensation: bool = True,
              out: np.ndarray | None = None, integral: np.ndarray | None = None,
              enable: np.ndarray | None = None, dt: float = TICK_S) -> np.ndarray:
    """The servo law: clip(Kp e + Kd (qd_cmd - qd_meas) + friction feed-forward + g_hat +
    integral, +-tau_max), e = q_cmd - q_meas.

    g_hat = tau_g(q_meas), the Puma's gravity holding torque at the MEASURED position (the
    controller only knows the encoder), on the arm joints; 0 if gravity_compensation is off.
    `integral` (n,) is the integrator's state, updated in place over a tick of dt, acting where
    `enable` (n,) is not 0 (and cleared where it is); None for both: the PD and the
    feed-forwards alone.
    """
    if (integral is None) != (enable is None):
        raise ValueError("pd_torque: give both integral and enable, or neither")
    n = params.n
    if out is None:
        out = np.empty(n)
    if integral is None:
        integral, enable = np.zeros(n), np.zeros(n)
    dh, parent, pre = PUMA_CHAIN
    pd_kernel(params.table, params.arm, dh, parent, pre, params.link_mass, params.link_com,
              state.x, np.ascontiguousarray(q_cmd, dtype=float),
              np.ascontiguousarray(qd_cmd, dtype=float), bool(gravity_compensation), integral,
              enable, float(dt), out)
    return out


def gravity_torque(params: JointPlantParams, q: np.ndarray) -> np.ndarray:
    """The plant's gravity holding torque (n,) at q: the Puma's on the arm joints, else 0."""
    out = np.zeros(params.n)
    if params.arm.size:
        dh, parent, pre = PUMA_CHAIN
        g6 = np.empty(6)
        _arm_gravity(params.arm, np.ascontiguousarray(q, dtype=float), dh, parent, pre,
                     params.link_mass, params.link_com, np.empty(6), np.empty((6, 4, 4)),
                     np.empty((6, 4, 4)), g6)
        out[params.arm] = g6
    return out


# --- the plant ---------------------------------------------------------------------------------

@njit(cache=True)
def apply_command_kernel(table: np.ndarray, x: np.ndarray, tau_cmd: np.ndarray) -> bool:
    """The amplifier: clip to +-tau_max into x[TAU]; False (nothing written) if not finite."""
    n = table.shape[1]
    for j in range(n):
        if not math.isfinite(tau_cmd[j]):
            return False
    for j in range(n):
        t = table[_TMAX, j]
        x[TAU, j] = min(max(tau_cmd[j], -t), t)
    return True


@njit(cache=True)
def substep_kernel(table: np.ndarray, arm: np.ndarray, dh: np.ndarray, parent: np.ndarray,
                   pre: np.ndarray, mass: np.ndarray, com: np.ndarray, spring: np.ndarray,
                   x: np.ndarray, tau_ext: np.ndarray, h: float, q6: np.ndarray,
                   axes: np.ndarray, frames: np.ndarray, g6: np.ndarray) -> None:
    """One semi-implicit Euler sub-step of length h on x[Q], x[QD], in place."""
    if arm.shape[0] == 6:
        _arm_gravity(arm, x[Q], dh, parent, pre, mass, com, q6, axes, frames, g6)
    joint_substep(table, arm, spring, x, tau_ext, g6, h)


@njit(cache=True)
def joint_substep(table: np.ndarray, arm: np.ndarray, spring: np.ndarray, x: np.ndarray,
                  tau_ext: np.ndarray, g6: np.ndarray, h: float) -> None:
    """substep_kernel with the arm's gravity holding torque g6 at x[Q] given."""
    n = table.shape[1]
    has_arm = arm.shape[0] == 6
    k_arm = 0
    for j in range(n):
        q = x[Q, j]
        qd = x[QD, j]
        drive = x[TAU, j] + tau_ext[j]
        if has_arm and k_arm < 6 and arm[k_arm] == j:
            drive -= g6[k_arm]
            k_arm += 1
        c = 0.0
        k = spring[0, j]
        if k != 0.0 or spring[1, j] != 0.0:
            c = spring[1, j]
            drive -= k * (q - spring[2, j])
        tcp = table[_TCP, j]
        tcn = table[_TCN, j]
        if qd == 0.0:
            if tcn <= drive <= tcp:
                continue  # stiction: stays exactly at rest
            friction = tcp if drive > 0.0 else tcn
        else:
            friction = tcp if qd > 0.0 else tcn
        inertia = table[_I, j]
        qd_new = (qd + h * (drive - friction) / inertia) / (
            1.0 + h * (table[_B, j] + c) / inertia)
        if qd_new * qd < 0.0:
            qd_new = 0.0  # velocity reversal inside the sub-step: stop here
        q += h * qd_new
        if q >= table[_QMAX, j]:
            q = table[_QMAX, j]
            qd_new = min(qd_new, 0.0)
        elif q <= table[_QMIN, j]:
            q = table[_QMIN, j]
            qd_new = max(qd_new, 0.0)
        x[Q, j] = q
        x[QD, j] = qd_new


@njit(cache=True)
def measure_kernel(table: np.ndarray, x: np.ndarray, dt: float) -> None:
    """Encoder read (nearest count) and filtered backward-difference velocity."""
    for j in range(table.shape[1]):
        res = table[_RES, j]
        q_meas = math.floor(x[Q, j] / res + 0.5) * res
        raw = (q_meas - x[Q_MEAS, j]) / dt
        alpha = 1.0 - math.exp(-table[_WV, j] * dt)
        x[QD_MEAS, j] += alpha * (raw - x[QD_MEAS, j])
        x[Q_MEAS, j] = q_meas


@njit(cache=True)
def _tick(table: np.ndarray, arm: np.ndarray, dh: np.ndarray, parent: np.ndarray,
          pre: np.ndarray, mass: np.ndarray, com: np.ndarray, spring: np.ndarray,
          x: np.ndarray, tau_cmd: np.ndarray, tau_ext: np.ndarray, dt: float,
          substeps: int) -> bool:
    if not apply_command_kernel(table, x, tau_cmd):
        return False
    q6 = np.empty(6)
    g6 = np.empty(6)
    axes = np.empty((6, 4, 4))
    frames = np.empty((6, 4, 4))
    h = dt / substeps
    for _ in range(substeps):
        substep_kernel(table, arm, dh, parent, pre, mass, com, spring, x, tau_ext, h, q6,
                       axes, frames, g6)
    measure_kernel(table, x, dt)
    return True


TauExt = np.ndarray | Callable[[np.ndarray, np.ndarray], np.ndarray] | None


def step(params: JointPlantParams, state: PlantState, tau_cmd: np.ndarray,
         tau_ext: TauExt = None, dt: float = TICK_S, substeps: int = DEFAULT_SUBSTEPS,
         spring: JointSpring | None = None, out: PlantState | None = None) -> PlantState:
    """Advance the plant by dt under the motor torque tau_cmd (held for the tick).

    tau_ext: None, an (n,) array held for the tick, or f(q, qd) -> (n,) called at every
    sub-step with read-only views of the true state. spring: a JointSpring evaluated at every
    sub-step inside the compiled kernel. Returns `out` (a new state if None; pass
    out=state to update in place). The input state is not modified unless it is `out`.
    A non-finite tau_cmd raises ValueError (with `out` still a copy of the input state); tau_ext
    is the caller's physics and is not checked.
    """
    n = params.n
    if substeps < 1:
        raise ValueError(f"substeps must be >= 1, got {substeps}")
    if not dt > 0:
        raise ValueError(f"dt must be > 0, got {dt}")
    if out is None:
        out = state.copy()
    elif out is not state:
        np.copyto(out.x, state.x)
    x = out.x
    tau_cmd = np.ascontiguousarray(tau_cmd, dtype=float)
    if tau_cmd.shape != (n,):
        raise ValueError(f"tau_cmd has shape {tau_cmd.shape}, expected ({n},)")
    spring_table = no_spring(n) if spring is None else spring.table
    if spring_table.shape != (3, n):
        raise ValueError(f"spring must hold ({n},) arrays")
    dh, parent, pre = PUMA_CHAIN
    if tau_ext is None or not callable(tau_ext):
        ext = _zeros(n) if tau_ext is None else np.ascontiguousarray(tau_ext, dtype=float)
        if ext.shape != (n,):
            raise ValueError(f"tau_ext has shape {ext.shape}, expected ({n},)")
        if not _tick(params.table, params.arm, dh, parent, pre, params.link_mass,
                     params.link_com, spring_table, x, tau_cmd, ext, float(dt), int(substeps)):
            raise ValueError("tau_cmd must be finite")
        return out
    if not apply_command_kernel(params.table, x, tau_cmd):
        raise ValueError("tau_cmd must be finite")
    q_view, qd_view = x[Q].view(), x[QD].view()
    q_view.flags.writeable = False
    qd_view.flags.writeable = False
    q6, g6 = np.empty(6), np.empty(6)
    axes, frames = np.empty((6, 4, 4)), np.empty((6, 4, 4))
    h = float(dt) / substeps
    for _ in range(substeps):
        ext = np.ascontiguousarray(tau_ext(q_view, qd_view), dtype=float)
        if ext.shape != (n,):
            raise ValueError(f"tau_ext(q, qd) returned shape {ext.shape}, expected ({n},)")
        substep_kernel(params.table, params.arm, dh, parent, pre, params.link_mass,
                       params.link_com, spring_table, x, ext, h, q6, axes, frames, g6)
    measure_kernel(params.table, x, float(dt))
    return out


def _chain() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    m = models.get("puma560")
    return m.dh, m.parent, m.pre


PUMA_CHAIN = _chain()
_ZEROS: dict[int, np.ndarray] = {}
_SPRINGS: dict[int, np.ndarray] = {}


def _zeros(n: int) -> np.ndarray:
    z = _ZEROS.get(n)
    if z is None:
        z = _ZEROS[n] = _ro(np.zeros(n))
    return z


def no_spring(n: int) -> np.ndarray:
    z = _SPRINGS.get(n)
    if z is None:
        z = _SPRINGS[n] = _ro(np.zeros((3, n)))
    return z
