"""The solver step: lambda modes, velocity scaling, behaviours, latch, stuck, singularities."""

from __future__ import annotations

import itertools
import json
import subprocess
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from numba.core.dispatcher import Dispatcher

from handarm.kinematics import gains, grasp, linalg, models, projectors, rotations, solver, tree
from handarm.kinematics.models import base
from handarm.kinematics.models.base import Model, TaskKind, TaskLayout
from handarm.kinematics.models.builder import JointTable, TreeBuilder
from handarm.kinematics.solver import Reference
from handarm.kinematics.solver_params import SolverParams

FREE = SolverParams(velocity_limits=False)


def one_step(model: Model, q: np.ndarray, x_d: np.ndarray, params: SolverParams,
             state: solver.SolverState | None = None, **ref):
    state = state or solver.initial_state(model)
    return solver.step(model, state, q, Reference(x=x_d, **ref), None, params)


def offset_target(model: Model, q: np.ndarray, delta: float = 1e-3) -> np.ndarray:
    x = model.task(q)
    x[list(model.layout.position)] += delta
    return x


def test_fixed_lambda_is_eq_9() -> None:
    m = models.get("puma-finger")
    q, x_d = m.q0, offset_target(m, m.q0)
    params = replace(FREE, lambda_mode="fixed", lam=20.0, behaviour="basic")
    qdot, _, diag = one_step(m, q, x_d, params)
    J = m.task_jacobian(q)
    assert np.max(np.abs(qdot - 20.0 * J.T @ (x_d - m.task(q)))) < 1e-12
    assert diag.lam == 20.0


def test_feedforward_is_eq_8() -> None:
    m = models.get("planar4")
    q, x_d = m.q0, offset_target(m, m.q0)
    xdot = np.array([0.05, -0.02])
    params = replace(FREE, lambda_mode="feedforward", lam=10.0, behaviour="basic")
    qdot, _, diag = one_step(m, q, x_d, params, xdot=xdot)
    J, e = m.task_jacobian(q), x_d - m.task(q)
    g = J.T @ e
    expected = (10.0 + (e @ xdot) / (g @ g + params.ff_eps)) * g
    assert np.max(np.abs(qdot - expected)) < 1e-9
    assert diag.lam > 10.0  # the feed-forward acts (e and xdot aligned here)


def test_adaptive_lambda_is_the_capped_line_search_and_decreases_V() -> None:
    m = models.get("puma-finger")
    rng = np.random.default_rng(0)
    for _ in range(20):
        q = rng.uniform(m.threshold[0], m.threshold[1])
        x_d = m.task(q) + rng.normal(size=m.m) * 2e-3
        params = replace(FREE, behaviour="basic")
        qdot, _, diag = one_step(m, q, x_d, params)
        J, e = m.task_jacobian(q), x_d - m.task(q)
        g = J.T @ e
        line_search = (g @ g) / (params.dt * (J @ g) @ (J @ g))  # eq. 11, S = I
        cap = 1.0 / (params.dt * np.linalg.eigvalsh(J @ J.T)[-1])
        assert diag.lam == pytest.approx(min(line_search, cap), rel=1e-9)
        e_next = x_d - m.task(q + params.dt * qdot)
        assert e_next @ e_next < e @ e


def test_velocity_limits_scale_the_whole_step() -> None:
    m = models.get("puma-finger")
    x_d = offset_target(m, m.q0, 0.05)  # far: a huge step
    free, _, _ = one_step(m, m.q0, x_d, replace(FREE, behaviour="basic"))
    limited, _, diag = one_step(m, m.q0, x_d, SolverParams(behaviour="basic"))
    assert np.max(np.abs(free) / m.qdot_max) > 1.0
    assert np.max(np.abs(limited) / m.qdot_max) == pytest.approx(1.0, rel=1e-12)
    assert diag.velocity_scale < 1.0
    cosine = limited @ free / np.linalg.norm(limited) / np.linalg.norm(free)
    assert cosine == pytest.approx(1.0, abs=1e-12)  # direction kept


@pytest.mark.parametrize(("behaviour", "still"), [("finger-only", "arm"), ("arm-only", "finger")])
def test_named_behaviours_block_their_part_and_keep_the_task_velocity(behaviour: str,
                                                                      still: str) -> None:
    m = models.get("puma-finger")
    q, x_d = m.q0, offset_target(m, m.q0)
    basic, _, _ = one_step(m, q, x_d, replace(FREE, behaviour="basic"))
    qdot, _, diag = one_step(m, q, x_d, replace(FREE, behaviour=behaviour))
    J = m.task_jacobian(q)
    assert not diag.damped
    assert np.max(np.abs(J @ qdot - J @ basic)) < 1e-9
    assert np.max(np.abs(qdot[getattr(m, still)])) < 1e-12
    moving = m.finger if still == "arm" else m.arm
    assert np.linalg.norm(qdot[moving]) > 0.5 * np.linalg.norm(basic[moving])


def test_user_supplied_gain_policy_is_called() -> None:
    calls: list[float] = []

    def half(inputs: gains.GainInputs, state: gains.LatchState):
        calls.append(inputs.e_norm)
        return (0.5, 0.5, 0.0), state

    m = models.get("planar4")
    _, _, diag = one_step(m, m.q0, offset_target(m, m.q0), replace(FREE, behaviour=half))
    assert calls and diag.alpha == (0.5, 0.5, 0.0)


def gain_inputs(q_finger: np.ndarray, e_norm: float = 0.0) -> gains.GainInputs:
    return gains.GainInputs(q_finger=np.asarray(q_finger, float),
                            threshold=np.array([[-1.0], [1.0]]), qlim=np.array([[-2.0], [2.0]]),
                            e_norm=e_norm, e_max=2e-3, mu=1.0, nu=500.0, beta=1.0, gamma=1.0,
                            handover_time_s=0.15, dt=1e-3, qdot_max=np.array([4.0]),
                            arm_response_s=0.05, velocity_margin=0.8)


def test_eq20_value_and_its_growth_towards_the_limit() -> None:
    assert gains.eq20(gain_inputs([0.5])) == (True, 1.0)
    holds, value = gains.eq20(gain_inputs([1.5]))  # dq = 0.5 / 0.5 = 1
    assert not holds and value == pytest.approx(np.exp(-1.0))
    assert gains.eq20(gain_inputs([2.0]))[1] == 0.0  # at the limit dq is infinite
    holds, value = gains.eq20(gain_inputs([0.0], e_norm=3e-3))  # de = 1 mm, nu = 500
    assert not holds and value == pytest.approx(np.exp(-0.5))


def test_latch_trips_never_rises_and_releases_on_a_new_segment() -> None:
    state = gains.LatchState()
    alphas, state = gains.finger_first(gain_inputs([0.9]), state)
    assert alphas == (1.0, 0.0, 0.0) and not state.latched
    history = []
    for q in [1.05, 1.2, 1.1, 0.9, 0.5, 0.0, 0.0]:  # out of the box, then back inside
        alphas, state = gains.finger_first(gain_inputs([q]), state)
        history.append(alphas[0])
        assert alphas[1] == pytest.approx(1.0 - alphas[0])
        assert alphas[2] == pytest.approx(1.0 - alphas[0])
    assert state.latched
    assert all(b <= a for a, b in itertools.pairwise(history))
    assert history[-1] < history[0] < 1.0
    # A new reference segment releases the latch (through the solver step).
    m = models.get("planar4")
    latched = solver.SolverState(latch=gains.LatchState(True, 0.2), segment=0,
                                 force_integral=np.zeros(m.m))
    x_d = m.task(m.q0)
    _, same, _ = solver.step(m, latched, m.q0, Reference(x=x_d, segment=0), None, FREE)
    _, new, diag = solver.step(m, latched, m.q0, Reference(x=x_d, segment=1), None, FREE)
    assert same.latch.latched and not new.latch.latched and diag.alpha == (1.0, 0.0, 0.0)


def stretched_two_link() -> Model:
    """A planar 2R arm (models are data): stretched, it is singular."""
    b = TreeBuilder()
    arm = b.chain(JointTable(names=("a", "b"), dh=((0, 1.0, 0, 0), (0, 1.0, 0, 0)),
                             qlim=((-3, 3), (-3, 3)), qdot_max=(2.0, 2.0), q0=(0.0, 0.0),
                             qddot_max=(20.0, 20.0)))
    b.tip(int(arm[-1]))
    return Model(name="2r", description="test", **b.arrays(), arm=arm, finger=arm[:0],
                 fingers=(), kind=TaskKind.POINT, layout=TaskLayout(position=(0, 1)),
                 task_names=("x", "y"))


def _dynamic(postures: list[float]) -> tuple[list[tuple[float, float, float]], gains.LatchState]:
    """finger_first_dynamic along a sequence of finger postures (one joint, 1 ms apart)."""
    state, history = gains.LatchState(), []
    for q in postures:
        alphas, state = gains.finger_first_dynamic(gain_inputs([q]), state)
        history.append(alphas)
    return history, state


def test_dynamic_rule_is_eq20_while_the_finger_is_slow_and_inside() -> None:
    history, state = _dynamic([0.0, 0.001, 0.002, 0.003])  # 1 rad/s: a quarter of its limit
    assert history == [(1.0, 0.0, 0.0)] * 4 and not state.latched
    assert state.q_finger == pytest.approx([0.003])


def test_dynamic_rule_trips_on_the_velocity_margin_and_cuts_the_finger_to_it() -> None:
    # 3.6 rad/s = 0.9 of the limit, deep inside the box: eq. 20 holds, finger_first would not
    # latch; the dynamic rule does, and cuts a1 to rho / u = 0.8 / 0.9 at most per step, no
    # faster than T / tau_a = 0.02 per step.
    postures = [-0.5 + 0.0036 * k for k in range(4)]
    assert gains.finger_first(gain_inputs([postures[-1]]), gains.LatchState())[0][0] == 1.0
    history, state = _dynamic(postures)
    assert history[0] == (1.0, 0.0, 0.0) and state.latched
    assert history[1][0] == pytest.approx(1.0 - 0.02)
    assert history[2][0] == pytest.approx(1.0 - 0.04)
    a1 = history[3][0]
    assert history[3] == pytest.approx((a1, 1.0 - a1, 1.0 - a1))


def test_dynamic_rule_trips_where_the_finger_would_come_to_rest_outside_the_box() -> None:
    # 1 rad/s at 0.9: inside the box (threshold 1.0), but q + tau_h qdot = 1.05 is not.
    history, state = _dynamic([0.898, 0.899, 0.900])
    assert state.latched and history[-1][0] < 1.0
    assert _dynamic([0.898, 0.8985, 0.899])[1].latched is False  # 0.5 rad/s: 0.974, inside


def test_dynamic_rule_hands_over_monotonically_at_the_arm_s_rate() -> None:
    """Into the limit at full speed (eq. 20's value drops to 0 there): a1 never rises and
    changes by at most T / tau_a a step, down to 0; back inside, it stays down."""
    postures = [0.5 + 0.004 * k for k in range(400)]
    postures = [min(q, 2.0) for q in postures] + [0.5] * 50
    history, state = _dynamic(postures)
    a1 = [a[0] for a in history]
    assert state.latched and a1[-1] == 0.0
    steps = np.diff(a1)
    assert np.all(steps <= 0.0) and np.all(steps >= -0.02 - 1e-12)
    assert gains.finger_first(gain_inputs([2.0]), gains.LatchState(True, 1.0))[0][0] == 0.0


def test_stuck_condition_is_detected_and_left() -> None:
    m = stretched_two_link()
    q = np.zeros(2)
    x_d = np.array([1.5, 0.0])  # along the stretched arm: K_E e in Null(J^T)
    state = solver.initial_state(m)
    params = SolverParams(behaviour="basic")
    stuck_steps = 0
    for _ in range(3000):
        qdot, state, diag = solver.step(m, state, q, Reference(x=x_d), None, params)
        stuck_steps += diag.stuck
        q = q + params.dt * qdot
    assert stuck_steps >= 1
    assert not diag.stuck
    assert np.linalg.norm(x_d - m.task(q)) < 1e-4


def test_near_singular_finger_is_damped_and_reported_never_nan() -> None:
    m = models.get("puma-finger")
    q = m.q0.copy()
    f = m.finger
    q[f] = [0.0, 0.0, m.qlim[0, f[2]]]  # nearly straight finger
    J = m.task_jacobian(q)
    assert np.linalg.svd(J[:, f], compute_uv=False)[-1] < 5e-3
    qdot, _, diag = one_step(m, q, offset_target(m, q), SolverParams(behaviour="finger-only"))
    assert diag.damped
    assert np.all(np.isfinite(qdot))
    m2 = stretched_two_link()
    qdot, _, diag = one_step(m2, np.zeros(2), np.array([2.0, 0.5]), SolverParams())
    assert np.all(np.isfinite(qdot))


def test_non_finite_inputs_are_refused() -> None:
    m = models.get("planar4")
    with pytest.raises(ValueError, match="non-finite"):
        one_step(m, np.array([np.nan, 0, 0, 0.5]), m.task(m.q0), FREE)
    with pytest.raises(ValueError, match="non-finite"):
        one_step(m, m.q0, np.array([np.inf, 0.0]), FREE)


def test_joint_limits_are_never_crossed() -> None:
    m = models.get("planar4")
    q = m.q0.copy()
    q[3] = m.qlim[0, 3] + 1e-4
    x_d = m.task(q) + np.array([0.3, 0.0])
    params = SolverParams(behaviour="finger-only")
    qdot, _, _ = one_step(m, q, x_d, params)
    q_next = q + params.dt * qdot
    assert np.all(q_next >= m.qlim[0] - 1e-15) and np.all(q_next <= m.qlim[1] + 1e-15)


KERNEL_MODULES = (solver, projectors, linalg, tree, base, grasp, rotations)


def _python_policy(inputs: gains.GainInputs, state: gains.LatchState,
                   ) -> tuple[gains.Alphas, gains.LatchState]:
    return (0.5, 0.5, 0.5), state


def compiled() -> dict[str, int]:
    """The number of compiled signatures of every kernel a solver step may call."""
    return {f"{module.__name__}.{name}": len(f.signatures) for module in KERNEL_MODULES
            for name, f in vars(module).items() if isinstance(f, Dispatcher)}


def compiled_after_the_warm_up() -> dict[str, int]:
    """The kernels' signatures compiled, after `solver.warm_up` of one model, by steps on
    every model down every path: one compiled call and two (a Python policy, eq. 8, eq. 19's
    q_Fd), force rows, damped and stuck steps, in this process."""
    solver.warm_up(models.get("planar4"), SolverParams())
    before = compiled()
    for name in models.names():
        m = models.get(name)
        q = m.q0.copy()  # writable, as a caller's (the model's own arrays are read-only)
        for params in (SolverParams(), SolverParams(behaviour="arm-only"),
                       replace(SolverParams(), behaviour=_python_policy),
                       SolverParams(lambda_mode="feedforward")):
            for ref in ({}, {"xdot": np.ones(m.m)}, {"q_finger": m.q0[m.finger]}):
                one_step(m, q, offset_target(m, q), params, **ref)
        if m.kind is TaskKind.POINT:
            axes = np.zeros(m.m, dtype=bool)
            axes[0] = True
            for params in (SolverParams(), replace(SolverParams(), behaviour=_python_policy)):
                solver.step(m, solver.initial_state(m), q,
                            Reference(x=m.task(q), force=np.ones(m.m), force_axes=axes),
                            np.zeros(m.m), params)
    test_near_singular_finger_is_damped_and_reported_never_nan()
    test_stuck_condition_is_detected_and_left()
    return {name: n - before.get(name, 0) for name, n in compiled().items()
            if n != before.get(name, 0)}


def test_the_warm_up_compiles_every_kernel_a_step_calls() -> None:
    """A kernel first called in a live loop would stall it: after `solver.warm_up` (of any
    model: the kernels' argument types are the same for all), steps down every path compile
    nothing more. In a process of its own (this one has compiled them all)."""
    code = ("import json, test_solver as t; "
            "print(json.dumps(t.compiled_after_the_warm_up()))")
    out = subprocess.run([sys.executable, "-c", code], cwd=Path(__file__).parent,
                         capture_output=True, text=True, timeout=600)
    assert out.returncode == 0, out.stderr
    assert json.loads(out.stdout.splitlines()[-1]) == {}
