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

from .rotations import rotvec_from_matrix, skew_into


@njit(cache=True)
def _mm3(A: np.ndarray, B: np.ndarray, out: np.ndarray) -> None:
    """out = A @ B (3 x 3)."""
    for i in range(3):
        for j in range(3):
            out[i, j] = A[i, 0] * B[0, j] + A[i, 1] * B[1, j] + A[i, 2] * B[2, j]


@njit(cache=True)
def _cross(a: np.ndarray, b: np.ndarray, out: np.ndarray) -> None:
    out[0] = a[1] * b[2] - a[2] * b[1]
    out[1] = a[2] * b[0] - a[0] * b[2]
    out[2] = a[0] * b[1] - a[1] * b[0]


@njit(cache=True)
def _tangent_projector(e: np.ndarray, length: float, out: np.ndarray) -> None:
    """out = (I - e e^T) / length: the derivative of v / |v| with respect to v."""
    for i in range(3):
        for j in range(3):
            out[i, j] = ((1.0 if i == j else 0.0) - e[i] * e[j]) / length


@njit(cache=True)
def grasp_map(p1: np.ndarray, p2: np.ndarray, p3: np.ndarray, x_out: np.ndarray,
              G_out: np.ndarray) -> None:
    """Object task x_o (9) and its Jacobian G (9 x 9) with respect to [p1; p2; p3].

    The 3-vectors and 3 x 3 matrices of the derivation live in two scratch arrays: a call
    allocates twice, not once per intermediate.
    """
    V = np.empty((6, 3))
    u, w, ex, nv, ez, ey = V[0], V[1], V[2], V[3], V[4], V[5]
    for i in range(3):
        u[i] = p2[i] - p1[i]
        w[i] = p3[i] - p1[i]
    lu = math.sqrt(u[0] * u[0] + u[1] * u[1] + u[2] * u[2])
    for i in range(3):
        ex[i] = u[i] / lu
    _cross(u, w, nv)
    ln = math.sqrt(nv[0] * nv[0] + nv[1] * nv[1] + nv[2] * nv[2])
    for i in range(3):
        ez[i] = nv[i] / ln
    _cross(ez, ex, ey)

    M = np.empty((17, 3, 3))
    R, Dx, Dz, Sw, Su, Sx, Sy, Sz = M[0], M[1], M[2], M[3], M[4], M[5], M[6], M[7]
    Zu, Zw, Yu, Yw, Mu, Mw, P, Q, T = (M[8], M[9], M[10], M[11], M[12], M[13], M[14], M[15],
                                       M[16])
    for i in range(3):
        R[i, 0] = ex[i]
        R[i, 1] = ey[i]
        R[i, 2] = ez[i]
        x_out[i] = (p1[i] + p2[i] + p3[i]) / 3.0
    rotvec_from_matrix(R, x_out[3:6])

    # Orientation rows: omega = Mu u_dot + Mw w_dot.
    _tangent_projector(ex, lu, Dx)
    _tangent_projector(ez, ln, Dz)
    skew_into(w, Sw)
    skew_into(u, Su)
    skew_into(ex, Sx)
    skew_into(ey, Sy)
    skew_into(ez, Sz)
    _mm3(Dz, Sw, Zu)  # Zu = -Dz [w]x
    for i in range(3):
        for j in range(3):
            Zu[i, j] = -Zu[i, j]
    _mm3(Dz, Su, Zw)  # Zw = Dz [u]x
    _mm3(Sx, Zu, P)  # Yu = -[ex]x Zu + [ez]x Dx
    _mm3(Sz, Dx, Q)
    for i in range(3):
        for j in range(3):
            Yu[i, j] = -P[i, j] + Q[i, j]
    _mm3(Sx, Zw, Yw)  # Yw = -[ex]x Zw
    for i in range(3):
        for j in range(3):
            Yw[i, j] = -Yw[i, j]
    _mm3(Sx, Dx, P)  # Mu = ([ex]x Dx + [ey]x Yu + [ez]x Zu) / 2
    _mm3(Sy, Yu, Q)
    _mm3(Sz, Zu, T)
    for i in range(3):
        for j in range(3):
            Mu[i, j] = 0.5 * (P[i, j] + Q[i, j] + T[i, j])
    _mm3(Sy, Yw, P)  # Mw = ([ey]x Yw + [ez]x Zw) / 2
    _mm3(Sz, Zw, Q)
    for i in range(3):
        for j in range(3):
            Mw[i, j] = 0.5 * (P[i, j] + Q[i, j])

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
        pa, pb = pts[a], pts[b]
        d0, d1, d2 = pa[0] - pb[0], pa[1] - pb[1], pa[2] - pb[2]
        dist = math.sqrt(d0 * d0 + d1 * d1 + d2 * d2)
        x_out[6 + r] = dist
        for i, diff in enumerate((d0, d1, d2)):
            G_out[6 + r, 3 * a + i] = diff / dist
            G_out[6 + r, 3 * b + i] = -diff / dist
