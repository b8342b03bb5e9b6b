"""Forward kinematics and Jacobians of a kinematic tree of revolute joints (standard DH).

A model's geometry is data: per joint a DH row (d, a, alpha, offset), the index of the joint
whose frame it hangs from (-1 for the base) and a constant transform applied before its DH
transform (the pedestal, the palm mount of a finger). Task points (end effectors, fingertips)
hang from a joint frame through a constant tool transform. Every joint rotates about the z axis
of the frame it hangs from (standard DH: joint i turns about z_{i-1}).

Hot-path kernels are compiled with numba and write into caller-owned buffers.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit


@njit(cache=True)
def _compose(P: np.ndarray, Q: np.ndarray, out: np.ndarray) -> None:
    """out = P @ Q for homogeneous 4x4 transforms (last row 0 0 0 1)."""
    for r in range(3):
        p0, p1, p2 = P[r, 0], P[r, 1], P[r, 2]
        for c in range(4):
            out[r, c] = p0 * Q[0, c] + p1 * Q[1, c] + p2 * Q[2, c]
        out[r, 3] += P[r, 3]
    out[3, 0] = 0.0
    out[3, 1] = 0.0
    out[3, 2] = 0.0
    out[3, 3] = 1.0


@njit(cache=True)
def _dh_after(P: np.ndarray, d: float, a: float, ca: float, sa: float, theta: float,
              out: np.ndarray) -> None:
    """out = P @ Rz(theta) Tz(d) Tx(a) Rx(alpha), with ca, sa = cos, sin(alpha)."""
    ct, st = math.cos(theta), math.sin(theta)
    for r in range(3):
        p0, p1, p2 = P[r, 0], P[r, 1], P[r, 2]
        out[r, 0] = p0 * ct + p1 * st
        out[r, 1] = (-p0 * st + p1 * ct) * ca + p2 * sa
        out[r, 2] = (p0 * st - p1 * ct) * sa + p2 * ca
        out[r, 3] = a * (p0 * ct + p1 * st) + p2 * d + P[r, 3]
    out[3, 0] = 0.0
    out[3, 1] = 0.0
    out[3, 2] = 0.0
    out[3, 3] = 1.0


def alpha_trig(dh: np.ndarray) -> np.ndarray:
    """(2, n): cos and sin of each joint's DH alpha, for `forward` (math.cos and math.sin: the
    libm functions numba's math calls, so the same numbers `forward` computes itself)."""
    return np.array([[math.cos(a) for a in dh[:, 2]], [math.sin(a) for a in dh[:, 2]]])


@njit(cache=True)
def forward(dh: np.ndarray, parent: np.ndarray, pre: np.ndarray, tip_parent: np.ndarray,
            tip_tool: np.ndarray, q: np.ndarray, axes_out: np.ndarray, frames_out: np.ndarray,
            tips_out: np.ndarray, trig: np.ndarray | None = None) -> None:
    """All joint frames of the tree at q.

    axes_out[j]: the frame joint j turns in (z = axis, origin on the axis), base coordinates.
    frames_out[j]: the frame after joint j's DH transform. tips_out[k]: task point k's frame.
    Joints must be ordered so that a parent precedes its children. trig: the constant cos and
    sin of the alphas (`alpha_trig`), or None to compute them (two of the four libm calls per
    joint).
    """
    n = dh.shape[0]
    eye = np.eye(4)
    for j in range(n):
        p = parent[j]
        if p < 0:
            _compose(eye, pre[j], axes_out[j])
        else:
            _compose(frames_out[p], pre[j], axes_out[j])
        if trig is None:
            ca, sa = math.cos(dh[j, 2]), math.sin(dh[j, 2])
        else:
            ca, sa = trig[0, j], trig[1, j]
        _dh_after(axes_out[j], dh[j, 0], dh[j, 1], ca, sa, q[j] + dh[j, 3], frames_out[j])
    for k in range(tip_parent.shape[0]):
        p = tip_parent[k]
        if p < 0:
            _compose(eye, tip_tool[k], tips_out[k])
        else:
            _compose(frames_out[p], tip_tool[k], tips_out[k])


@njit(cache=True)
def point_jacobian(axes: np.ndarray, ancestor: np.ndarray, point: np.ndarray, k: int,
                   out: np.ndarray) -> None:
    """Linear-velocity Jacobian (3 x n) of a point rigidly attached to task point k's frame."""
    n = axes.shape[0]
    for j in range(n):
        if ancestor[k, j]:
            zx, zy, zz = axes[j, 0, 2], axes[j, 1, 2], axes[j, 2, 2]
            rx = point[0] - axes[j, 0, 3]
            ry = point[1] - axes[j, 1, 3]
            rz = point[2] - axes[j, 2, 3]
            out[0, j] = zy * rz - zz * ry
            out[1, j] = zz * rx - zx * rz
            out[2, j] = zx * ry - zy * rx
        else:
            out[0, j] = 0.0
            out[1, j] = 0.0
            out[2, j] = 0.0


@njit(cache=True)
def angular_jacobian(axes: np.ndarray, ancestor: np.ndarray, k: int, out: np.ndarray) -> None:
    """Angular-velocity Jacobian (3 x n) of task point k's frame."""
    n = axes.shape[0]
    for j in range(n):
        on = 1.0 if ancestor[k, j] else 0.0
        out[0, j] = on * axes[j, 0, 2]
        out[1, j] = on * axes[j, 1, 2]
        out[2, j] = on * axes[j, 2, 2]


def ancestors(parent: np.ndarray, tip_parent: np.ndarray) -> np.ndarray:
    """Boolean (K x n) table: does joint j move task point k."""
    n = len(parent)
    table = np.zeros((len(tip_parent), n), dtype=np.bool_)
    for k, j in enumerate(tip_parent):
        while j >= 0:
            table[k, j] = True
            j = parent[j]
    return table
