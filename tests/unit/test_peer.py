"""The Pinocchio peer of `handarm bench solver` (deploy/bench/pinocchio_peer.py) against our
kinematics.

The peer tests need the optional `pin` extra and are skipped without it; the tests of the
absent case (lazy import, None, a clear description) always run.
"""

from __future__ import annotations

import subprocess
import sys
from collections.abc import Iterator
from dataclasses import replace
from types import ModuleType

import numpy as np
import pytest

from handarm.deploy.bench import pinocchio_peer
from handarm.kinematics import gains, models, solver
from handarm.kinematics.models import Model, TaskKind
from handarm.kinematics.solver import Reference
from handarm.kinematics.solver_params import SolverParams

ALL = models.names()
SERIAL = ("planar4", "puma560", "salisbury-finger", "puma-finger")
N_CONFIGS = 50
TOL = 1e-9
GRASP_MIN_SIZE = 1e-3  # m: grasp triangles closer than this to degenerate are skipped


@pytest.fixture(scope="module")
def pin() -> ModuleType:
    return pytest.importorskip("pinocchio")


def _grasp_is_degenerate(p: np.ndarray) -> bool:
    """Smallest side or altitude under 1 mm: the object frame (and G) is ill-conditioned."""
    sides = [np.linalg.norm(p[i] - p[(i + 1) % 3]) for i in range(3)]
    area = 0.5 * np.linalg.norm(np.cross(p[1] - p[0], p[2] - p[0]))
    return bool(min(sides) < GRASP_MIN_SIZE or 2.0 * area / max(sides) < GRASP_MIN_SIZE)


def _configs(m: Model, seed: int, count: int = N_CONFIGS) -> Iterator[np.ndarray]:
    """`count` uniform random configurations inside qlim (non-degenerate grasps only)."""
    rng = np.random.default_rng(seed)
    found = 0
    for q in rng.uniform(m.qlim[0], m.qlim[1], size=(20 * count, m.n)):
        if m.kind == TaskKind.GRASP and _grasp_is_degenerate(m.tip_positions(q)):
            continue
        yield q
        found += 1
        if found == count:
            return
    raise AssertionError(f"{m.name}: too few non-degenerate random configurations")


def _peer(name: str) -> Model:
    p = pinocchio_peer.pinocchio_model(name)
    assert p is not None
    return p


# ---------------------------------------------------------------- with Pinocchio


@pytest.mark.parametrize("name", ALL)
def test_peer_has_our_model_data(pin: ModuleType, name: str) -> None:
    ours, theirs = models.get(name), _peer(name)
    assert isinstance(theirs, Model)
    assert (theirs.n, theirs.m, theirs.kind, theirs.layout) == (ours.n, ours.m, ours.kind,
                                                                 ours.layout)
    for field in ("dh", "parent", "pre", "tip_parent", "tip_tool", "qlim", "qdot_max", "q0",
                  "threshold", "arm", "finger"):
        np.testing.assert_array_equal(getattr(theirs, field), getattr(ours, field))
    pm = theirs.pin_model  # type: ignore[attr-defined]
    assert (pm.nq, pm.nv, pm.njoints) == (ours.n, ours.n, ours.n + 1)
    assert pinocchio_peer.pinocchio_model(name) is theirs  # built once


@pytest.mark.parametrize("name", ALL)
def test_peer_task_and_jacobian_match_ours(pin: ModuleType, name: str) -> None:
    ours, theirs = models.get(name), _peer(name)
    d_ours, d_theirs = ours.make_data(), theirs.make_data()
    worst_x = worst_J = 0.0
    for q in _configs(ours, seed=7):
        x, J = (a.copy() for a in ours.kinematics(q, d_ours))
        xp, Jp = theirs.kinematics(q, d_theirs)
        assert xp is d_theirs.x and Jp is d_theirs.J  # the buffers, as the step expects
        assert xp.shape == (ours.m,) and Jp.shape == (ours.m, ours.n)
        # Orientation rows compare as rotations: log(R_peer R_ours^T) ~ 0.
        worst_x = max(worst_x, float(np.abs(ours.task_error(xp, x)).max()))
        worst_J = max(worst_J, float(np.abs(Jp - J).max()))
    assert worst_x < TOL, f"{name}: max |x_peer - x| = {worst_x:.3e}"
    assert worst_J < TOL, f"{name}: max |J_peer - J| = {worst_J:.3e}"


@pytest.mark.parametrize("name", ALL)
def test_peer_tip_positions_match_ours(pin: ModuleType, name: str) -> None:
    ours, theirs = models.get(name), _peer(name)
    for q in _configs(ours, seed=8, count=10):
        assert np.abs(theirs.tip_positions(q) - ours.tip_positions(q)).max() < TOL


@pytest.mark.parametrize("name", SERIAL)
def test_peer_fkine_and_jacob0_match_ours(pin: ModuleType, name: str) -> None:
    ours, theirs = models.get(name), _peer(name)
    for q in _configs(ours, seed=9, count=10):
        assert np.abs(theirs.fkine(q) - ours.fkine(q)).max() < TOL
        assert np.abs(theirs.jacob0(q) - ours.jacob0(q)).max() < TOL


def _all_terms(inputs: gains.GainInputs, state: gains.LatchState,
               ) -> tuple[gains.Alphas, gains.LatchState]:
    return (0.3, 0.7, 0.7), state


@pytest.mark.parametrize("behaviour", ["finger-first", "all-terms"])
@pytest.mark.parametrize("name", ALL)
def test_solver_step_on_the_peer_gives_our_qdot(pin: ModuleType, name: str,
                                                behaviour: str) -> None:
    ours, theirs = models.get(name), _peer(name)
    params = SolverParams() if behaviour == "finger-first" else replace(
        SolverParams(), behaviour=_all_terms)  # type: ignore[arg-type]
    configs = [ours.q0, *_configs(ours, seed=10, count=5)]
    for q in configs:
        x_d = ours.task(q)
        x_d[list(ours.layout.position)] += 1e-3
        ref = Reference(x=x_d)
        qdot, _, diag = solver.step(ours, solver.initial_state(ours), q, ref, None, params,
                                    solver.make_workspace(ours))
        qdot_p, _, diag_p = solver.step(theirs, solver.initial_state(theirs), q, ref, None,
                                        params, solver.make_workspace(theirs))
        err = float(np.abs(qdot_p - qdot).max())
        assert err < TOL, f"{name}: max |qdot_peer - qdot| = {err:.3e} at q = {q.tolist()}"
        assert abs(diag_p.e_norm - diag.e_norm) < TOL
        assert (diag_p.stuck, diag_p.limited, diag_p.damped) == (diag.stuck, diag.limited,
                                                                 diag.damped)


def test_peer_rejects_foreign_buffers(pin: ModuleType) -> None:
    theirs = _peer("puma560")
    with pytest.raises(TypeError, match="PeerData"):
        theirs.kinematics(theirs.q0, models.get("puma560").make_data())


def test_describe_names_pinocchio(pin: ModuleType) -> None:
    assert pinocchio_peer.available()
    assert f"pinocchio {pin.__version__}" in pinocchio_peer.describe()


# ---------------------------------------------------------------- without Pinocchio


def test_without_pinocchio_there_is_no_peer(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setitem(sys.modules, "pinocchio", None)  # `import pinocchio` now fails
    pinocchio_peer._pinocchio.cache_clear()
    try:
        assert not pinocchio_peer.available()
        assert pinocchio_peer.pinocchio_model("puma560") is None
        assert "not installed" in pinocchio_peer.describe() and "[pin]" in pinocchio_peer.describe()
        with pytest.raises(ModuleNotFoundError, match="not installed"):
            pinocchio_peer.to_pinocchio(models.get("puma560"))
    finally:
        pinocchio_peer._pinocchio.cache_clear()


def test_importing_handarm_does_not_import_pinocchio() -> None:
    code = ("import sys, handarm.cli, handarm.deploy.bench.solver_step, "
            "handarm.deploy.bench.pinocchio_peer; "
            "assert 'pinocchio' not in sys.modules, 'pinocchio imported eagerly'")
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          timeout=120)
    assert proc.returncode == 0, proc.stderr
