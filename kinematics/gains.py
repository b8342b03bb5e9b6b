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


class LatchState(NamedTuple):
    latched: bool = False
    alpha1: float = 1.0


Alphas = tuple[float, float, float]
GainPolicy = Callable[[GainInputs, LatchState], tuple[Alphas, LatchState]]


def eq20(inputs: GainInputs) -> tuple[bool, float]:
    """(condition of eq. 20 holds, eq. 20's value)."""
    q, thr, lim = inputs.q_finger, inputs.threshold, inputs.qlim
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
    e_broken = inputs.e_norm >= inputs.e_max
    if not (q_broken or e_broken):
        return True, 1.0
    exponent = 0.0
    if q_broken:
        exponent += inputs.mu * dq
    if e_broken:
        exponent += inputs.nu * (inputs.e_norm - inputs.e_max)
    return False, math.exp(-exponent)


def finger_first(inputs: GainInputs, state: LatchState) -> tuple[Alphas, LatchState]:
    """The report's default: the finger moves first, the arm takes over when eq. 20 fails."""
    holds, value = eq20(inputs)
    if not state.latched and holds:
        return (1.0, 0.0, 0.0), state
    previous = state.alpha1 if state.latched else 1.0
    a1 = min(previous * math.exp(-inputs.dt / inputs.handover_time_s), value)
    return (a1, (1.0 - a1) * inputs.beta, (1.0 - a1) * inputs.gamma), LatchState(True, a1)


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
