"""Damped pseudo-inverse: exact above a singular-value threshold, damped only below it.

Below the threshold the damping grows smoothly from 0 to damping_max at sigma = 0
(rho^2 = (1 - (sigma_min / threshold)^2) damping_max^2), so exactness is kept everywhere the
matrix is well conditioned (a constant damping breaks it everywhere).

`damped_pinv` builds A^+ by an SVD. Where sigma_min is above the threshold A^+ is the exact
Moore-Penrose inverse, and the solver step, which only applies it to a vector or two, uses the
compiled kernels below instead: `sigma_min_above` decides (Cholesky of the smaller Gram matrix
minus threshold^2 I) and `pinv_factor` / `pinv_apply` apply A^+ through a Householder QR
(accurate to eps cond(A), like the SVD; the normal equations would square the condition).
`largest_eigenvalue` gives the bound of the solver's adaptive gain. The kernels are written as
loops: numba's matrix products and linear algebra need SciPy's BLAS/LAPACK, which this project
does not depend on.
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
def _tridiagonalize(A: np.ndarray, d: np.ndarray, e: np.ndarray) -> None:
    """Householder reduction of the symmetric A (lower triangle read, overwritten) to the
    tridiagonal (d, e) with the same eigenvalues (LAPACK's dsytrd): e[i] couples d[i] and
    d[i + 1], e[n - 1] = 0."""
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


@njit(cache=True)
def largest_eigenvalue(A: np.ndarray, d: np.ndarray, e: np.ndarray) -> float:
    """The largest eigenvalue of the symmetric A (lower triangle read); A, d, e overwritten.

    The tridiagonal form (`_tridiagonalize`), then Laguerre's iteration on its characteristic
    polynomial p(x) = det(xI - T) from Gershgorin's upper bound: p has real roots only, and
    from above the largest one Laguerre's iterates decrease to it, cubically for a simple
    root, linearly in a cluster; they stop where rounding stops them decreasing (or after 64
    steps, above the root: a gain capped with it is never larger). p, p', p'' come from the
    three-term recurrence of tridiagonal determinants, on T scaled by a power of two (exact)
    so that |T| <= 1 and nothing overflows. Accurate to a few eps |A|, as the eigenvalues of a
    QL sweep, for a fraction of its work: the sweep finds all n.
    """
    n = A.shape[0]
    _tridiagonalize(A, d, e)
    if n == 1:
        return d[0]
    bound = upper = 0.0
    for i in range(n):
        radius = abs(e[i]) + (abs(e[i - 1]) if i > 0 else 0.0)
        bound = max(bound, abs(d[i]) + radius)
        upper = d[i] + radius if i == 0 else max(upper, d[i] + radius)
    if bound == 0.0:
        return 0.0
    scale = math.ldexp(1.0, math.frexp(bound)[1])  # the power of two at or above the bound
    for i in range(n):  # d / scale, and e^2 / scale^2 in e
        d[i] /= scale
        e[i] = (e[i] / scale) * (e[i] / scale)
    x = upper / scale
    for _ in range(64):
        p0, p1 = 1.0, x - d[0]  # p_k(x) = (x - d_k-1) p_k-1 - e_k-2^2 p_k-2, and derivatives
        dp0, dp1 = 0.0, 1.0
        ddp0, ddp1 = 0.0, 0.0
        for k in range(1, n):  # (p0, dp0 hold p_k-1, p'_k-1 where the next lines read them)
            t = x - d[k]
            p0, p1 = p1, t * p1 - e[k - 1] * p0
            dp0, dp1 = dp1, p0 + t * dp1 - e[k - 1] * dp0
            ddp0, ddp1 = ddp1, 2.0 * dp0 + t * ddp1 - e[k - 1] * ddp0
        if p1 == 0.0:  # x is the root
            break
        G = dp1 / p1  # sum 1 / (x - lambda_i): > 0 above every root
        if not G > 0.0:  # rounding put x at the root
            break
        H = G * G - ddp1 / p1  # sum 1 / (x - lambda_i)^2
        x_next = x - n / (G + math.sqrt(max((n - 1) * (n * H - G * G), 0.0)))
        if not x_next < x:
            break
        x = x_next
    return x * scale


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
def cholesky_solve(L: np.ndarray, b: np.ndarray, out: np.ndarray) -> None:
    """out = (L L^T)^-1 b, L from `cholesky` (forward, then back substitution)."""
    n = L.shape[0]
    for i in range(n):
        s = b[i]
        for k in range(i):
            s -= L[i, k] * out[k]
        out[i] = s / L[i, i]
    for i in range(n - 1, -1, -1):
        s = out[i]
        for k in range(i + 1, n):
            s -= L[k, i] * out[k]
        out[i] = s / L[i, i]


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
