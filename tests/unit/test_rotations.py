"""Numerical checks of kinematics/rotations.py against independent numpy formulas.

Round trips rotvec <-> matrix are checked on the matrices within 1e-9 (and on the vectors where
the rotation vector is unique, i.e. angle < pi), for random angles in (0, pi), near 0 and near
pi, and exactly at pi (where +-axis * pi are the same rotation, so only matrices are compared).
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from rotation_reference import log, rodrigues

from handarm.kinematics.rotations import (
    matrix_from_rotvec,
    orientation_error,
    rotvec_from_matrix,
    skew,
)

TOL = 1e-9
SEED = 20240607


def _rotvec(R: np.ndarray) -> np.ndarray:
    out = np.full(3, np.nan)
    rotvec_from_matrix(np.ascontiguousarray(R), out)
    return out


def _unit_vectors(rng: np.random.Generator, count: int) -> np.ndarray:
    v = rng.standard_normal((count, 3))
    return v / np.linalg.norm(v, axis=1, keepdims=True)


def _axes(rng: np.random.Generator, count: int) -> np.ndarray:
    """Coordinate axes (every branch of the near-pi code), their negatives, random axes."""
    fixed = np.vstack([np.eye(3), -np.eye(3), [[1.0, 1.0, 0.0]] / np.sqrt(2.0)])
    return np.vstack([fixed, _unit_vectors(rng, count)])


def _check_round_trip(w: np.ndarray) -> tuple[float, float]:
    """(matrix error, vector error) of matrix -> rotvec -> matrix for the rotation w."""
    R = matrix_from_rotvec(w)
    w2 = _rotvec(R)
    return (float(np.abs(matrix_from_rotvec(w2) - R).max()),
            float(np.abs(w2 - w).max()))


def test_skew_is_the_cross_product_matrix() -> None:
    rng = np.random.default_rng(SEED)
    for _ in range(50):
        v, u = rng.standard_normal(3), rng.standard_normal(3)
        S = skew(v)
        np.testing.assert_allclose(S @ u, np.cross(v, u), rtol=0, atol=1e-14)
        np.testing.assert_array_equal(S, -S.T)


def test_matrix_from_rotvec_is_the_rotation_about_the_axis() -> None:
    rng = np.random.default_rng(SEED + 1)
    for k in _axes(rng, 100):
        for angle in (1e-9, 1e-3, 0.5, 2.0, math.pi - 1e-3, math.pi):
            w = angle * k
            R = matrix_from_rotvec(w)
            np.testing.assert_allclose(R @ R.T, np.eye(3), rtol=0, atol=1e-14)
            assert abs(np.linalg.det(R) - 1.0) < 1e-14
            np.testing.assert_allclose(R @ k, k, rtol=0, atol=1e-14)  # axis is fixed
            assert abs(np.trace(R) - (1.0 + 2.0 * math.cos(angle))) < 1e-14
            np.testing.assert_allclose(R, rodrigues(w), rtol=0, atol=1e-14)
    np.testing.assert_array_equal(matrix_from_rotvec(np.zeros(3)), np.eye(3))
    np.testing.assert_array_equal(_rotvec(np.eye(3)), np.zeros(3))


def test_round_trip_random_angles() -> None:
    """Angles uniform in (0, pi), random axes: the vector comes back, and so the matrix."""
    rng = np.random.default_rng(SEED + 2)
    angles = rng.uniform(0.0, math.pi, 2000)
    errors = []
    for angle, k in zip(angles, _unit_vectors(rng, len(angles)), strict=True):
        em, ev = _check_round_trip(angle * k)
        errors.append((max(em, ev), em, ev, angle))
    worst = max(errors, key=lambda e: e[0])
    assert worst[0] < TOL, (f"matrix error {worst[1]:.3e}, vector error {worst[2]:.3e} "
                            f"at angle pi - {math.pi - worst[3]:.3e}")


@pytest.mark.parametrize("angle", [1e-12, 1e-9, 1e-7, 0.999e-6, 1.001e-6, 1e-5, 1e-3])
def test_round_trip_near_zero(angle: float) -> None:
    """Tiny rotations: the vector is recovered to 1e-9 relative, the matrix to 1e-9."""
    rng = np.random.default_rng(SEED + 3)
    for k in _axes(rng, 200):
        w = angle * k
        em, ev = _check_round_trip(w)
        assert em < TOL, (angle, k, em)
        assert ev < 1e-9 * angle, (angle, k, ev / angle)
        np.testing.assert_allclose(_rotvec(rodrigues(w)), w, rtol=0, atol=1e-9 * angle)


@pytest.mark.parametrize("offset", [1e-6, 1e-5, 9.9e-5, 1.5e-4, 3e-4, 1e-3, 1e-2],
                         ids=lambda d: f"pi-{d:g}")
def test_round_trip_near_pi(offset: float) -> None:
    """Angle pi - offset (< pi: the vector is unique): matrix and vector back within 1e-9.

    1.5e-4 and 3e-4 sit just inside the general (antisymmetric-part) branch of
    rotvec_from_matrix, 9.9e-5 and below in its near-pi branch.
    """
    rng = np.random.default_rng(SEED + 4)
    angle = math.pi - offset
    errors = []
    for k in _axes(rng, 200):
        em, ev = _check_round_trip(angle * k)
        errors.append((max(em, ev), em, ev, k))
    worst = max(errors, key=lambda e: e[0])
    assert worst[0] < TOL, (f"angle pi - {offset:g}: matrix error {worst[1]:.3e}, "
                            f"vector error {worst[2]:.3e}, axis {worst[3].tolist()}")


def test_round_trip_exactly_pi() -> None:
    """A half turn: the vector is +-pi * axis (either sign), the matrix is the same."""
    rng = np.random.default_rng(SEED + 5)
    errors = []
    for k in _axes(rng, 200):
        R = matrix_from_rotvec(math.pi * k)
        w2 = _rotvec(R)
        em = float(np.abs(matrix_from_rotvec(w2) - R).max())
        ev = min(float(np.abs(w2 - math.pi * k).max()), float(np.abs(w2 + math.pi * k).max()))
        errors.append((max(em, ev), em, ev, k))
    worst = max(errors, key=lambda e: e[0])
    assert worst[0] < TOL, (f"angle pi: matrix error {worst[1]:.3e}, vector error (up to sign) "
                            f"{worst[2]:.3e}, axis {worst[3].tolist()}")


def test_orientation_error_is_log_of_Rd_RT() -> None:
    """orientation_error(wd, w) = log(R_d R^T) (world frame), compared on matrices and vectors."""
    rng = np.random.default_rng(SEED + 6)
    out = np.full(3, np.nan)
    worst_m = worst_v = 0.0
    for _ in range(500):
        wd = rng.uniform(0.0, math.pi) * _unit_vectors(rng, 1)[0]
        w = rng.uniform(0.0, math.pi) * _unit_vectors(rng, 1)[0]
        orientation_error(wd, w, out)
        E = rodrigues(wd) @ rodrigues(w).T
        worst_m = max(worst_m, float(np.abs(rodrigues(out) - E).max()))
        if math.pi - np.linalg.norm(log(E)) > 1e-2:  # vector unique and well conditioned
            worst_v = max(worst_v, float(np.abs(out - log(E)).max()))
        # Not the body-frame error R^T R_d (they differ unless the rotations commute).
    assert worst_m < TOL and worst_v < TOL, (worst_m, worst_v)


def test_orientation_error_small_world_frame_perturbation() -> None:
    """R_d = exp(d) R with a small world-frame d: the error is d (to second order)."""
    rng = np.random.default_rng(SEED + 7)
    out = np.full(3, np.nan)
    for _ in range(200):
        w = rng.uniform(0.0, 3.0) * _unit_vectors(rng, 1)[0]
        d = 1e-4 * rng.standard_normal(3)
        wd = log(rodrigues(d) @ rodrigues(w))
        orientation_error(wd, w, out)
        np.testing.assert_allclose(out, d, rtol=0, atol=1e-11)
        body = log(rodrigues(w).T @ rodrigues(wd))
        if np.linalg.norm(w) > 0.1 and np.abs(body - d).max() > 1e-8:
            assert np.abs(out - body).max() > 1e-8  # and it is not the body-frame error
        orientation_error(w, w, out)
        np.testing.assert_allclose(out, 0.0, rtol=0, atol=1e-12)
