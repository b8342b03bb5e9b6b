"""Rotation helpers: skew matrices and the rotation-vector (axis-angle) log/exp maps.

Written out in scalar form and compiled with numba: they run inside the 1 kHz solver step
(numba's matrix products and linear algebra need SciPy's BLAS/LAPACK, which this project does
not depend on, so products are written as loops).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit


@njit(cache=True)
def skew(v: np.ndarray) -> np.ndarray:
    """[v]x, the matrix of the cross product v x (.)."""
    out = np.empty((3, 3))
    skew_into(v, out)
    return out


@njit(cache=True)
def skew_into(v: np.ndarray, out: np.ndarray) -> None:
    """out = [v]x (`skew` without the allocation)."""
    out[0, 0] = out[1, 1] = out[2, 2] = 0.0
    out[0, 1] = -v[2]
    out[0, 2] = v[1]
    out[1, 0] = v[2]
    out[1, 2] = -v[0]
    out[2, 0] = -v[1]
    out[2, 1] = v[0]


@njit(cache=True)
def rotvec_from_matrix(R: np.ndarray, out: np.ndarray) -> None:
    """Rotation vector (axis * angle, angle in [0, pi]) of a rotation matrix, into `out`.

    The angle comes from atan2(|vee(R - R^T)| / 2, (tr R - 1) / 2), accurate over [0, pi]
    (acos loses ~1e-8 rad near pi). Near pi the antisymmetric part vanishes and the axis comes
    from the symmetric part: k_i^2 = (R_ii - c) / (1 - c), k_i k_j = (R_ij + R_ji) / 2(1 - c).
    """
    c = 0.5 * (R[0, 0] + R[1, 1] + R[2, 2] - 1.0)
    wx = R[2, 1] - R[1, 2]
    wy = R[0, 2] - R[2, 0]
    wz = R[1, 0] - R[0, 1]
    s2 = math.sqrt(wx * wx + wy * wy + wz * wz)  # 2 sin(angle)
    angle = math.atan2(0.5 * s2, c)
    if angle < 1e-6:
        # R ~ I + [w]x: first-order expansion.
        out[0] = 0.5 * wx
        out[1] = 0.5 * wy
        out[2] = 0.5 * wz
        return
    if angle < math.pi - 1e-3:
        k = angle / s2
        out[0] = k * wx
        out[1] = k * wy
        out[2] = k * wz
        return
    one_c = 1.0 - c
    xx = max(0.0, (R[0, 0] - c) / one_c)
    yy = max(0.0, (R[1, 1] - c) / one_c)
    zz = max(0.0, (R[2, 2] - c) / one_c)
    if xx >= yy and xx >= zz:
        ax = math.sqrt(xx)
        ay = (R[0, 1] + R[1, 0]) / (2.0 * one_c * ax)
        az = (R[0, 2] + R[2, 0]) / (2.0 * one_c * ax)
    elif yy >= zz:
        ay = math.sqrt(yy)
        ax = (R[0, 1] + R[1, 0]) / (2.0 * one_c * ay)
        az = (R[1, 2] + R[2, 1]) / (2.0 * one_c * ay)
    else:
        az = math.sqrt(zz)
        ax = (R[0, 2] + R[2, 0]) / (2.0 * one_c * az)
        ay = (R[1, 2] + R[2, 1]) / (2.0 * one_c * az)
    # Keep the sign consistent with the (small) antisymmetric part.
    if ax * wx + ay * wy + az * wz < 0.0:
        ax, ay, az = -ax, -ay, -az
    norm = math.sqrt(ax * ax + ay * ay + az * az)
    out[0] = angle * ax / norm
    out[1] = angle * ay / norm
    out[2] = angle * az / norm


@njit(cache=True)
def matrix_from_rotvec(w: np.ndarray) -> np.ndarray:
    """Rodrigues' formula: the rotation matrix of a rotation vector."""
    angle = math.sqrt(w[0] * w[0] + w[1] * w[1] + w[2] * w[2])
    R = np.eye(3)
    if angle < 1e-12:
        K = skew(w)
        return R + K
    kx, ky, kz = w[0] / angle, w[1] / angle, w[2] / angle
    s, c = math.sin(angle), math.cos(angle)
    v = 1.0 - c
    R[0, 0] = c + kx * kx * v
    R[0, 1] = kx * ky * v - kz * s
    R[0, 2] = kx * kz * v + ky * s
    R[1, 0] = ky * kx * v + kz * s
    R[1, 1] = c + ky * ky * v
    R[1, 2] = ky * kz * v - kx * s
    R[2, 0] = kz * kx * v - ky * s
    R[2, 1] = kz * ky * v + kx * s
    R[2, 2] = c + kz * kz * v
    return R


@njit(cache=True)
def orientation_error(w_desired: np.ndarray, w_actual: np.ndarray, out: np.ndarray) -> None:
    """World-frame orientation error log(R_d R^T) between two rotation vectors, into `out`.

    This is the error whose rate is the geometric angular velocity (the jacob0 rows), so the
    Jacobian-transpose loop closes on it.
    """
    Rd = matrix_from_rotvec(w_desired)
    R = matrix_from_rotvec(w_actual)
    E = np.empty((3, 3))
    for i in range(3):
        for j in range(3):
            E[i, j] = Rd[i, 0] * R[j, 0] + Rd[i, 1] * R[j, 1] + Rd[i, 2] * R[j, 2]
    rotvec_from_matrix(E, out)
