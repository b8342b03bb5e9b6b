"""solver.step (compiled, on a workspace) against the plain numpy step of solver_reference.py.

Random steps on every model and every lambda mode and behaviour: far and near targets, near
singular configurations (the damped inverses), joint limits (clipping), latched states, force
rows, eq. 19's q_Fd; then closed loops, where each step is compared on the state the compiled
solver reached. Agreement to 1e-12 of the step's size. A model whose kinematics is a Python
method takes the step's other path: the same bits.
"""

from __future__ import annotations

import dataclasses
from dataclasses import replace

import numpy as np
import pytest
from solver_reference import reference_step
from test_solver import stretched_two_link

from handarm.kinematics import gains, models, solver
from handarm.kinematics.linalg import largest_eigenvalue
from handarm.kinematics.models import Model, ModelData, TaskKind
from handarm.kinematics.solver import Diagnostics, Reference, SolverState
from handarm.kinematics.solver_params import SolverParams

TOL = 1e-12


def _all_terms(inputs: gains.GainInputs, state: gains.LatchState,
               ) -> tuple[gains.Alphas, gains.LatchState]:
    return (0.3, 0.7, 0.7), state


VARIANTS = {
    "default": SolverParams(),
    "all-terms": replace(SolverParams(), behaviour=_all_terms),
    "basic": SolverParams(behaviour="basic"),
    "arm-only": SolverParams(behaviour="arm-only"),
    "finger-only": SolverParams(behaviour="finger-only"),
    "fixed": SolverParams(lambda_mode="fixed"),
    "feedforward": SolverParams(lambda_mode="feedforward"),
    "uncapped": SolverParams(step_cap=0.0, velocity_limits=False),
    "weighted": SolverParams(step_cap=1.5, S=None, K_E=3.0, orientation_length_m=0.2),
}


def assert_close(a: np.ndarray | float, b: np.ndarray | float, what: str) -> None:
    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    scale = max(1.0, float(np.max(np.abs(b), initial=0.0)))
    err = float(np.max(np.abs(a - b), initial=0.0))
    assert err <= TOL * scale, f"{what}: {err:.3e} (scale {scale:.3e})"


def assert_same_step(fast: tuple[np.ndarray, SolverState, Diagnostics],
                     oracle: tuple[np.ndarray, SolverState, Diagnostics]) -> None:
    (qdot, state, diag), (qdot_r, state_r, diag_r) = fast, oracle
    assert_close(qdot, qdot_r, "qdot")
    for name in ("x", "e", "x_ref", "e_norm", "alpha", "lam", "velocity_scale"):
        assert_close(getattr(diag, name), getattr(diag_r, name), name)
    for name in ("latched", "stuck", "damped", "limited"):
        assert getattr(diag, name) == getattr(diag_r, name), name
    assert (state.segment, state.stuck_steps) == (state_r.segment, state_r.stuck_steps)
    assert state.latch.latched == state_r.latch.latched
    assert_close(state.latch.alpha1, state_r.latch.alpha1, "alpha1")
    assert_close(state.force_integral, state_r.force_integral, "force integral")
    assert (state.escape is None) == (state_r.escape is None)
    if state.escape is not None:
        assert_close(state.escape, state_r.escape, "escape")


def random_step(model: Model, params: SolverParams, rng: np.random.Generator,
                ) -> tuple[SolverState, np.ndarray, Reference, np.ndarray | None]:
    q = rng.uniform(model.qlim[0], model.qlim[1])
    x_d = model.task(q) + rng.normal(size=model.m) * 10 ** rng.uniform(-5, -1)
    ref: dict = {"segment": int(rng.integers(2))}
    if params.lambda_mode == "feedforward" and rng.uniform() < 0.8:
        ref["xdot"] = rng.normal(size=model.m) * 0.05
    if len(model.finger) and rng.uniform() < 0.2:
        ref["q_finger"] = rng.uniform(model.qlim[0], model.qlim[1])[model.finger]
    state = SolverState(latch=gains.LatchState(bool(rng.integers(2)), rng.uniform()),
                        segment=int(rng.integers(2)), force_integral=np.zeros(model.m))
    measured = None
    if model.kind is TaskKind.POINT and rng.uniform() < 0.3:
        axes = np.zeros(model.m, dtype=bool)
        axes[rng.integers(model.m)] = True
        ref.update(force=np.where(axes, -rng.uniform(0.0, 20.0), 0.0), force_axes=axes)
        measured = rng.normal(size=model.m) * 5.0
        state = state._replace(force_integral=rng.normal(size=model.m) * 1e-3)
    return state, q, Reference(x=x_d, **ref), measured


@pytest.mark.parametrize("variant", list(VARIANTS))
@pytest.mark.parametrize("name", models.names())
def test_random_steps_match_the_numpy_step(name: str, variant: str) -> None:
    model, params = models.get(name), VARIANTS[variant]
    rng = np.random.default_rng([models.names().index(name), list(VARIANTS).index(variant)])
    ws = solver.make_workspace(model)
    for _ in range(40):
        state, q, ref, measured = random_step(model, params, rng)
        assert_same_step(solver.step(model, state, q, ref, measured, params, ws),
                         reference_step(model, state, q, ref, measured, params))


@pytest.mark.parametrize("variant", ["default", "all-terms", "feedforward"])
@pytest.mark.parametrize("name", ["planar4", "puma-finger", "hand-arm"])
def test_closed_loop_steps_match_the_numpy_step(name: str, variant: str) -> None:
    """Along a moving target, through the latch handover; every step from the same state."""
    model, params = models.get(name), VARIANTS[variant]
    ws = solver.make_workspace(model)
    q, state = model.q0.copy(), solver.initial_state(model)
    x0 = model.task(q)
    direction = np.zeros(model.m)
    direction[list(model.layout.position)] = 1.0 / np.sqrt(len(model.layout.position))
    for k in range(600):
        t = (k + 1) * params.dt
        ref = Reference(x=x0 + 0.1 * t * direction, xdot=0.1 * direction)
        fast = solver.step(model, state, q, ref, None, params, ws)
        assert_same_step(fast, reference_step(model, state, q, ref, None, params))
        qdot, state, _ = fast
        q = q + params.dt * qdot


def test_stuck_steps_match_the_numpy_step() -> None:
    model, params = stretched_two_link(), SolverParams(behaviour="basic")
    ws = solver.make_workspace(model)
    q, state = np.zeros(2), solver.initial_state(model)
    ref = Reference(x=np.array([1.5, 0.0]))
    stuck = 0
    for _ in range(300):
        fast = solver.step(model, state, q, ref, None, params, ws)
        assert_same_step(fast, reference_step(model, state, q, ref, None, params))
        qdot, state, diag = fast
        stuck += diag.stuck
        q = q + params.dt * qdot
    assert stuck >= 1


class PythonKinematics(Model):
    """A model whose kinematics is a Python method (as the Pinocchio peer's)."""

    def kinematics(self, q: np.ndarray, data: ModelData) -> tuple[np.ndarray, np.ndarray]:
        return Model.kinematics(self, q, data)


@pytest.mark.parametrize("name", models.names())
def test_a_python_kinematics_takes_the_other_path_to_the_same_bits(name: str) -> None:
    model = models.get(name)
    other = PythonKinematics(**{f.name: getattr(model, f.name)
                                for f in dataclasses.fields(Model) if f.init})
    ws, ws_other = solver.make_workspace(model), solver.make_workspace(other)
    assert ws.fused and not ws_other.fused
    rng = np.random.default_rng(5)
    for variant in ("default", "all-terms"):
        params = VARIANTS[variant]
        for _ in range(20):
            state, q, ref, measured = random_step(model, params, rng)
            qdot, new, diag = solver.step(model, state, q, ref, measured, params, ws)
            qdot_o, new_o, diag_o = solver.step(other, state, q, ref, measured, params, ws_other)
            for a, b in [(qdot, qdot_o), (diag.x, diag_o.x), (diag.e, diag_o.e),
                         (new.force_integral, new_o.force_integral)]:
                assert np.array_equal(a.view(np.int64), b.view(np.int64))
            assert diag[2:-1] == diag_o[2:-1]


def test_a_workspace_repacks_for_new_params() -> None:
    model = models.get("puma-finger")
    ws = solver.make_workspace(model)
    state, q = solver.initial_state(model), model.q0
    ref = Reference(x=model.task(q) + 1e-3)
    for params in (SolverParams(), SolverParams(lambda_mode="fixed", lam=7.0),
                   SolverParams(behaviour="basic")):
        assert_same_step(solver.step(model, state, q, ref, None, params, ws),
                         reference_step(model, state, q, ref, None, params))
    with pytest.raises(ValueError, match="S has 2 entries"):
        solver.step(model, state, q, ref, None, SolverParams(S=(1.0, 2.0)), ws)


def test_largest_eigenvalue_is_eigvalsh_s_largest() -> None:
    rng = np.random.default_rng(3)
    for k in range(1, 12):
        for _ in range(200):
            Q, _ = np.linalg.qr(rng.normal(size=(k, k)))
            w = rng.uniform(-1.0, 1.0, k)
            if rng.uniform() < 0.3:  # a cluster at the top, down to a double eigenvalue
                w[-1] = w.max() * (1.0 + 10 ** rng.uniform(-16, -3))
            if rng.uniform() < 0.1:
                w[:] = w.max()
            A = (Q * w) @ Q.T * 10 ** rng.uniform(-12, 12)
            expected = np.linalg.eigvalsh(A)
            got = largest_eigenvalue(np.tril(A), np.empty(k), np.empty(k))
            assert abs(got - expected[-1]) <= 1e-14 * np.abs(expected).max()
    assert largest_eigenvalue(np.zeros((3, 3)), np.empty(3), np.empty(3)) == 0.0
    assert largest_eigenvalue(np.diag([1.0, 3.0, 2.0]), np.empty(3), np.empty(3)) == 3.0


def _in_python(policy: gains.GainPolicy) -> gains.GainPolicy:
    """The same policy as a Python callable: the step calls it between two compiled calls."""
    def call(inputs: gains.GainInputs, state: gains.LatchState,
             ) -> tuple[gains.Alphas, gains.LatchState]:
        return policy(inputs, state)

    return call


@pytest.mark.parametrize("behaviour", ["finger-first", "arm-only", "finger-only"])
@pytest.mark.parametrize("name", ["planar4", "puma-finger", "hand-arm"])
def test_the_compiled_policies_give_the_python_policies_bits(name: str, behaviour: str) -> None:
    """One compiled call (the named policies) against two with the same policy called from
    Python: along a line that trips the latch and hands over to the arm, and at random
    steps."""
    model = models.get(name)
    compiled = SolverParams(behaviour=behaviour)
    python = replace(compiled, behaviour=_in_python(gains.policy(behaviour)))
    ws, ws_python = solver.make_workspace(model), solver.make_workspace(model)
    q, state = model.q0.copy(), solver.initial_state(model)
    x0 = model.task(q)
    direction = np.zeros(model.m)
    direction[list(model.layout.position)] = 1.0
    steps = [(state, q, Reference(x=x0 + 0.2 * direction), None)]
    rng = np.random.default_rng(9)
    latched = 0
    for k in range(800):
        state, q, ref, measured = steps[-1] if k < 600 else random_step(model, compiled, rng)
        fast = solver.step(model, state, q, ref, measured, compiled, ws)
        slow = solver.step(model, state, q, ref, measured, python, ws_python)
        for a, b in [(fast[0], slow[0]), (fast[2].x, slow[2].x), (fast[2].e, slow[2].e)]:
            assert np.array_equal(a.view(np.int64), b.view(np.int64))
        assert fast[2][2:-1] == slow[2][2:-1] and fast[1].latch == slow[1].latch
        latched += fast[2].latched
        if k < 600:
            steps.append((fast[1], q + compiled.dt * fast[0], ref, None))
    assert behaviour != "finger-first" or latched > 0
