"""Numerical checks of the robot models (handarm.kinematics.models).

Every Jacobian is compared with central finite differences (h = 1e-6) at >= 100 random
configurations drawn uniformly inside the joint limits (fixed seeds). Orientation rows are
geometric angular velocities, so they are compared with the finite difference of the rotation,
omega ~ log(R(q + h e_j) R(q - h e_j)^T) / (2 h), using the numpy helpers below (written
independently of kinematics/rotations.py).
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from rotation_reference import log, rodrigues, skew

from handarm.kinematics import models
from handarm.kinematics.models import salisbury
from handarm.kinematics.models.base import Model, TaskKind

H = 1e-6  # finite-difference step (rad)
FD_TOL = 1e-6  # absolute tolerance on Jacobian entries
N_CONFIGS = 100
GRASP_MIN_SIZE = 1e-3  # m: skip grasp triangles closer than this to degenerate

ALL = models.names()
SERIAL = ("planar4", "puma560", "salisbury-finger", "puma-finger")
GRASP = ("salisbury-hand", "hand-arm")
WITH_ORIENTATION = tuple(n for n in ALL if models.get(n).layout.orientation)

# Task rows of each serial model as rows of jacob0 ([v; omega], base frame).
JACOB0_ROWS = {
    "planar4": (0, 1),  # x, y of the end effector
    "puma560": (0, 1, 2, 3, 4, 5),  # flange position and orientation
    "salisbury-finger": (0, 1, 2),  # fingertip position
    "puma-finger": (0, 1, 2),  # fingertip position
}

QZ = np.zeros(6)
QN = np.array([0.0, math.pi / 4, -math.pi, 0.0, math.pi / 4, 0.0])


# ---------------------------------------------------------------- independent numpy helpers


def _random_configs(m: Model, count: int, seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return rng.uniform(m.qlim[0], m.qlim[1], size=(count, m.n))


def _grasp_frame(p: np.ndarray) -> np.ndarray:
    """The documented object frame of kinematics/grasp.py, from the three fingertips."""
    u, w = p[1] - p[0], p[2] - p[0]
    ex = u / np.linalg.norm(u)
    nv = np.cross(u, w)
    ez = nv / np.linalg.norm(nv)
    return np.column_stack([ex, np.cross(ez, ex), ez])


def _grasp_is_degenerate(p: np.ndarray) -> bool:
    """True if the grasp triangle is within 1 mm of degenerate.

    Random configurations can put fingertips (nearly) on top of each other or on one line,
    where the object frame is undefined and its derivatives blow up (the central difference's
    h^2 f''' term then exceeds the tolerance: about 3e-6 for a 0.4 mm high triangle). We skip
    configurations whose smallest side or smallest altitude (2 area / longest side) is under
    1 mm, and draw more, so every test still sees N_CONFIGS good ones.
    """
    sides = [np.linalg.norm(p[i] - p[(i + 1) % 3]) for i in range(3)]
    area = 0.5 * np.linalg.norm(np.cross(p[1] - p[0], p[2] - p[0]))
    return min(sides) < GRASP_MIN_SIZE or 2.0 * area / max(sides) < GRASP_MIN_SIZE


def _test_configs(m: Model, seed: int, count: int = N_CONFIGS) -> list[np.ndarray]:
    """`count` uniform random configurations inside qlim (non-degenerate grasps only)."""
    out: list[np.ndarray] = []
    for q in _random_configs(m, 20 * count, seed):
        if m.kind == TaskKind.GRASP and _grasp_is_degenerate(m.tip_positions(q)):
            continue
        out.append(q)
        if len(out) == count:
            return out
    raise AssertionError(f"{m.name}: too few non-degenerate random configurations")


def _near_start_configs(m: Model, seed: int, count: int = N_CONFIGS) -> list[np.ndarray]:
    """q0 plus 0.01 rad Gaussian noise, clipped to qlim: where the solver starts from.

    At the hand's start posture the object frame is exactly a half turn (R = diag(-1, -1, 1)
    in the palm frame), so these configurations probe rotation angles near pi.
    """
    rng = np.random.default_rng(seed)
    qs = m.q0 + 0.01 * rng.standard_normal((count, m.n))
    return list(np.clip(qs, m.qlim[0], m.qlim[1]))


def _configs(m: Model, where: str, seed: int) -> list[np.ndarray]:
    return _test_configs(m, seed) if where == "random" else _near_start_configs(m, seed)


def _true_rotation(m: Model, q: np.ndarray) -> np.ndarray:
    """The rotation the orientation rows describe, computed without rotation vectors."""
    if m.kind == TaskKind.GRASP:
        return _grasp_frame(m.tip_positions(q))
    return m.fkine(q)[:3, :3]


def _task_rotation(m: Model, q: np.ndarray) -> np.ndarray:
    o = list(m.layout.orientation)
    return rodrigues(m.task(q)[o])


def _fd_angular(rotation: object, q: np.ndarray) -> np.ndarray:
    """3 x n: column j = log(R(q + h e_j) R(q - h e_j)^T) / (2 h)."""
    n = len(q)
    J = np.empty((3, n))
    for j in range(n):
        e = np.zeros(n)
        e[j] = H
        J[:, j] = log(rotation(q + e) @ rotation(q - e).T) / (2.0 * H)  # type: ignore[operator]
    return J


def _fd(f: object, q: np.ndarray) -> np.ndarray:
    """Central differences of a vector function: (f(q + h e_j) - f(q - h e_j)) / (2 h)."""
    cols = []
    for j in range(len(q)):
        e = np.zeros(len(q))
        e[j] = H
        cols.append((np.asarray(f(q + e)) - np.asarray(f(q - e))) / (2.0 * H))  # type: ignore[operator]
    return np.column_stack(cols)


def _worst(errors: list[tuple[float, np.ndarray]]) -> tuple[float, np.ndarray]:
    return max(errors, key=lambda t: t[0])


# ---------------------------------------------------------------- 1. task Jacobian vs FD


@pytest.mark.parametrize("name", ALL)
def test_task_jacobian_position_and_distance_rows_match_fd(name: str) -> None:
    m = models.get(name)
    rows = list(m.layout.position) + list(m.layout.distance)
    assert rows, "every model has position rows"
    errors = []
    for q in _test_configs(m, seed=1):
        J = m.task_jacobian(q)
        assert J.shape == (m.m, m.n)
        Jfd = _fd(m.task, q)
        errors.append((float(np.abs(J[rows] - Jfd[rows]).max()), q))
    err, q = _worst(errors)
    assert err < FD_TOL, f"{name}: max |J - J_fd| = {err:.3e} at q = {q.tolist()}"


@pytest.mark.parametrize("where", ["random", "near-q0"])
@pytest.mark.parametrize("name", WITH_ORIENTATION)
def test_task_jacobian_orientation_rows_match_fd_of_task_rotation(name: str, where: str) -> None:
    """Orientation rows vs FD of R = exp(task orientation rows), the brief's definition."""
    m = models.get(name)
    o = list(m.layout.orientation)
    errors = []
    for q in _configs(m, where, seed=2):
        J = m.task_jacobian(q)[o]
        Jfd = _fd_angular(lambda qq: _task_rotation(m, qq), q)
        errors.append((float(np.abs(J - Jfd).max()), q))
    err, q = _worst(errors)
    angle = float(np.linalg.norm(m.task(q)[o]))
    assert err < FD_TOL, (f"{name}: max |J_omega - J_fd| = {err:.3e} at q = {q.tolist()} "
                          f"(task rotation angle pi - {math.pi - angle:.3e})")


@pytest.mark.parametrize("name", WITH_ORIENTATION)
def test_task_jacobian_orientation_rows_match_fd_of_true_frame(name: str) -> None:
    """Same, with R from fkine (serial) or from the fingertips (grasp): no rotation vectors."""
    m = models.get(name)
    o = list(m.layout.orientation)
    errors = []
    for q in _test_configs(m, seed=2):
        J = m.task_jacobian(q)[o]
        Jfd = _fd_angular(lambda qq: _true_rotation(m, qq), q)
        errors.append((float(np.abs(J - Jfd).max()), q))
    err, q = _worst(errors)
    assert err < FD_TOL, f"{name}: max |J_omega - J_fd| = {err:.3e} at q = {q.tolist()}"


@pytest.mark.parametrize("where", ["random", "near-q0"])
@pytest.mark.parametrize("name", WITH_ORIENTATION)
def test_task_orientation_rows_encode_the_frame(name: str, where: str) -> None:
    """exp(orientation rows of task(q)) is the end-effector / object rotation, to 1e-9."""
    m = models.get(name)
    o = list(m.layout.orientation)
    errors = []
    for q in _configs(m, where, seed=3):
        w = m.task(q)[o]
        assert np.linalg.norm(w) <= math.pi + 1e-12
        errors.append((float(np.abs(rodrigues(w) - _true_rotation(m, q)).max()), q))
    err, q = _worst(errors)
    angle = float(np.linalg.norm(m.task(q)[o]))
    assert err < 1e-9, (f"{name}: max |exp(w) - R| = {err:.3e} at q = {q.tolist()} "
                        f"(angle pi - {math.pi - angle:.3e})")


# ---------------------------------------------------------------- 2. serial chains


def test_serial_models_are_the_expected_ones() -> None:
    assert tuple(n for n in ALL if models.get(n).is_serial) == SERIAL
    for name in GRASP:
        m = models.get(name)
        with pytest.raises(TypeError):
            m.fkine(m.q0)
        with pytest.raises(TypeError):
            m.jacob0(m.q0)


@pytest.mark.parametrize("name", SERIAL)
def test_jacob0_matches_fd_of_fkine(name: str) -> None:
    m = models.get(name)
    errors = []
    for q in _test_configs(m, seed=4):
        J = m.jacob0(q)
        assert J.shape == (6, m.n)
        Jv = _fd(lambda qq: m.fkine(qq)[:3, 3], q)
        Jw = _fd_angular(lambda qq: m.fkine(qq)[:3, :3], q)
        errors.append((float(np.abs(J - np.vstack([Jv, Jw])).max()), q))
    err, q = _worst(errors)
    assert err < FD_TOL, f"{name}: max |jacob0 - J_fd| = {err:.3e} at q = {q.tolist()}"


@pytest.mark.parametrize("name", SERIAL)
def test_task_is_rows_of_fkine_and_jacob0(name: str) -> None:
    m = models.get(name)
    rows = list(JACOB0_ROWS[name])
    assert len(rows) == m.m
    for q in _test_configs(m, seed=5):
        T = m.fkine(q)
        np.testing.assert_allclose(T[3], [0, 0, 0, 1], atol=0)
        np.testing.assert_allclose(T[:3, :3] @ T[:3, :3].T, np.eye(3), atol=1e-12)
        np.testing.assert_allclose(m.task_jacobian(q), m.jacob0(q)[rows], rtol=0, atol=1e-12)
        x = m.task(q)
        pos = list(m.layout.position)
        np.testing.assert_allclose(x[pos], T[:3, 3][rows[:len(pos)]], rtol=0, atol=1e-12)
        np.testing.assert_allclose(m.tip_positions(q)[0], T[:3, 3], rtol=0, atol=1e-12)


# ---------------------------------------------------------------- 3. Puma 560 named poses


@pytest.mark.parametrize(("q", "tool"), [(QZ, (0.4521, -0.1500, 1.1036)),
                                         (QN, (0.5963, -0.1501, 0.6575))], ids=["qz", "qn"])
def test_puma560_tool_point_at_named_poses(q: np.ndarray, tool: tuple[float, ...]) -> None:
    """The Robotics Toolbox model's tool points (pedestal in, d1 = 0.6718 m), within 0.1 mm."""
    m = models.get("puma560")
    p = m.fkine(q)[:3, 3]
    assert np.abs(p - np.array(tool)).max() < 1e-4, p
    np.testing.assert_allclose(m.task(q)[:3], p, rtol=0, atol=1e-12)


def test_puma560_start_posture_is_qn() -> None:
    np.testing.assert_allclose(models.get("puma560").q0, QN, rtol=0, atol=1e-15)


# ---------------------------------------------------------------- 4. planar4 reach


def test_planar4_surface_is_out_of_reach_from_the_start_posture() -> None:
    """With the arm at q0[arm], no finger posture inside the limits reaches x > 0.9 m."""
    m = models.get("planar4")
    arm, finger = m.arm, m.finger
    assert len(finger) == 2
    x0 = m.task(m.q0)[0]
    assert x0 < 1.05
    lo, hi = m.qlim[0, finger], m.qlim[1, finger]
    grids = [np.linspace(lo[i], hi[i], 161) for i in range(2)]
    q = m.q0.copy()
    xmax = -np.inf
    for a in grids[0]:
        for b in grids[1]:
            q[finger[0]], q[finger[1]] = a, b
            xmax = max(xmax, m.task(q)[0])
    assert x0 <= xmax
    # Between grid nodes x can exceed the node maximum by at most L_k * step_k / 2 per joint,
    # L_k = the distance from joint k to the tip (<= sum of the distal link lengths, dh[:, 1]).
    a_len = m.dh[finger, 1]
    lip = np.array([a_len.sum(), a_len[1]])
    steps = np.array([g[1] - g[0] for g in grids])
    bound = xmax + float(lip @ steps) / 2.0
    assert bound < 0.9, f"finger reaches x = {xmax:.4f} m (bound {bound:.4f} m)"
    np.testing.assert_array_equal(m.q0[arm], [0.6, -1.6])  # the posture the claim is about


# ---------------------------------------------------------------- 5. grasp / hand-arm structure


@pytest.mark.parametrize("name", GRASP)
def test_grasp_task_layout(name: str) -> None:
    m = models.get(name)
    assert m.kind == TaskKind.GRASP
    assert m.task_names == ("ox", "oy", "oz", "orx", "ory", "orz", "d12", "d23", "d31")
    assert m.layout.position == (0, 1, 2)
    assert m.layout.orientation == (3, 4, 5)
    assert m.layout.distance == (6, 7, 8)
    assert m.m == 9


@pytest.mark.parametrize("name", GRASP)
def test_grasp_task_is_centroid_and_distances(name: str) -> None:
    m = models.get(name)
    for q in _test_configs(m, seed=6):
        p = m.tip_positions(q)
        x = m.task(q)
        np.testing.assert_allclose(x[:3], p.mean(axis=0), rtol=0, atol=1e-12)
        d = [np.linalg.norm(p[0] - p[1]), np.linalg.norm(p[1] - p[2]),
             np.linalg.norm(p[2] - p[0])]
        np.testing.assert_allclose(x[6:9], d, rtol=0, atol=1e-12)


def test_hand_arm_distance_rows_of_arm_columns_are_zero() -> None:
    m = models.get("hand-arm")
    arm = m.arm
    worst = 0.0
    for q in _test_configs(m, seed=7):
        J = m.task_jacobian(q)
        worst = max(worst, float(np.abs(J[6:9][:, arm]).max()))
        assert np.abs(J[6:9][:, m.finger]).max() > 1e-3  # the hand does change the distances
    assert worst < 1e-9, worst


def _palm(q_arm: np.ndarray) -> np.ndarray:
    """Palm frame H of the hand-arm model: Puma flange, then the palm offset."""
    return models.get("puma560").fkine(q_arm) @ salisbury.PALM_OFFSET


def test_hand_arm_hand_block_is_the_hand_jacobian_in_the_base_frame() -> None:
    """Tips and hand columns of hand-arm = salisbury-hand's, rotated by the palm frame."""
    m, hand = models.get("hand-arm"), models.get("salisbury-hand")
    configs = [np.concatenate([np.zeros(6), hand.q0]), *_test_configs(m, seed=8)]
    for q in configs:
        qa, qh = q[m.arm], q[m.finger]
        T = _palm(qa)
        R = T[:3, :3]
        ph = hand.tip_positions(qh)
        np.testing.assert_allclose(m.tip_positions(q), ph @ R.T + T[:3, 3], rtol=0, atol=1e-12)
        J, Jh = m.task_jacobian(q)[:, m.finger], hand.task_jacobian(qh)
        np.testing.assert_allclose(J[0:3], R @ Jh[0:3], rtol=0, atol=1e-12)
        np.testing.assert_allclose(J[3:6], R @ Jh[3:6], rtol=0, atol=1e-10)
        np.testing.assert_allclose(J[6:9], Jh[6:9], rtol=0, atol=1e-12)
        np.testing.assert_allclose(m.task(q)[6:9], hand.task(qh)[6:9], rtol=0, atol=1e-12)


def test_hand_arm_arm_block_moves_the_object_rigidly() -> None:
    """Arm columns: object velocity = flange twist carried to the centroid, [J_Pf; 0]."""
    m, puma = models.get("hand-arm"), models.get("puma560")
    for q in _test_configs(m, seed=9):
        qa = q[m.arm]
        Jp = puma.jacob0(qa)
        r = m.task(q)[:3] - puma.fkine(qa)[:3, 3]  # flange -> object centroid
        J = m.task_jacobian(q)[:, m.arm]
        np.testing.assert_allclose(J[0:3], Jp[:3] - skew(r) @ Jp[3:], rtol=0, atol=1e-10)
        np.testing.assert_allclose(J[3:6], Jp[3:], rtol=0, atol=1e-10)


# ---------------------------------------------------------------- 6. model data sanity


@pytest.mark.parametrize("name", ALL)
def test_model_data_sanity(name: str) -> None:
    m = models.get(name)
    n = m.n
    assert m.qlim.shape == (2, n) and m.threshold.shape == (2, n)
    assert m.qdot_max.shape == (n,) and m.q0.shape == (n,)
    assert np.all(np.isfinite(m.qlim)) and np.all(np.isfinite(m.threshold))
    assert np.all(m.qlim[0] < m.qlim[1])
    assert np.all(m.threshold[0] < m.threshold[1])
    assert np.all(m.qlim[0] <= m.threshold[0]) and np.all(m.threshold[1] <= m.qlim[1])
    assert np.all(m.qlim[0] <= m.q0) and np.all(m.q0 <= m.qlim[1])
    f = m.finger
    assert np.all(m.threshold[0, f] <= m.q0[f]) and np.all(m.q0[f] <= m.threshold[1, f])
    assert np.all(m.qdot_max > 0) and np.all(np.isfinite(m.qdot_max))
    assert m.qddot_max.shape == (n,) and np.all(m.qddot_max > 0)
    assert np.all(np.isfinite(m.qddot_max))
    assert len(m.task_names) == m.m == m.layout.dim
    assert m.task(m.q0).shape == (m.m,)


@pytest.mark.parametrize("name", ALL)
def test_joint_order_arm_then_fingers_proximal_to_distal(name: str) -> None:
    m = models.get(name)
    na = len(m.arm)
    np.testing.assert_array_equal(m.arm, np.arange(na))
    np.testing.assert_array_equal(m.finger, np.arange(na, m.n))
    if m.fingers:
        np.testing.assert_array_equal(np.concatenate(m.fingers), m.finger)
    else:
        assert len(m.finger) == 0
    for i, j in enumerate(m.arm):
        assert m.parent[j] == (-1 if i == 0 else m.arm[i - 1])
    base = int(m.arm[-1]) if na else -1
    for f in m.fingers:
        assert len(f) > 0
        assert np.all(np.diff(f) == 1)  # proximal to distal
        assert m.parent[f[0]] == base  # every finger hangs from the arm's last link (or base)
        for i in range(1, len(f)):
            assert m.parent[f[i]] == f[i - 1]
    assert len(m.tip_parent) == max(1, len(m.fingers))
    if m.fingers:
        np.testing.assert_array_equal(m.tip_parent, [f[-1] for f in m.fingers])


def test_acceleration_limits_are_the_plant_data_s() -> None:
    """qddot_max = (tau_max - the worst gravity torque) / I from the emulated plant's tables:
    the kinematics models hold the derived numbers, the plant the sources."""
    from handarm.servo_emulator import plant

    gravity = np.zeros(6)
    rng = np.random.default_rng(3)
    puma = models.get("puma560")
    for q in rng.uniform(puma.qlim[0], puma.qlim[1], size=(4000, 6)):
        gravity = np.maximum(gravity, np.abs(plant.puma_gravity(q)))
    expected = (np.array(plant.PUMA_TAU_MAX) - gravity) / np.array(plant.PUMA_INERTIA)
    np.testing.assert_allclose(puma.qddot_max, expected, rtol=0.02)
    finger = models.get("salisbury-finger")
    np.testing.assert_allclose(finger.qddot_max,
                               np.array(plant.FINGER_TAU_MAX) / np.array(plant.FINGER_INERTIA),
                               rtol=0.01)


@pytest.mark.parametrize("name", ["puma560", "puma-finger", "hand-arm"])
def test_puma_models_name_their_wrist(name: str) -> None:
    m = models.get(name)
    np.testing.assert_array_equal(m.wrist, [3, 4, 5])
    assert [m.joint_names[j] for j in m.wrist] == ["puma4", "puma5", "puma6"]


def test_a_wrist_outside_the_arm_is_refused() -> None:
    m = models.get("salisbury-finger")
    with pytest.raises(ValueError, match="wrist joints must be arm joints"):
        dataclasses.replace(m, wrist=np.array([0]))


ARRAYS = ("dh", "parent", "pre", "tip_parent", "tip_tool", "qlim", "qdot_max", "qddot_max",
          "q0", "threshold", "arm", "finger", "wrist", "ancestor")


@pytest.mark.parametrize("name", ALL)
def test_models_are_immutable(name: str) -> None:
    m = models.get(name)
    assert models.get(name) is m
    with pytest.raises(ValueError):
        m.qlim[0, 0] = 0.0
    for attr in ARRAYS:
        a = getattr(m, attr)
        if a.size:
            with pytest.raises(ValueError):
                a.flat[0] = a.flat[0]
    for f in m.fingers:
        with pytest.raises(ValueError):
            f[0] = 0
    with pytest.raises(dataclasses.FrozenInstanceError):
        m.qlim = np.zeros((2, m.n))  # type: ignore[misc]
    with pytest.raises(ValueError):
        m.task(np.zeros(m.n + 1))
