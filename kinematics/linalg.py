"""Damped pseudo-inverse: exact above a singular-value threshold, damped only below it.

Below the threshold the damping grows smoothly from 0 to damping_max at sigma = 0
(rho^2 = (1 - (sigma_min / threshold)^2) damping_max^2), so exactness is kept everywhere the
matrix is well conditioned (a constant damping breaks it everywhere).

`damped_pinv` builds A^+ by an SVD. Where sigma_min is above the threshold A^+ is the exact
Moore-Penrose inverse, and the solver step, which only applies it to a vector or two, uses the
compiled kernels below instead: `sigma_min_above` decides (Cholesky of the smaller Gram matrix
minus threshold^2 I) and `pinv_factor` / `pinv_apply` apply A^+ through a Householder QR
(accurate to eps cond(A), like the SVD; the normal equations would square the condition).
The kernels are written as loops: numba's matrix products and linear algebra need SciPy's
BLAS/LAPACK, which this project does not depend on.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numba import njit


@dataclass(frozen=True)
class DampedInverse:
    """A^+ of one matrix, and whether damping acted (sigma_min below the threshold)."""

    matrix: np.ndarray
    sigma_min: float
    damped: bool


def damped_pinv(A: np.ndarray, threshold: float, damping_max: float) -> DampedInverse:
    """Moore-Penrose inverse of A, damped only where sigma_min < threshold."""
    if A.size == 0:
        return DampedInverse(np.zeros(A.shape[::-1]), np.inf, False)
    U, s, Vt = np.linalg.svd(A, full_matrices=False)
    sigma_min = float(s[-1])
    if sigma_min >= threshold:
        return DampedInverse((Vt.T / s) @ U.T, sigma_min, False)
    rho2 = (1.0 - (sigma_min / threshold) ** 2) * damping_max**2
    return DampedInverse((Vt.T * (s / (s * s + rho2))) @ U.T, sigma_min, True)


@njit(cache=True)
def symmetric_eigenvalues(A: np.ndarray, d: np.ndarray, e: np.ndarray) -> None:
    """Eigenvalues (unsorted) of the symmetric matrix A into d; A and e are overwritten.

    Householder reduction to tridiagonal form, then implicit QL with Wilkinson shifts (the
    dsytrd + dsterf route of LAPACK's eigvalsh). Only A's lower triangle is read.
    """
    n = A.shape[0]
    for k in range(n - 2):  # zero column k below the subdiagonal: A <- H A H, H = I - b v v^T
        norm2 = 0.0
        for i in range(k + 1, n):
            norm2 += A[i, k] * A[i, k]
        d[k] = A[k, k]
        if norm2 == 0.0:
            e[k] = 0.0
            continue
        alpha = -math.sqrt(norm2) if A[k + 1, k] >= 0.0 else math.sqrt(norm2)
        A[k + 1, k] -= alpha  # v = x - alpha e_1, kept in column k
        vv = 0.0
        for i in range(k + 1, n):
            vv += A[i, k] * A[i, k]
        beta = 2.0 / vv
        pv = 0.0
        for i in range(k + 1, n):  # p = beta A22 v into e[k+1:]
            s = 0.0
            for j in range(k + 1, i + 1):
                s += A[i, j] * A[j, k]
            for j in range(i + 1, n):
                s += A[j, i] * A[j, k]
            e[i] = beta * s
            pv += e[i] * A[i, k]
        half = 0.5 * beta * pv
        for i in range(k + 1, n):  # w = p - (beta / 2)(p . v) v;  A22 -= v w^T + w v^T
            e[i] -= half * A[i, k]
        for i in range(k + 1, n):
            for j in range(k + 1, i + 1):
                A[i, j] -= A[i, k] * e[j] + e[i] * A[j, k]
        e[k] = alpha
    if n >= 2:
        d[n - 2] = A[n - 2, n - 2]
        e[n - 2] = A[n - 1, n - 2]
    d[n - 1] = A[n - 1, n - 1]
    e[n - 1] = 0.0
    for l in range(n):  # QL on the tridiagonal (d, e): e[i] couples d[i] and d[i + 1]
        for _ in range(64):
            m = l
            while m < n - 1 and abs(e[m]) > 2.2e-16 * (abs(d[m]) + abs(d[m + 1])):
                m += 1
            if m == l:
                break
            g = (d[l + 1] - d[l]) / (2.0 * e[l])
            r = math.sqrt(g * g + 1.0)
            g = d[m] - d[l] + e[l] / (g + (r if g >= 0.0 else -r))
            s, c, p = 1.0, 1.0, 0.0
            underflow = False
            for i in range(m - 1, l - 1, -1):
                f = s * e[i]
                b = c * e[i]
                r = math.sqrt(f * f + g * g)
                e[i + 1] = r
                if r == 0.0:
                    d[i + 1] -= p
                    e[m] = 0.0
                    underflow = True
                    break
                s = f / r
                c = g / r
                g = d[i + 1] - p
                r = (d[i] - g) * s + 2.0 * c * b
                p = s * r
                d[i + 1] = g + p
                g = c * r - b
            if not underflow:
                d[l] -= p
                e[l] = g
                e[m] = 0.0


@njit(cache=True)
def cholesky(A: np.ndarray, shift: float, L: np.ndarray) -> bool:
    """L L^T = A + shift I (lower triangle of L; A's lower triangle read).

    Returns False, with L incomplete, where A + shift I is not positive definite.
    """
    n = A.shape[0]
    for j in range(n):
        s = A[j, j] + shift
        for k in range(j):
            s -= L[j, k] * L[j, k]
        if not s > 0.0:
            return False
        L[j, j] = math.sqrt(s)
        for i in range(j + 1, n):
            s = A[i, j]
            for k in range(j):
                s -= L[i, k] * L[j, k]
            L[i, j] = s / L[j, j]
    return True


@njit(cache=True)
def sigma_min_above(A: np.ndarray, threshold: float, G: np.ndarray, L: np.ndarray) -> bool:
    """sigma_min(A) > threshold, i.e. G - threshold^2 I is positive definite for the smaller
    Gram matrix G (A A^T if A is wide, A^T A if tall; k x k, k = min(A.shape)); L: scratch."""
    r, c = A.shape
    wide = r <= c
    k = r if wide else c
    for i in range(k):
        for j in range(i + 1):
            s = 0.0
            if wide:
                for t in range(c):
                    s += A[i, t] * A[j, t]
            else:
                for t in range(r):
                    s += A[t, i] * A[t, j]
            G[i, j] = s
    return cholesky(G, -threshold * threshold, L)


@njit(cache=True)
def pinv_factor(A: np.ndarray, QR: np.ndarray, beta: np.ndarray) -> None:
    """Householder QR of M = A^T (A wide or square) or M = A (tall) for `pinv_apply`.

    QR (p x k, M's shape) receives R on and above its diagonal and the reflector vectors
    v_j (v_j[j] = 1 implied) below it, beta (k) the factors of H_j = I - beta_j v_j v_j^T.
    A must have full rank (`sigma_min_above`).
    """
    r, c = A.shape
    wide = r <= c
    p, k = (c, r) if wide else (r, c)
    for i in range(p):
        for j in range(k):
            QR[i, j] = A[j, i] if wide else A[i, j]
    for j in range(k):
        norm2 = 0.0
        for i in range(j, p):
            norm2 += QR[i, j] * QR[i, j]
        x0 = QR[j, j]
        alpha = -math.sqrt(norm2) if x0 >= 0.0 else math.sqrt(norm2)
        v0 = x0 - alpha  # v = x - alpha e_1, scaled so that v[0] = 1
        beta[j] = -v0 / alpha
        for i in range(j + 1, p):
            QR[i, j] /= v0
        QR[j, j] = alpha
        for t in range(j + 1, k):  # apply H_j to the remaining columns
            s = QR[j, t]
            for i in range(j + 1, p):
                s += QR[i, j] * QR[i, t]
            s *= beta[j]
            QR[j, t] -= s
            for i in range(j + 1, p):
                QR[i, t] -= s * QR[i, j]


@njit(cache=True)
def _reflect(QR: np.ndarray, beta: np.ndarray, j: int, y: np.ndarray) -> None:
    """y <- H_j y."""
    s = y[j]
    for i in range(j + 1, QR.shape[0]):
        s += QR[i, j] * y[i]
    s *= beta[j]
    y[j] -= s
    for i in range(j + 1, QR.shape[0]):
        y[i] -= s * QR[i, j]


@njit(cache=True)
def pinv_apply(QR: np.ndarray, beta: np.ndarray, wide: bool, b: np.ndarray, y: np.ndarray,
               out: np.ndarray) -> None:
    """out = A^+ b from `pinv_factor`'s QR of A (wide: of A^T); y: p scratch values.

    Tall A = Q R: out = R^-1 Q^T b. Wide A = R^T Q^T: out = Q R^-T b (the minimum-norm
    solution).
    """
    p, k = QR.shape
    if wide:
        for i in range(k):  # z = R^-T b
            s = b[i]
            for j in range(i):
                s -= QR[j, i] * y[j]
            y[i] = s / QR[i, i]
        for i in range(k, p):
            y[i] = 0.0
        for j in range(k - 1, -1, -1):  # out = Q [z; 0] = H_0 ... H_k-1 [z; 0]
            _reflect(QR, beta, j, y)
        for i in range(p):
            out[i] = y[i]
    else:
        for i in range(p):
            y[i] = b[i]
        for j in range(k):  # y = Q^T b = H_k-1 ... H_0 b
            _reflect(QR, beta, j, y)
        for i in range(k - 1, -1, -1):  # out = R^-1 y[:k]
            s = y[i]
            for j in range(i + 1, k):
                s -= QR[i, j] * out[j]
            out[i] = s / QR[i, i]
