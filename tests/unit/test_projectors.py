"""P_F, P_P, P_H and the posture term: exactness in Null(J_S), and that each term acts."""

from __future__ import annotations

import numpy as np
import pytest

from handarm.kinematics import models, projectors
from handarm.kinematics.linalg import damped_pinv

THRESHOLD, DAMPING = 5e-3, 1e-2


def random_states(name: str, count: int, seed: int = 7):
    """(model, q, J, qdot_A) at random configurations where no damping acts."""
    model = models.get(name)
    rng = np.random.default_rng(seed)
    found = 0
    while found < count:
        q = rng.uniform(model.threshold[0], model.threshold[1])
        J = model.task_jacobian(q)
        JF = damped_pinv(J[:, model.finger], THRESHOLD, DAMPING)
        JP = damped_pinv(J[:, model.arm], THRESHOLD, DAMPING)
        if JF.damped or JP.damped:
            continue
        e = rng.normal(size=model.m) * 1e-3
        found += 1
        yield model, q, J, 50.0 * J.T @ e, JF.matrix, JP.matrix


@pytest.mark.parametrize("name", ["planar4", "puma-finger", "hand-arm"])
def test_arm_blocking_term_keeps_task_velocity_and_blocks_the_arm(name: str) -> None:
    """P_F (one finger) and P_H (whole hand): J_S qdot_S = J_S qdot_A, arm still."""
    for model, _, J, qA, JF, _ in random_states(name, 50):
        N1 = projectors.arm_blocking_term(J, qA, model.arm, model.finger, JF)
        qS = qA + N1
        assert np.max(np.abs(J @ qS - J @ qA)) < 1e-9
        assert np.max(np.abs(qS[model.arm])) == 0.0  # the arm is blocked exactly
        # The term acts: the finger takes over what the arm did (not a silent no-op).
        arm_task = J[:, model.arm] @ qA[model.arm]
        assert np.linalg.norm(J[:, model.finger] @ N1[model.finger] - arm_task) < 1e-9
        assert np.linalg.norm(N1[model.finger]) > 0.0
        assert np.linalg.norm(qS[model.finger] - qA[model.finger]) > 1e-3 * np.linalg.norm(qA)
        # The matrix form of eq. 15 gives the same term.
        P = projectors.P_F(J, model.arm, model.finger, JF)
        assert np.max(np.abs(P @ qA - N1)) < 1e-12


@pytest.mark.parametrize("name", ["planar4", "puma-finger"])
def test_finger_blocking_term_keeps_task_velocity_and_blocks_the_finger(name: str) -> None:
    for model, _, J, qA, _, JP in random_states(name, 50):
        N2 = projectors.finger_blocking_term(J, qA, model.arm, model.finger, JP)
        qS = qA + N2
        assert np.max(np.abs(J @ qS - J @ qA)) < 1e-9
        assert np.max(np.abs(qS[model.finger])) == 0.0
        assert np.linalg.norm(qS[model.arm] - qA[model.arm]) > 1e-3 * np.linalg.norm(qA)
        P = projectors.P_P(J, model.arm, model.finger, JP)
        assert np.max(np.abs(P @ qA - N2)) < 1e-12


def test_finger_blocking_on_the_whole_hand_leaves_exactly_the_internal_motion() -> None:
    """Sec. 4.6.3: under P_P the residual is [0; -J_Hd qdot_HA] (the report's case 3)."""
    for model, _, J, qA, _, JP in random_states("hand-arm", 30):
        N2 = projectors.finger_blocking_term(J, qA, model.arm, model.finger, JP)
        residual = J @ (qA + N2) - J @ qA
        dist = list(model.layout.distance)
        pose = [r for r in range(model.m) if r not in dist]
        assert np.max(np.abs(residual[pose])) < 1e-9
        expected = -J[np.ix_(dist, model.finger)] @ qA[model.finger]
        assert np.max(np.abs(residual[dist] - expected)) < 1e-9
        assert np.linalg.norm(expected) > 0.0


@pytest.mark.parametrize("name", ["planar4", "puma-finger"])
def test_posture_term_moves_the_finger_in_the_null_space(name: str) -> None:
    rng = np.random.default_rng(3)
    for model, q, J, _, _, JP in random_states(name, 30):
        q_Fd = rng.uniform(model.threshold[0, model.finger], model.threshold[1, model.finger])
        rate = 2.0 * (q_Fd - q[model.finger])
        N3 = projectors.posture_term(J, rate, model.arm, model.finger, JP)
        assert np.max(np.abs(J @ N3)) < 1e-9
        assert np.max(np.abs(N3[model.finger] - rate)) < 1e-15
        assert np.linalg.norm(N3[model.arm]) > 0.0  # the arm compensates


def test_damped_inverse_is_exact_above_the_threshold_and_finite_at_a_singularity() -> None:
    A = np.array([[1.0, 0.0, 0.0], [0.0, 0.5, 0.0]])
    inv = damped_pinv(A, 1e-2, 1e-2)
    assert not inv.damped
    assert np.allclose(inv.matrix, np.linalg.pinv(A), atol=1e-15)
    S = np.array([[1.0, 2.0], [2.0, 4.0]])  # rank 1
    inv = damped_pinv(S, 1e-2, 1e-2)
    assert inv.damped
    assert inv.sigma_min < 1e-12
    assert np.all(np.isfinite(inv.matrix))
    assert np.max(np.abs(inv.matrix)) < 1.0


@pytest.mark.parametrize("name", ["planar4", "puma-finger", "hand-arm"])
def test_compiled_terms_equal_the_explicit_inverse_terms(name: str) -> None:
    """The solver's compiled path (QR, no inverse formed) = the terms built from J^+."""
    rng = np.random.default_rng(11)
    for model, _, J, qA, JF, JP in random_states(name, 30):
        a1, a2, a3 = rng.uniform(0.1, 1.0, size=3)
        rate = rng.normal(size=len(model.finger))
        expected = qA + a1 * projectors.arm_blocking_term(J, qA, model.arm, model.finger, JF)
        expected += a2 * projectors.finger_blocking_term(J, qA, model.arm, model.finger, JP)
        expected += a3 * projectors.posture_term(J, rate, model.arm, model.finger, JP)
        qdot = qA.copy()
        assert projectors.add_null_space_terms(J, qA, model.arm, model.finger, a1, a2, a3,
                                               rate, THRESHOLD, qdot)
        assert np.max(np.abs(qdot - expected)) < 1e-10 * max(1.0, np.max(np.abs(expected)))


def test_compiled_terms_refuse_where_damping_is_needed() -> None:
    model = models.get("puma-finger")
    q = model.q0.copy()
    q[model.finger] = [0.0, 0.0, model.qlim[0, model.finger[2]]]  # nearly straight finger
    J = model.task_jacobian(q)
    qA = J.T @ np.ones(model.m)
    qdot = qA.copy()
    assert not projectors.add_null_space_terms(J, qA, model.arm, model.finger, 1.0, 0.0, 0.0,
                                               np.zeros(3), THRESHOLD, qdot)
    assert np.array_equal(qdot, qA)  # untouched: the caller takes the damped path
