"""The grasp map of sec. 4.6: object pose and grasp triangle from three fingertip positions.

With three point contacts and no slip, the object is rigidly attached to the grasp triangle.
This project's object frame (a documented choice; the report fixes none):

- origin: the centroid c = (p1 + p2 + p3) / 3;
- x axis along p2 - p1, z axis along (p2 - p1) x (p3 - p1), y = z x x.

The task is x_o = [c (3); rotation vector of the frame (3); d12, d23, d31 (3)] and its velocity
map G (9 x 9, eq. 24-25: x_o_dot = G x_f_dot) is the exact derivative, with the angular rows
omega = 1/2 sum_k e_k x e_k_dot (exact for any orthonormal frame). For a rigid motion of the
fingertips G returns the motion's (v, omega) and zero distance rates, which is why the arm's
block of the hand-arm Jacobian has zero distance rows ([J_Pf; 0], sec. 4.6).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from .rotations import rotvec_from_matrix, skew


@njit(cache=True)
def _mm3(A: np.ndarray, B: np.ndarray) -> np.ndarray:
    C = np.empty((3, 3))
    for i in range(3):
        for j in range(3):
            C[i, j] = A[i, 0] * B[0, j] + A[i, 1] * B[1, j] + A[i, 2] * B[2, j]
    return C


@njit(cache=True)
def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    out = np.empty(3)
    out[0] = a[1] * b[2] - a[2] * b[1]
    out[1] = a[2] * b[0] - a[0] * b[2]
    out[2] = a[0] * b[1] - a[1] * b[0]
    return out


@njit(cache=True)
def _tangent_projector(e: np.ndarray, length: float) -> np.ndarray:
    """(I - e e^T) / length: the derivative of v / |v| with respect to v."""
    D = np.empty((3, 3))
    for i in range(3):
        for j in range(3):
            D[i, j] = ((1.0 if i == j else 0.0) - e[i] * e[j]) / length
    return D


@njit(cache=True)
def grasp_map(p1: np.ndarray, p2: np.ndarray, p3: np.ndarray, x_out: np.ndarray,
              G_out: np.ndarray) -> None:
    """Object task x_o (9) and its Jacobian G (9 x 9) with respect to [p1; p2; p3]."""
    u = p2 - p1
    w = p3 - p1
    lu = math.sqrt(u[0] * u[0] + u[1] * u[1] + u[2] * u[2])
    ex = u / lu
    nv = _cross(u, w)
    ln = math.sqrt(nv[0] * nv[0] + nv[1] * nv[1] + nv[2] * nv[2])
    ez = nv / ln
    ey = _cross(ez, ex)

    R = np.empty((3, 3))
    for i in range(3):
        R[i, 0] = ex[i]
        R[i, 1] = ey[i]
        R[i, 2] = ez[i]
        x_out[i] = (p1[i] + p2[i] + p3[i]) / 3.0
    rot = np.empty(3)
    rotvec_from_matrix(R, rot)
    x_out[3:6] = rot

    # Orientation rows: omega = Mu u_dot + Mw w_dot.
    Dx = _tangent_projector(ex, lu)
    Dz = _tangent_projector(ez, ln)
    Zu = -_mm3(Dz, skew(w))
    Zw = _mm3(Dz, skew(u))
    Sx, Sy, Sz = skew(ex), skew(ey), skew(ez)
    Yu = -_mm3(Sx, Zu) + _mm3(Sz, Dx)
    Yw = -_mm3(Sx, Zw)
    Mu = 0.5 * (_mm3(Sx, Dx) + _mm3(Sy, Yu) + _mm3(Sz, Zu))
    Mw = 0.5 * (_mm3(Sy, Yw) + _mm3(Sz, Zw))

    G_out[:, :] = 0.0
    for i in range(3):
        for k in range(3):
            G_out[i, 3 * k + i] = 1.0 / 3.0
        for j in range(3):
            G_out[3 + i, j] = -(Mu[i, j] + Mw[i, j])
            G_out[3 + i, 3 + j] = Mu[i, j]
            G_out[3 + i, 6 + j] = Mw[i, j]

    # Distance rows: d_ij = |p_i - p_j|, in the order d12, d23, d31.
    pts = (p1, p2, p3)
    for r in range(3):
        a = r
        b = (r + 1) % 3
        diff = pts[a] - pts[b]
        dist = math.sqrt(diff[0] * diff[0] + diff[1] * diff[1] + diff[2] * diff[2])
        x_out[6 + r] = dist
        for i in range(3):
            G_out[6 + r, 3 * a + i] = diff[i] / dist
            G_out[6 + r, 3 * b + i] = -diff[i] / dist
