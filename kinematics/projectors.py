"""The null-space terms of sec. 4 (one finger) and 4.6 (the whole hand).

With J_S = [J_P  J_F] (arm columns, finger/hand columns) and the basic solution qdot_A:

- P_F (eq. 15), arm blocked:   qdot_N1 = [-qdot_PA;  J_F^+ J_P qdot_PA]
- P_P (eq. 18), finger blocked: qdot_N2 = [J_P^+ J_F qdot_FA;  -qdot_FA]
- posture (eq. 19):            qdot_N3 = -P_P [0; K (q_Fd - q_F)]
                                       = [-J_P^+ J_F K (q_Fd - q_F);  K (q_Fd - q_F)]

For the whole hand, J_F is the stacked hand Jacobian [J_Hf; J_Hd] (the hand-arm model's task
rows already are object pose then fingertip distances), so the P_F formula is the report's P_H
with J_Hd qdot_HN = 0 kept as well (the report's P_H uses J_Hf^+ alone, which does not keep
the fingertip distances). J_S qdot_N = 0 holds exactly where
J_P qdot_PA lies in Range(J_F) (resp. J_F qdot_FA in Range(J_P)) and no damping acts.

The functions below build each term from an explicit J^+ (`linalg.damped_pinv`), and P_F,
P_P as matrices. `add_null_space_terms` is the compiled form of the same three terms for the
solver step's usual case, no damping: it applies the exact J_F^+, J_P^+ to the vectors at hand
through a QR factorisation (`linalg.pinv_factor`, `pinv_apply`) and never forms them.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from .linalg import pinv_apply, pinv_factor, sigma_min_above


def arm_blocking_term(J: np.ndarray, qdot_A: np.ndarray, arm: np.ndarray, finger: np.ndarray,
                      JF_pinv: np.ndarray) -> np.ndarray:
    """qdot_N1 = P_F qdot_A (eq. 15; P_H of sec. 4.6.1 for the whole hand)."""
    out = np.zeros_like(qdot_A)
    out[arm] = -qdot_A[arm]
    out[finger] = JF_pinv @ (J[:, arm] @ qdot_A[arm])
    return out


def finger_blocking_term(J: np.ndarray, qdot_A: np.ndarray, arm: np.ndarray,
                         finger: np.ndarray, JP_pinv: np.ndarray) -> np.ndarray:
    """qdot_N2 = P_P qdot_A (eq. 18; sec. 4.6.2 for the whole hand)."""
    out = np.zeros_like(qdot_A)
    out[arm] = JP_pinv @ (J[:, finger] @ qdot_A[finger])
    out[finger] = -qdot_A[finger]
    return out


def posture_term(J: np.ndarray, finger_rate: np.ndarray, arm: np.ndarray, finger: np.ndarray,
                 JP_pinv: np.ndarray) -> np.ndarray:
    """qdot_N3 = -P_P [0; v] with v = K (q_Fd - q_F) (eq. 19)."""
    out = np.zeros(J.shape[1])
    out[arm] = -(JP_pinv @ (J[:, finger] @ finger_rate))
    out[finger] = finger_rate
    return out


def P_F(J: np.ndarray, arm: np.ndarray, finger: np.ndarray, JF_pinv: np.ndarray) -> np.ndarray:
    """The n x n matrix of eq. 15: [[-I_p, 0], [J_F^+ J_P, 0]] (in joint order)."""
    n = J.shape[1]
    P = np.zeros((n, n))
    P[np.ix_(arm, arm)] = -np.eye(len(arm))
    P[np.ix_(finger, arm)] = JF_pinv @ J[:, arm]
    return P


def P_P(J: np.ndarray, arm: np.ndarray, finger: np.ndarray, JP_pinv: np.ndarray) -> np.ndarray:
    """The n x n matrix of eq. 18: [[0, J_P^+ J_F], [0, -I_f]] (in joint order)."""
    n = J.shape[1]
    P = np.zeros((n, n))
    P[np.ix_(arm, finger)] = JP_pinv @ J[:, finger]
    P[np.ix_(finger, finger)] = -np.eye(len(finger))
    return P


@njit(cache=True)
def _columns(J: np.ndarray, cols: np.ndarray) -> np.ndarray:
    """J[:, cols]."""
    out = np.empty((J.shape[0], cols.shape[0]))
    for r in range(J.shape[0]):
        for i in range(cols.shape[0]):
            out[r, i] = J[r, cols[i]]
    return out


@njit(cache=True)
def _take(v: np.ndarray, at: np.ndarray) -> np.ndarray:
    """v[at]."""
    out = np.empty(at.shape[0])
    for i in range(at.shape[0]):
        out[i] = v[at[i]]
    return out


@njit(cache=True)
def _times(A: np.ndarray, v: np.ndarray) -> np.ndarray:
    """A @ v."""
    out = np.zeros(A.shape[0])
    for r in range(A.shape[0]):
        for i in range(A.shape[1]):
            out[r] += A[r, i] * v[i]
    return out


@njit(cache=True)
def _add_at(qdot: np.ndarray, at: np.ndarray, a: float, v: np.ndarray) -> None:
    """qdot[at] += a * v. A negated term is added with -a: (-a) v and a (-v) are the same
    numbers."""
    for i in range(at.shape[0]):
        qdot[at[i]] += a * v[i]


@njit(cache=True)
def _exact(A: np.ndarray, threshold: float) -> bool:
    k = min(A.shape)
    return sigma_min_above(A, threshold, np.empty((k, k)), np.empty((k, k)))


@njit(cache=True)
def _pinv_times(A: np.ndarray, QR: np.ndarray, beta: np.ndarray, b: np.ndarray) -> np.ndarray:
    """A^+ b from `pinv_factor(A, QR, beta)`."""
    out = np.empty(A.shape[1])
    pinv_apply(QR, beta, A.shape[0] <= A.shape[1], b, np.empty(QR.shape[0]), out)
    return out


@njit(cache=True)
def _factor(A: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    QR = np.empty((max(A.shape), min(A.shape)))
    beta = np.empty(min(A.shape))
    pinv_factor(A, QR, beta)
    return QR, beta


@njit(cache=True)
def add_null_space_terms(J: np.ndarray, qdot_A: np.ndarray, arm: np.ndarray,
                         finger: np.ndarray, a1: float, a2: float, a3: float,
                         finger_rate: np.ndarray, sigma_threshold: float,
                         qdot: np.ndarray) -> bool:
    """qdot += a1 qdot_N1 + a2 qdot_N2 + a3 qdot_N3 (a term with a zero gain is skipped).

    finger_rate is eq. 19's v = K (q_Fd - q_F). Returns False, qdot untouched, where a J^+
    the terms need would be damped (its sigma_min is not above sigma_threshold): the caller
    then builds the terms from `linalg.damped_pinv`.
    """
    JP, JF = _columns(J, arm), _columns(J, finger)
    use_F, use_P = a1 > 0.0, a2 > 0.0 or a3 > 0.0
    if (use_F and not _exact(JF, sigma_threshold)) or (use_P and not _exact(JP, sigma_threshold)):
        return False
    qdot_PA, qdot_FA = _take(qdot_A, arm), _take(qdot_A, finger)
    if use_F:  # qdot_N1 = [-qdot_PA;  J_F^+ J_P qdot_PA]
        QR, beta = _factor(JF)
        finger_part = _pinv_times(JF, QR, beta, _times(JP, qdot_PA))
        _add_at(qdot, arm, -a1, qdot_PA)
        _add_at(qdot, finger, a1, finger_part)
    if use_P:
        QR, beta = _factor(JP)
        if a2 > 0.0:  # qdot_N2 = [J_P^+ J_F qdot_FA;  -qdot_FA]
            arm_part = _pinv_times(JP, QR, beta, _times(JF, qdot_FA))
            _add_at(qdot, arm, a2, arm_part)
            _add_at(qdot, finger, -a2, qdot_FA)
        if a3 > 0.0:  # qdot_N3 = [-J_P^+ J_F v;  v]
            arm_part = _pinv_times(JP, QR, beta, _times(JF, finger_rate))
            _add_at(qdot, arm, -a3, arm_part)
            _add_at(qdot, finger, a3, finger_rate)
    return True
