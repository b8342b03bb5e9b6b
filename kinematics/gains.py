"""The alpha gains of sec. 4.4 (eq. 20-22) and the named behaviours.

qdot_S = qdot_A + a1 qdot_N1 + a2 qdot_N2 + a3 qdot_N3: a1 blocks the arm (P_F), a2 blocks the
finger (P_P), a3 restores the finger posture (eq. 19).

The latch rule (the report leaves it open: eq. 20 applied literally makes a1 jump back to 1 as
soon as the finger re-enters its threshold box, which is not Fig. 8's behaviour). This
project's rule:

1. Unlatched, a1 = 1 while every finger joint is inside its [low, high] threshold and
   |e| < e_max (eq. 20, first case).
2. At the first failure of that condition the latch trips.
3. While latched, a1 never rises: a1_n = min(a1_{n-1} exp(-T / tau_h), eq20_n), where eq20_n is
   eq. 20's second case exp(-mu dq - nu de) (1 where no limit is broken). The exponential
   handover (time constant tau_h = `handover_time_s`) makes the arm take over completely and
   smoothly even when the finger stops short of its limit; eq. 20's own value makes it faster
   the deeper a joint goes past its threshold (dq grows without bound at the limit).
4. a2 = (1 - a1) beta, a3 = (1 - a1) gamma (eq. 21-22).
5. The latch releases only when the reference starts a new task segment or the behaviour is
   changed (a new solver state).

dq = max over the joints outside their box of |q_i - q_Ti| / |q_i - q_Li|, with q_Ti, q_Li the
threshold and limit on the side the joint left by; de = |e| - e_max. mu and nu act only when
their own limit is broken; nu is in 1/m (nu ~ 1/e_max: with nu = 1 a 2 mm excess would give
a1 = 0.998, i.e. nothing). |e| counts the motion rows only: force-controlled rows are left out,
so a large K_F |F_d| cannot trip the latch at t = 0.

The dynamic rule (`finger_first_dynamic`, behaviour "finger-first-dynamic"; sec. 7: rules
"based also on the effective dynamic capabilities of the individual joints"). Eq. 20 sees
the finger's posture and the error, not how fast the finger goes nor how fast the arm can
take over: on a fast line the finger runs into its velocity limit, the solver scales the whole
step (the arm's share with it), the error grows, and when the finger comes off its limit the
arm's velocity jumps within a few steps. With qdot_F = (q_F,n - q_F,n-1) / T the finger's
velocity (the previous step's, from the posture the rule keeps in its LatchState), rho the
velocity margin, u = max_i |qdot_F,i| / qdot_max,i its use of its velocity capability and
q_hat = q_F + tau_h qdot_F the posture it would come to rest at if the handover started now
(an exponential handover of time constant tau_h carries it tau_h |qdot_F| further):

1. The latch also trips when u >= rho or q_hat leaves the threshold box (eq. 20 at q_hat):
   the arm is asked before the finger runs out of velocity or range, not after.
2. Latched, a1_n = max(min(a1_{n-1} e^{-T / tau_h}, eq20(q, e), eq20(q_hat, 0),
   a1_{n-1} min(1, rho / u)), a1_{n-1} - T / tau_a): the finger's share is cut to what its
   velocity margin allows (with beta = 1 its velocity is a1 qdot_F1 + (1 - a1) gamma v, qdot_F1
   the finger-alone solution, so a1 rho / u brings it back to rho qdot_max in one step), and
   the handover is spread over at least tau_a = max over the arm joints of
   qdot_max,j / qddot_max,j (the time the slowest arm joint needs to reach its velocity limit
   at its acceleration limit).
3. a2, a3 as eq. 21-22.

Why it is smooth and within the arm's acceleration: with beta = 1 the arm's velocity is
(1 - a1) qdot_P1, qdot_P1 the arm's solution with the finger blocked (eq. 18-19), within
qdot_max after the velocity scaling; per step it changes by |a1_n - a1_{n-1}| |qdot_P1,j|
<= (T / tau_a) qdot_max,j <= T qddot_max,j, plus the change of qdot_P1 itself, which the task's
own acceleration sets. Every candidate is <= a1_{n-1}, so latched a1 never rises: a monotone
sequence, bounded by 0, cannot oscillate, and the alpha terms add no sign flip (the chatter
criterion); its rate is bounded by 1 / tau_a. Unlatched, the rule is eq. 20's (a1 = 1).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np


class GainInputs(NamedTuple):
    """What a gain policy may look at, one solver step.

    GainInputs and LatchState are built at every solver step: immutable records as named
    tuples, which are built in a fraction of a frozen dataclass's time.
    """

    q_finger: np.ndarray
    threshold: np.ndarray  # (2, n_f) eq. 20 thresholds [low; high]
    qlim: np.ndarray  # (2, n_f) joint limits
    e_norm: float  # |e| over the motion rows
    e_max: float
    mu: float
    nu: float
    beta: float
    gamma: float
    handover_time_s: float
    dt: float
    qdot_max: np.ndarray  # (n_f,) the finger's velocity limits
    arm_response_s: float  # tau_a: max over the arm joints of qdot_max / qddot_max
    velocity_margin: float  # rho of the dynamic rule


class LatchState(NamedTuple):
    latched: bool = False
    alpha1: float = 1.0
    q_finger: np.ndarray | None = None  # the previous step's finger posture (dynamic rule)


Alphas = tuple[float, float, float]
GainPolicy = Callable[[GainInputs, LatchState], tuple[Alphas, LatchState]]


def eq20(inputs: GainInputs) -> tuple[bool, float]:
    """(condition of eq. 20 holds, eq. 20's value)."""
    return _eq20(inputs, inputs.q_finger, inputs.e_norm)


def _eq20(inputs: GainInputs, q: np.ndarray, e_norm: float) -> tuple[bool, float]:
    """Eq. 20 at the finger posture q and the error e_norm."""
    thr, lim = inputs.threshold, inputs.qlim
    dq = 0.0
    q_broken = False
    for i in range(len(q)):
        if q[i] < thr[0, i]:
            side_t, side_l = thr[0, i], lim[0, i]
        elif q[i] > thr[1, i]:
            side_t, side_l = thr[1, i], lim[1, i]
        else:
            continue
        q_broken = True
        to_limit = abs(q[i] - side_l)
        dq = max(dq, math.inf if to_limit <= 1e-12 else abs(q[i] - side_t) / to_limit)
    e_broken = e_norm >= inputs.e_max
    if not (q_broken or e_broken):
        return True, 1.0
    exponent = 0.0
    if q_broken:
        exponent += inputs.mu * dq
    if e_broken:
        exponent += inputs.nu * (e_norm - inputs.e_max)
    return False, math.exp(-exponent)


def finger_first(inputs: GainInputs, state: LatchState) -> tuple[Alphas, LatchState]:
    """The report's default: the finger moves first, the arm takes over when eq. 20 fails."""
    holds, value = eq20(inputs)
    if not state.latched and holds:
        return (1.0, 0.0, 0.0), state
    previous = state.alpha1 if state.latched else 1.0
    a1 = min(previous * math.exp(-inputs.dt / inputs.handover_time_s), value)
    return (a1, (1.0 - a1) * inputs.beta, (1.0 - a1) * inputs.gamma), LatchState(True, a1)


def finger_first_dynamic(inputs: GainInputs, state: LatchState,
                         ) -> tuple[Alphas, LatchState]:
    """The dynamic rule (module docstring): finger_first, with the finger's velocity margin,
    its anticipated posture and the arm's acceleration capability."""
    q, dt = inputs.q_finger, inputs.dt
    holds, value = eq20(inputs)
    use, ahead_holds, ahead_value = 0.0, True, 1.0
    if state.q_finger is not None:
        qdot = (q - state.q_finger) / dt
        use = float(np.max(np.abs(qdot) / inputs.qdot_max))
        q_hat = np.clip(q + inputs.handover_time_s * qdot, inputs.qlim[0], inputs.qlim[1])
        ahead_holds, ahead_value = _eq20(inputs, q_hat, 0.0)
    rho = inputs.velocity_margin
    if not state.latched and holds and ahead_holds and use < rho:
        return (1.0, 0.0, 0.0), LatchState(False, 1.0, q.copy())
    previous = state.alpha1 if state.latched else 1.0
    a1 = min(previous * math.exp(-dt / inputs.handover_time_s), value, ahead_value)
    if use > rho:
        a1 = min(a1, previous * rho / use)
    a1 = max(a1, previous - dt / inputs.arm_response_s, 0.0)
    return ((a1, (1.0 - a1) * inputs.beta, (1.0 - a1) * inputs.gamma),
            LatchState(True, a1, q.copy()))


@dataclass(frozen=True)
class Constant:
    """A policy whose alphas never change (the solver's compiled step evaluates it itself, as
    it does `finger_first`: no Python call per step)."""

    alphas: Alphas

    def __call__(self, inputs: GainInputs, state: LatchState) -> tuple[Alphas, LatchState]:
        return self.alphas, state


BEHAVIOURS: dict[str, GainPolicy] = {
    "basic": Constant((0.0, 0.0, 0.0)),  # eq. 9-11 alone: every joint moves
    "finger-first": finger_first,  # sec. 4.4, Fig. 8
    "finger-first-dynamic": finger_first_dynamic,  # sec. 7: the joints' dynamic capability
    "arm-only": Constant((0.0, 1.0, 0.0)),  # P_P: the finger is blocked (grasped object)
    "finger-only": Constant((1.0, 0.0, 0.0)),  # P_F / P_H: the arm is blocked
}


def policy(behaviour: str | GainPolicy) -> GainPolicy:
    """A named behaviour, or a user-supplied policy passed through."""
    if callable(behaviour):
        return behaviour
    try:
        return BEHAVIOURS[behaviour]
    except KeyError:
        raise ValueError(f"unknown behaviour {behaviour!r}; known: "
                         f"{', '.join(BEHAVIOURS)} (or pass a gain policy callable)") from None
