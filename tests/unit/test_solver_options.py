"""The solver's options after sec. 7 (issue 22): the wrist-in-hand partition and lambda as a
matrix; each keeps the projectors' property, and each bad value is an error."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from handarm import config
from handarm.kinematics import gains, models, solver
from handarm.kinematics.solver import Reference
from handarm.kinematics.solver_params import SolverParams

FREE = SolverParams(velocity_limits=False)
ALL_TERMS = gains.Constant((0.3, 0.7, 0.7))  # P_F, P_P and the posture term at once


def _step(model_name: str, params: SolverParams, delta: float = 1e-3,
          ) -> tuple[np.ndarray, solver.Workspace, solver.Diagnostics]:
    """One step from a perturbed start posture towards a target `delta` away on every
    position row; returns qdot, the workspace (J and qdot_A in it) and the diagnostics."""
    m = models.get(model_name)
    q = m.q0 + np.random.default_rng(7).uniform(-0.05, 0.05, m.n)
    x_d = m.task(q)
    x_d[list(m.layout.position)] += delta
    ws = solver.make_workspace(m)
    qdot, _, diag = solver.step(m, solver.initial_state(m), q, Reference(x=x_d), None, params,
                                ws)
    return qdot, ws, diag


def _task_velocity_change(name: str, params: SolverParams) -> np.ndarray:
    """J (qdot_S - qdot_A): what the null-space terms do to the task velocity."""
    qdot, ws, diag = _step(name, params)
    assert not diag.damped and ws.partition == params.partition
    assert np.linalg.norm(qdot - ws.qdot_A) > 0.1 * np.linalg.norm(ws.qdot_A)  # terms acted
    return ws.J @ (qdot - ws.qdot_A)


@pytest.mark.parametrize("name", ["puma-finger", "hand-arm"])
def test_wrist_in_hand_keeps_the_task_velocity(name: str) -> None:
    """P_F on [J_wrist  J_H] is exact; P_P and the posture term are the standard partition's,
    exact for puma-finger, and for hand-arm off in the distance rows by what the standard
    partition's P_P leaves (the report's case 3), to the same 1e-9."""
    for behaviour in ("finger-only", ALL_TERMS):
        wrist = _task_velocity_change(name, replace(FREE, behaviour=behaviour,
                                                    partition="wrist-in-hand"))
        standard = _task_velocity_change(name, replace(FREE, behaviour=behaviour))
        if name == "puma-finger" or behaviour == "finger-only":
            assert np.max(np.abs(wrist)) < 1e-9 and np.max(np.abs(standard)) < 1e-9
        else:
            assert np.max(np.abs(wrist[:6])) < 1e-9 and np.max(np.abs(wrist[6:])) > 1e-4
            np.testing.assert_allclose(wrist, standard, rtol=0, atol=1e-9)


@pytest.mark.parametrize("name", ["puma-finger", "hand-arm"])
def test_wrist_in_hand_p_f_blocks_joints_1_to_3_and_moves_the_wrist(name: str) -> None:
    standard = _step(name, replace(FREE, behaviour="finger-only"))[0]
    qdot = _step(name, replace(FREE, behaviour="finger-only", partition="wrist-in-hand"))[0]
    assert np.max(np.abs(standard[:6])) < 1e-12  # P_F blocks the whole Puma
    assert np.max(np.abs(qdot[:3])) < 1e-12  # joints 1-3 alone
    assert np.linalg.norm(qdot[3:6]) > 0.2 * np.linalg.norm(qdot[6:])
    blocked, moving = solver.arm_blocking_split(models.get(name), "wrist-in-hand")
    np.testing.assert_array_equal(blocked, [0, 1, 2])
    np.testing.assert_array_equal(moving, np.arange(3, models.get(name).n))


def test_a_workspace_follows_its_params_partition_back_and_forth() -> None:
    m = models.get("puma-finger")
    ws = solver.make_workspace(m)
    x_d = m.task(m.q0) + np.array([0.0, 1e-3, 0.0])
    state = solver.initial_state(m)
    for partition, arm_still in (("wrist-in-hand", 3), ("standard", 6), ("wrist-in-hand", 3)):
        params = replace(FREE, behaviour="finger-only", partition=partition)
        qdot, _, _ = solver.step(m, state, m.q0, Reference(x=x_d), None, params, ws)
        assert np.max(np.abs(qdot[:arm_still])) < 1e-12
        assert np.all(np.abs(qdot[arm_still:6]) > 1e-6)  # the wrist moves when in the hand


@pytest.mark.parametrize(("name", "missing"), [("planar4", "no wrist"),
                                               ("salisbury-hand", "no wrist"),
                                               ("puma560", "no hand")])
def test_wrist_in_hand_on_a_model_without_wrist_and_hand_is_an_error(name: str,
                                                                     missing: str) -> None:
    m = models.get(name)
    params = replace(FREE, partition="wrist-in-hand")
    with pytest.raises(ValueError, match=f"partition wrist-in-hand needs .*{missing}"):
        solver.step(m, solver.initial_state(m), m.q0, Reference(x=m.task(m.q0)), None, params)


def test_an_unknown_partition_is_an_error() -> None:
    with pytest.raises(config.ConfigError, match="partition must be one of"):
        config.load(overrides=["solver.partition=wrist-in-arm"])
    with pytest.raises(ValueError, match="unknown partition 'x'"):
        solver.arm_blocking_split(models.get("hand-arm"), "x")


def _task_stiffness(m: models.Model, params: SolverParams) -> np.ndarray:
    K = np.full(m.m, params.K_E)
    K[list(m.layout.orientation)] *= params.orientation_length_m**2
    return K


@pytest.mark.parametrize("name", ["puma560", "puma-finger", "hand-arm"])
def test_diagonal_lambda_is_eq_11_with_the_jacobi_weights_as_s(name: str) -> None:
    m = models.get(name)
    q = m.q0 + np.random.default_rng(7).uniform(-0.05, 0.05, m.n)
    J = m.task_jacobian(q)
    weights = 1.0 / np.einsum("rj,r,rj->j", J, _task_stiffness(m, FREE), J)
    diagonal = _step(name, replace(FREE, behaviour="basic", lambda_matrix="diagonal"))
    with_s = _step(name, replace(FREE, behaviour="basic", S=tuple(weights)))
    np.testing.assert_allclose(diagonal[0], with_s[0], rtol=1e-12, atol=1e-15)
    assert diagonal[2].lam == pytest.approx(with_s[2].lam, rel=1e-12)


@pytest.mark.parametrize("name", ["puma560", "hand-arm"])
def test_full_lambda_is_the_capped_line_search_along_the_matrix_direction(name: str) -> None:
    """qdot_A = lambda_n Lambda_n J^T K e, Lambda_n = (J^T K J + delta^2 I)^-1, lambda_n =
    min(eq. 11 along it, 1 / (T mu_max)): numpy's solve and eigvalsh against the kernel; no
    task mode overshoots (every eigenvalue of T lambda K^1/2 J Lambda J^T K^1/2 in (0, 1])."""
    params = replace(FREE, behaviour="basic", lambda_matrix="full")
    qdot, ws, diag = _step(name, params)
    m = models.get(name)
    J, K = ws.J, _task_stiffness(m, params)
    Lam = np.linalg.inv(J.T @ (K[:, None] * J) + params.lambda_damping**2 * np.eye(m.n))
    d = Lam @ (J.T @ (K * diag.e))
    eq11 = float(d @ (J.T @ (K * diag.e))) / (params.dt * float((J @ d) @ (K * (J @ d))))
    M = np.sqrt(K)[:, None] * (J @ Lam @ J.T) * np.sqrt(K)[None, :]
    mu = np.linalg.eigvalsh(M)
    assert diag.lam == pytest.approx(min(eq11, 1.0 / (params.dt * mu.max())), rel=1e-9)
    np.testing.assert_allclose(qdot, diag.lam * d, rtol=1e-8, atol=1e-12)
    modes = params.dt * diag.lam * mu
    assert modes.max() == pytest.approx(1.0, rel=1e-9) and modes.min() > 0.5  # all comparable
    scalar = _step(name, replace(FREE, behaviour="basic"))[2]  # at the same q: the same J
    spread = np.linalg.eigvalsh(np.sqrt(K)[:, None] * (J @ J.T) * np.sqrt(K)[None, :])
    assert params.dt * scalar.lam * spread.min() < 0.05  # the scalar gain's slowest mode


@pytest.mark.parametrize("lambda_matrix", ["diagonal", "full"])
@pytest.mark.parametrize("partition", ["standard", "wrist-in-hand"])
def test_lambda_matrices_keep_the_task_velocity(lambda_matrix: str, partition: str) -> None:
    params = replace(FREE, behaviour=ALL_TERMS, lambda_matrix=lambda_matrix,
                     partition=partition)
    assert np.max(np.abs(_task_velocity_change("puma-finger", params))) < 1e-9


@pytest.mark.parametrize(("override", "message"), [
    (["solver.lambda_matrix=tensor"], "lambda_matrix must be one of"),
    (["solver.lambda_matrix=full", "solver.lambda_mode=fixed"],
     "lambda_matrix full needs lambda_mode adaptive"),
    (["solver.lambda_matrix=diagonal", "solver.S=[1, 1, 1, 1]"], "leave S unset"),
    (["solver.lambda_matrix=full", "solver.lambda_damping=0"], "lambda_damping must be > 0"),
])
def test_bad_lambda_matrix_settings_are_errors(override: list[str], message: str) -> None:
    with pytest.raises(config.ConfigError, match=message):
        config.load(overrides=override)
