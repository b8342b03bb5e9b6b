"""The emulated joint plants (servo_emulator/plant.py): gravity, PD, friction, stops, encoder.

The closed loops here are the servo law's PD core alone (no friction feed-forward, no
integrator: `pd_core`), whose response the second-order analysis predicts; the whole law is
test_servo_law.py's.
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from handarm.kinematics import models, tree
from handarm.servo_emulator import plant as P

DT = P.TICK_S
QZ = np.zeros(6)
QN = np.array([0.0, math.pi / 4, -math.pi, 0.0, math.pi / 4, 0.0])
HAND_ARM = models.get("hand-arm")
PUMA = models.get("puma560")


@pytest.fixture(scope="module")
def params() -> P.JointPlantParams:
    return P.hand_arm_params()


def pd_core(p: P.JointPlantParams) -> P.JointPlantParams:
    """The parameters with the servo law's friction feed-forward off."""
    return replace(p, friction_ff_fraction=0.0)


def frictionless(p: P.JointPlantParams) -> P.JointPlantParams:
    return replace(p, coulomb_pos=np.zeros(p.n), coulomb_neg=np.zeros(p.n))


def potential(q6: np.ndarray, mass: np.ndarray = P.PUMA_MASS,
              com: np.ndarray = P.PUMA_COM) -> float:
    """Gravity potential of the Puma's links from the kinematics package's own frames."""
    axes, frames, tips = np.zeros((6, 4, 4)), np.zeros((6, 4, 4)), np.zeros((1, 4, 4))
    tree.forward(PUMA.dh, PUMA.parent, PUMA.pre, PUMA.tip_parent, PUMA.tip_tool, q6, axes,
                 frames, tips)
    z = [(frames[k, :3, :3] @ com[k] + frames[k, :3, 3])[2] for k in range(6)]
    return float(P.GRAVITY * np.dot(mass, z))


def numeric_gravity(q6: np.ndarray, **kw: np.ndarray) -> np.ndarray:
    """Holding torque = dV/dq by central differences (independent of the kernel)."""
    h = 1e-6
    out = np.zeros(6)
    for i in range(6):
        e = np.zeros(6)
        e[i] = h
        out[i] = (potential(q6 + e, **kw) - potential(q6 - e, **kw)) / (2 * h)
    return out


# --- (1) gravity -------------------------------------------------------------------------------

def test_gravity_at_qz_matches_robot_data() -> None:
    tau = P.puma_gravity(QZ)
    ref = np.array([0.0, 37.48, 0.249, 0.0, 0.0, 0.0])  # Armstrong 1986 via Corke [derived]
    assert tau[1] == pytest.approx(ref[1], rel=0.01)
    assert tau[2] == pytest.approx(ref[2], rel=0.01)
    assert np.all(np.abs(tau[[0, 3, 4, 5]]) < 1e-12)


def test_gravity_at_qn_and_random_postures_is_dV_dq() -> None:
    tau = P.puma_gravity(QN)
    # at qn: the arm raised 45 deg with the forearm folded back; the wrist pitch (joint 5)
    # carries only link 6: m6 g r6z = 0.09 * 9.81 * 0.032 = 0.02825 N m
    np.testing.assert_allclose(tau, [0.0, 31.640, 6.0351, 0.0, 0.028253, 0.0], atol=1e-3)
    np.testing.assert_allclose(tau, numeric_gravity(QN), atol=1e-6)
    rng = np.random.default_rng(1)
    for _ in range(20):
        q = rng.uniform(PUMA.qlim[0], PUMA.qlim[1])
        np.testing.assert_allclose(P.puma_gravity(q), numeric_gravity(q), atol=1e-6)


def test_gravity_of_joint_1_is_zero_at_any_posture() -> None:
    rng = np.random.default_rng(2)
    for _ in range(500):
        q = rng.uniform(-2 * math.pi, 2 * math.pi, 6)
        assert abs(P.puma_gravity(q)[0]) < 1e-12


def test_payload_adds_its_moment() -> None:
    mass, com = P.with_payload(P.PUMA_MASS, P.PUMA_COM, 1.5, (0.0, 0.0, 0.1))
    assert mass[5] == pytest.approx(1.59)
    for q in (QZ, QN):
        np.testing.assert_allclose(P.puma_gravity(q, mass, com),
                                   numeric_gravity(q, mass=mass, com=com), atol=1e-6)
    # at qz the flange points up (z6 vertical): a payload on the z6 axis adds m g x_flange to
    # joint 2; x_flange = a2 + a3 = 0.4521 m from joint 2's axis
    extra = P.puma_gravity(QZ, mass, com) - P.puma_gravity(QZ)
    assert extra[1] == pytest.approx(1.5 * 9.81 * 0.4521, rel=1e-9)
    p = P.puma_params(payload_mass=1.5, payload_com=(0.0, 0.0, 0.1))
    np.testing.assert_allclose(P.gravity_torque(p, QN), P.puma_gravity(QN, mass, com))


# --- the parameter set -------------------------------------------------------------------------

def test_hand_arm_params_follow_the_model_and_the_table(params: P.JointPlantParams) -> None:
    assert params.names == HAND_ARM.joint_names
    np.testing.assert_array_equal(params.qlim, HAND_ARM.qlim)
    np.testing.assert_array_equal(params.qd_max, HAND_ARM.qdot_max)
    np.testing.assert_array_equal(params.arm, np.arange(6))
    np.testing.assert_allclose(params.viscous[:6], [5.8016, 9.4978, 3.9810, 0.41168, 0.42725,
                                                    0.21585], rtol=1e-4)
    np.testing.assert_allclose(params.coulomb_pos[:6], [24.731, 13.585, 7.0897, 0.85165,
                                                        0.66598, 0.30369], rtol=1e-4)
    np.testing.assert_allclose(params.coulomb_neg[:6], [-27.235, -7.6552, -5.6396, -1.2851,
                                                        -1.0428, -0.80525], rtol=1e-4)
    np.testing.assert_allclose(params.resolution[0], 2 * math.pi / (4000 * 62.61))
    np.testing.assert_allclose(params.kp[:6], [9247.4, 11142, 3703.1, 1097.2, 972.12, 1102.9],
                               rtol=1e-4)
    # the closed loop has the target damping: (Kd + B) = 2 zeta wn I
    np.testing.assert_allclose(params.kd + params.viscous,
                               2 * params.zeta * params.wn * params.inertia)
    # the fingers are faster than the arm
    assert params.wn[6:].min() > 1.5 * params.wn[:6].max()
    # errors of 0.01 rad plus the worst gravity stay inside the torque limits
    g_max = np.array([0.0, 46.03, 8.78, 0.03, 0.03, 0.0])
    assert np.all(params.kp[:6] * 0.01 + g_max <= 0.95 * params.tau_max[:6])


def test_params_refuse_bad_data(params: P.JointPlantParams) -> None:
    with pytest.raises(ValueError, match="zeta too small"):
        replace(params, zeta=np.full(15, 1e-3))
    with pytest.raises(ValueError, match="coulomb_neg"):
        replace(params, coulomb_neg=-params.coulomb_neg)
    with pytest.raises(ValueError, match="shape"):
        replace(params, inertia=params.inertia[:3])
    with pytest.raises(ValueError, match="one part"):
        P.concat(P.puma_params(), P.puma_params())


# --- helpers for closed-loop runs --------------------------------------------------------------

def run_pd(p: P.JointPlantParams, state: P.PlantState, q_cmd: np.ndarray, ticks: int,
           gravity_compensation: bool = True, substeps: int = P.DEFAULT_SUBSTEPS,
           ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Closed loop at 1 kHz; returns per tick the measured q, true q and commanded torque."""
    qd_cmd = np.zeros(p.n)
    tau = np.empty(p.n)
    q_meas, q_true, taus = (np.empty((ticks, p.n)) for _ in range(3))
    for k in range(ticks):
        P.pd_torque(p, state, q_cmd, qd_cmd, gravity_compensation, out=tau)
        P.step(p, state, tau, None, DT, substeps, out=state)
        q_meas[k], q_true[k], taus[k] = state.q_meas, state.q, tau
    return q_meas, q_true, taus


def second_order(zeta: float, wn: float) -> tuple[float, float, float]:
    """Rise time (10-90 %), overshoot (fraction) and peak time of wn^2 / (s^2 + 2 zeta wn s
    + wn^2)."""
    wd = wn * math.sqrt(1 - zeta ** 2)
    t = np.linspace(0.0, 4.0 / wn, 400001)
    y = 1 - np.exp(-zeta * wn * t) / math.sqrt(1 - zeta ** 2) * np.sin(wd * t + math.acos(zeta))
    rise = t[np.argmax(y >= 0.9)] - t[np.argmax(y >= 0.1)]
    return rise, math.exp(-zeta * math.pi / math.sqrt(1 - zeta ** 2)), math.pi / wd


def crossing(t: np.ndarray, y: np.ndarray, level: float) -> float:
    """First time y reaches level, linearly interpolated between ticks."""
    k = int(np.argmax(y >= level))
    assert k > 0 and y[k] >= level
    return float(t[k - 1] + (level - y[k - 1]) / (y[k] - y[k - 1]) * (t[k] - t[k - 1]))


def step_response(p: P.JointPlantParams, j: int, amplitude: float,
                  ) -> tuple[np.ndarray, np.ndarray]:
    state = P.make_state(p, HAND_ARM.q0)
    q_cmd = state.q_meas.copy()
    start = q_cmd[j]
    q_cmd[j] += amplitude
    _, peak_time = second_order(p.zeta[j], p.wn[j])[1:]
    ticks = int(1.6 * peak_time / DT)
    q_meas, _, taus = run_pd(p, state, q_cmd, ticks)
    assert np.all(np.abs(taus[:, j]) < p.tau_max[j])  # a linear test: never saturated
    return np.arange(1, ticks + 1) * DT, q_meas[:, j] - start


# --- (2) step response -------------------------------------------------------------------------

# Tolerances: rise time within 10 %; overshoot within 2 percentage points. The sampled loop's
# backward-difference velocity lags half a tick, which lowers the overshoot by more the larger
# wn dt is (Puma 3.2-3.6 % at wn dt 0.05-0.075, fingers 2.8-3.1 % at 0.126, against 4.6 %):
# that, not friction, is what the tolerances cover. Coulomb friction is accounted for: while
# the joint rises (qd > 0) it is a constant -Tc+, so the response up to the peak is exactly the
# linear one to the effective step A' = A - Tc+ / Kp (Puma joint 1: 2.3 of 5 mrad). The steps
# stay linear (never saturated): 5 mrad on the Puma's stiff joints, 0.05 rad on the fingers.
STEP = {"puma": 0.005, "finger": 0.05}


@pytest.mark.parametrize("with_friction", [False, True], ids=["no-coulomb", "coulomb"])
@pytest.mark.parametrize("j", range(15), ids=HAND_ARM.joint_names)
def test_step_rise_time_and_overshoot(params: P.JointPlantParams, j: int,
                                      with_friction: bool) -> None:
    p = pd_core(params) if with_friction else frictionless(params)
    amplitude = STEP["puma" if j < 6 else "finger"]
    t, y = step_response(p, j, amplitude)
    effective = amplitude - p.coulomb_pos[j] / p.kp[j]
    rise_pred, overshoot_pred, _ = second_order(p.zeta[j], p.wn[j])
    rise = crossing(t, y, 0.9 * effective) - crossing(t, y, 0.1 * effective)
    overshoot = y.max() / effective - 1
    assert rise == pytest.approx(rise_pred, rel=0.10)
    assert abs(overshoot - overshoot_pred) < 0.02, (overshoot, overshoot_pred)
    assert overshoot > 0.02  # really under-damped: a wrong zeta (e.g. 1) fails


# --- (3) gravity sag ---------------------------------------------------------------------------

def test_joint_2_sags_by_g_over_kp_without_gravity_compensation(
        params: P.JointPlantParams) -> None:
    g2 = P.puma_gravity(HAND_ARM.q0[:6])[1]  # 31.64 N m at qn
    kp = params.kp[1]
    state = P.make_state(frictionless(params), HAND_ARM.q0)
    q_cmd = state.q_meas.copy()
    _, q_true, _ = run_pd(frictionless(params), state, q_cmd, 1500,
                          gravity_compensation=False)
    sag = q_cmd[1] - q_true[-1, 1]
    assert sag == pytest.approx(g2 / kp, rel=0.10)
    assert sag == pytest.approx(g2 / kp, rel=0.02)  # in fact within 2 % (g varies with q)
    # with gravity compensation it holds to within a couple of encoder counts
    state = P.make_state(frictionless(params), HAND_ARM.q0)
    _, q_true, _ = run_pd(frictionless(params), state, q_cmd, 500)
    assert abs(q_true[-1, 1] - q_cmd[1]) < 3 * params.resolution[1]


def test_joint_2_sag_with_coulomb_friction(params: P.JointPlantParams) -> None:
    """Falling (qd < 0), friction pushes back with -Tc- = +7.66 N m: the sliding phase settles
    towards (g + Tc-) / Kp with the loop's overshoot, and the joint sticks at its first
    turning point (inside the stiction band [(g + Tc-) / Kp, (g + Tc+) / Kp])."""
    g2 = P.puma_gravity(HAND_ARM.q0[:6])[1]
    kp, tcp, tcn = params.kp[1], params.coulomb_pos[1], params.coulomb_neg[1]
    _, overshoot, _ = second_order(params.zeta[1], params.wn[1])
    predicted = (g2 + tcn) / kp * (1 + overshoot)
    state = P.make_state(params, HAND_ARM.q0)
    q_cmd = state.q_meas.copy()
    _, q_true, _ = run_pd(pd_core(params), state, q_cmd, 1500, gravity_compensation=False)
    sag = q_cmd[1] - q_true[-1, 1]
    assert sag == pytest.approx(predicted, rel=0.10)
    assert (g2 + tcn) / kp <= sag <= (g2 + tcp) / kp
    assert state.qd[1] == 0.0


# --- (4) torque saturation ---------------------------------------------------------------------

def test_large_steps_never_command_more_than_tau_max(params: P.JointPlantParams) -> None:
    lo, hi = params.qlim
    span = hi - lo
    state = P.make_state(params, lo + 0.05 * span)
    q_cmd = hi - 0.05 * span
    _, _, taus = run_pd(params, state, q_cmd, 400)
    assert np.all(np.abs(taus) <= params.tau_max)
    # and it really saturates on every joint
    np.testing.assert_array_equal(np.abs(taus).max(axis=0), params.tau_max)
    # the amplifier clips whatever the caller sends
    state = P.make_state(params, HAND_ARM.q0)
    P.step(params, state, 10 * params.tau_max, out=state)
    np.testing.assert_array_equal(state.tau, params.tau_max)
    P.step(params, state, -10 * params.tau_max, out=state)
    np.testing.assert_array_equal(state.tau, -params.tau_max)


# --- (5) hard stops ----------------------------------------------------------------------------

@pytest.mark.parametrize("side", [0, 1], ids=["lower", "upper"])
def test_hard_stops_are_never_passed(params: P.JointPlantParams, side: int) -> None:
    lo, hi = params.qlim
    span = hi - lo
    start = lo + 0.9 * span if side == 0 else lo + 0.1 * span
    target = lo - 0.3 if side == 0 else hi + 0.3  # commanded beyond the stop
    state = P.make_state(params, start)
    _, q_true, _ = run_pd(params, state, target, 1500)
    assert np.all(q_true >= lo) and np.all(q_true <= hi)
    stop = params.qlim[side]
    np.testing.assert_array_equal(state.q, stop)  # every joint ends on its stop
    np.testing.assert_array_equal(state.qd, 0.0)  # at rest against it
    assert np.all(np.abs(state.tau) > 0.1 * params.tau_max)  # still pushing into it
    # pushed into the stop by the motor alone: clamped, velocity zero, every tick
    for _ in range(20):
        P.step(params, state, (1 if side else -1) * params.tau_max, out=state)
        np.testing.assert_array_equal(state.q, stop)
        np.testing.assert_array_equal(state.qd, 0.0)
    # a torque away from the stop moves it away
    P.step(params, state, (-1 if side else 1) * params.tau_max, out=state)
    assert np.all((state.q - stop) * (1 if side else -1) < 0)


# --- (6) stiction ------------------------------------------------------------------------------

def test_below_coulomb_the_joints_do_not_move_at_all(params: P.JointPlantParams) -> None:
    q0 = HAND_ARM.q0
    g = P.gravity_torque(params, q0)
    for fraction_of in (params.coulomb_pos, params.coulomb_neg):
        state = P.make_state(params, q0)
        for _ in range(500):
            P.step(params, state, g + 0.95 * fraction_of, out=state)
        np.testing.assert_array_equal(state.q, q0)  # exactly
        np.testing.assert_array_equal(state.qd, 0.0)
    # asymmetry: -26 N m on Puma joint 1 sticks (Tc- = -27.2) but +26 slides (Tc+ = 24.7)
    for tau1, moves in ((-26.0, False), (26.0, True)):
        state = P.make_state(params, q0)
        tau = g.copy()
        tau[0] = tau1
        for _ in range(10):
            P.step(params, state, tau, out=state)
        assert bool(state.q[0] != q0[0]) == moves


def test_above_coulomb_the_joints_accelerate(params: P.JointPlantParams) -> None:
    q0 = HAND_ARM.q0
    g = P.gravity_torque(params, q0)
    for friction in (params.coulomb_pos, params.coulomb_neg):
        state = P.make_state(params, q0)
        excess = 0.2 * friction
        P.step(params, state, g + friction + excess, out=state)
        # one tick from rest: qd = excess / I * dt (viscous and gravity change are second order)
        np.testing.assert_allclose(state.qd, excess / params.inertia * DT, rtol=0.02)
        v1 = state.qd.copy()
        P.step(params, state, g + friction + excess, out=state)
        assert np.all(np.abs(state.qd) > 1.9 * np.abs(v1))


def test_a_sliding_joint_stops_exactly_without_chatter(params: P.JointPlantParams) -> None:
    """Coasting from qd0 under Coulomb + viscous friction alone: it stops after the exact
    distance (I/B)(v0 - (Tc/B) ln(1 + B v0 / Tc)), then stays exactly at rest."""
    p = params
    v0 = np.where(np.arange(p.n) < 6, 0.5, 2.0)
    state = P.make_state(p, HAND_ARM.q0, v0)
    g = P.gravity_torque(p, HAND_ARM.q0)
    qds = []
    for _ in range(400):
        # hold gravity (at the current posture) so that only friction acts
        P.step(p, state, P.gravity_torque(p, state.q) if p.arm.size else g, out=state)
        qds.append(state.qd.copy())
    qds = np.array(qds)
    tc, b, inertia = p.coulomb_pos, p.viscous, p.inertia
    distance = inertia / b * (v0 - tc / b * np.log1p(b * v0 / tc))
    np.testing.assert_allclose(state.q - HAND_ARM.q0, distance, rtol=0.01)
    np.testing.assert_array_equal(qds[-100:], 0.0)  # at rest for the last 100 ticks
    assert np.all(qds >= 0.0)  # never reversed: no chatter around zero


# --- (7) encoder -------------------------------------------------------------------------------

def test_encoder_counts(params: P.JointPlantParams) -> None:
    p = params
    state = P.make_state(p, HAND_ARM.q0)
    rng = np.random.default_rng(4)
    amp = rng.uniform(0.01, 0.1, p.n)
    tau = np.empty(p.n)
    for k in range(1000):
        t = k * DT
        q_cmd = HAND_ARM.q0 + amp * np.sin(2 * math.pi * 1.5 * t)
        qd_cmd = amp * 2 * math.pi * 1.5 * np.cos(2 * math.pi * 1.5 * t)
        P.pd_torque(p, state, q_cmd, qd_cmd, out=tau)
        P.step(p, state, tau, out=state)
        counts = state.q_meas / p.resolution
        assert np.all(np.abs(counts - np.round(counts)) < 1e-6)
        assert np.all(np.abs(state.q_meas - state.q) <= 0.5 * p.resolution * (1 + 1e-9))


def test_measured_velocity_follows_a_constant_velocity() -> None:
    hand = P.hand_params()
    p = replace(frictionless(hand), viscous=np.zeros(9), zeta=np.full(9, 0.7))
    v = 0.3 + 0.1 * np.arange(9) / 9
    state = P.make_state(p, models.get("salisbury-hand").q0, v)
    means = np.zeros(9)
    for k in range(200):
        P.step(p, state, np.zeros(9), out=state)
        if k >= 100:
            means += state.qd_meas / 100
    np.testing.assert_array_equal(state.qd, v)  # no friction: it coasts
    np.testing.assert_allclose(means, v, rtol=0.01)


# --- (8) stiff external springs need the sub-steps ---------------------------------------------

K_CONTACT = 2e4 * 0.1 ** 2  # a 2e4 N/m contact at a 0.1 m lever: 200 N m/rad


def spring_energy(p: P.JointPlantParams, state: P.PlantState, anchor: np.ndarray,
                  k: np.ndarray, j: int) -> float:
    return float(0.5 * p.inertia[j] * state.qd[j] ** 2 + 0.5 * k[j] * (state.q[j] - anchor[j]) ** 2)


@pytest.mark.parametrize("how", ["callable", "JointSpring"])
def test_stiff_spring_is_stable_with_substeps_and_not_without(
        params: P.JointPlantParams, how: str) -> None:
    j = 8  # f1_flex2, the lightest joint: sqrt(k / I) dt = 2.83 > 2 at 1 kHz
    p = params
    k = np.zeros(p.n)
    k[j] = K_CONTACT
    assert math.sqrt(K_CONTACT / p.inertia[j]) * DT > 2
    anchor = HAND_ARM.q0.copy()
    start = anchor.copy()
    start[j] += 0.01

    def contact(q: np.ndarray, qd: np.ndarray) -> np.ndarray:
        return -k * (q - anchor)

    spring = P.JointSpring(k, np.zeros(p.n), anchor)
    hold = P.gravity_torque(p, start)  # the arm's motors hold it still (stiction keeps it)

    def tick(state: P.PlantState, substeps: int) -> None:
        if how == "callable":
            P.step(p, state, hold, contact, DT, substeps, out=state)
        else:
            P.step(p, state, hold, None, DT, substeps, spring=spring, out=state)

    for substeps, stable in ((1, False), (10, True)):
        state = P.make_state(p, start)
        e0 = spring_energy(p, state, anchor, k, j)
        energies = []
        for _ in range(800):
            tick(state, substeps)
            energies.append(spring_energy(p, state, anchor, k, j))
        energies = np.array(energies)
        np.testing.assert_array_equal(state.q[:6], start[:6])
        if stable:
            # symplectic Euler keeps a modified energy: the true one only wobbles, by
            # O(sqrt(k / I) h) = 0.28, and friction makes it decay
            assert energies.max() <= (1 + math.sqrt(K_CONTACT / p.inertia[j]) * DT / 10) * e0
            assert energies[-100:].max() < 0.5 * energies[:100].max()
            assert energies[-1] < 0.1 * e0
            assert abs(state.q[j] - anchor[j]) <= p.coulomb_pos[j] / K_CONTACT + 1e-12
        else:
            assert energies[2] > 10 * e0  # blows up within three ticks


# --- API ---------------------------------------------------------------------------------------

def test_step_is_pure_unless_asked_to_update_in_place(params: P.JointPlantParams) -> None:
    state = P.make_state(params, HAND_ARM.q0)
    before = state.x.copy()
    tau = P.gravity_torque(params, HAND_ARM.q0) + 0.5 * params.tau_max
    new = P.step(params, state, tau)
    np.testing.assert_array_equal(state.x, before)
    assert new is not state and np.any(new.q != state.q)
    other = P.make_state(params, np.clip(HAND_ARM.q0 + 0.1, *params.qlim))
    same = P.step(params, state, tau, out=other)
    assert same is other
    np.testing.assert_array_equal(other.x, new.x)
    P.step(params, state, tau, out=state)
    np.testing.assert_array_equal(state.x, new.x)
    with pytest.raises(ValueError, match="substeps"):
        P.step(params, state, tau, substeps=0)
    with pytest.raises(ValueError, match="tau_cmd"):
        P.step(params, state, tau[:3])
    bad = tau.copy()
    bad[7] = np.nan
    for ext in (None, lambda q, qd: np.zeros(params.n)):
        before = state.x.copy()
        with pytest.raises(ValueError, match="finite"):
            P.step(params, state, bad, ext, out=state)
        np.testing.assert_array_equal(state.x, before)


def test_gravity_compensation_uses_the_measured_position(params: P.JointPlantParams) -> None:
    state = P.make_state(params, HAND_ARM.q0)
    state.x[P.Q_MEAS] = state.q_meas + 0.01  # a stale encoder reading
    q_cmd = state.q_meas.copy()
    on = P.pd_torque(params, state, q_cmd, np.zeros(params.n), True)
    off = P.pd_torque(params, state, q_cmd, np.zeros(params.n), False)
    np.testing.assert_allclose(on - off, P.gravity_torque(params, state.q_meas), atol=1e-12)
