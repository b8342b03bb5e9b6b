"""Independent numpy rotation formulas the tests check the compiled kernels against."""

from __future__ import annotations

import math

import numpy as np


def skew(v: np.ndarray) -> np.ndarray:
    return np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])


def rodrigues(w: np.ndarray) -> np.ndarray:
    """exp([w]x) = I + sin(t)/t K + (1 - cos t)/t^2 K^2 (series for tiny t)."""
    w = np.asarray(w, dtype=float)
    t = float(np.linalg.norm(w))
    K = skew(w)
    if t < 1e-6:
        a, b = 1.0 - t * t / 6.0, 0.5 - t * t / 24.0
    else:
        a, b = math.sin(t) / t, (1.0 - math.cos(t)) / (t * t)
    return np.eye(3) + a * K + b * (K @ K)


def log(R: np.ndarray) -> np.ndarray:
    """Rotation vector with the angle from atan2 (well conditioned at every angle below pi)."""
    s = 0.5 * np.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]])
    sn = float(np.linalg.norm(s))
    if sn < 1e-300:
        return np.zeros(3)
    return s * (math.atan2(sn, 0.5 * (float(np.trace(R)) - 1.0)) / sn)
