"""The emulator as a black box on the bus, in lockstep: numeric checks against protocol/SPEC.md.

Each test starts `handarm emulator --clock lockstep` (a fresh process per configuration, one
router per module) and drives it tick by tick through the protocol only (keys, codec, session:
servo_emulator/lockstep.py's LockstepClient): the tick's set-points, then Tick{k}, then the three
ControllerStates of tick k. Predictions use the kinematic model (positions, limits) and the
plant's DOCUMENTED values (servo_emulator/plant.py's table: wn, zeta, inertia, viscous and
Coulomb friction, encoder resolution), never the emulator's code.

Measured values are printed (`pytest -s` shows them).
"""

from __future__ import annotations

import math
from collections.abc import Iterator, Mapping, Sequence
from typing import TYPE_CHECKING, Any

import numpy as np
import pytest

from handarm.kinematics import models
from handarm.protocol import messages as msg
from handarm.servo_emulator import lockstep, plant
from handarm.servo_emulator.lockstep import LockstepClient

if TYPE_CHECKING:  # conftest.py's fixture's type
    from conftest import EmulatorLauncher

Message = dict[str, Any]
DT = 1e-3  # the servo period: one lockstep tick
MODEL = models.get("hand-arm")
PARAMS = plant.hand_arm_params()
QLIM = np.asarray(MODEL.qlim)
VMAX = np.asarray(MODEL.qdot_max)
RES = np.asarray(PARAMS.resolution)
FIRST = {"puma": 0, "hand_a": 6, "hand_b": 12}  # first system index of each controller
CONTROLLERS = msg.CONTROLLERS
NO_OBJECT = "emulator.held_object=false"
PALM_Z = 0.06  # m: palm centre = flange frame + 0.06 m along its z (SPEC, salisbury model)


def sl(c: str) -> slice:
    return slice(FIRST[c], FIRST[c] + msg.CONTROLLER_JOINTS[c])


def toml(values: Sequence[float]) -> str:
    return "[" + ", ".join(repr(float(v)) for v in values) + "]"


def report(name: str, **values: Any) -> None:
    parts = [f"{k}={v:.6g}" if isinstance(v, float) else f"{k}={v}" for k, v in values.items()]
    print(f"\nMEASURED {name}: " + ", ".join(parts))


def hold(bus: LockstepClient, ticks: int) -> dict[str, Message]:
    """`ticks` ticks re-sending each running controller's last set-point."""
    states: dict[str, Message] = {}
    for _ in range(ticks):
        states = bus.step(bus.hold_setpoints())
    return states


def move(bus: LockstepClient, goals: Mapping[str, np.ndarray], ticks: int) -> None:
    """Linear ramps of set-points to `goals` over `ticks` ticks, one set-point per tick, with
    the ramp's rate as velocity feed-forward; the other running controllers hold."""
    start = {c: bus.last_setpoint[c].copy() for c in goals}
    for i in range(1, ticks + 1):
        sps: dict[str, tuple[np.ndarray, np.ndarray | None]] = dict(bus.hold_setpoints())
        for c, goal in goals.items():
            rate = (goal - start[c]) / (ticks * DT)
            q = goal.copy() if i == ticks else start[c] + (goal - start[c]) * (i / ticks)
            sps[c] = (q, rate if i < ticks else None)
        bus.step(sps)


def ref_q(bus: LockstepClient, tick: int, field: str = "q") -> np.ndarray:
    """The 15 joints' `field` at `tick`, or at the latest tick before it whose three states
    came (a state lost to congestion: the tests compare against references at rest)."""
    for k in range(tick, max(tick - 10, 0), -1):
        row = bus.system(k, field)
        if row is not None:
            return row
    raise AssertionError(f"no complete state near tick {tick}")


def worst_counts(bus: LockstepClient, tick: int, ref: np.ndarray,
                 exclude: Sequence[int] = ()) -> float:
    """Largest |q - ref| in encoder counts over the joints (not `exclude`) at `tick` (0 if a
    state of that tick was lost)."""
    q = bus.system(tick)
    if q is None:
        return 0.0
    keep = [j for j in range(15) if j not in exclude]
    return float(np.max(np.abs(q[keep] - ref[keep]) / RES[keep]))


def crossing(t: np.ndarray, y: np.ndarray, level: float) -> float:
    """First time y reaches `level`, linearly interpolated between samples."""
    k = int(np.argmax(y >= level))
    assert k > 0 and y[k] >= level, f"never reaches {level}"
    return float(t[k - 1] + (level - y[k - 1]) / (y[k] - y[k - 1]) * (t[k] - t[k - 1]))


def frames(q: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(fingertip frames (3, 4, 4), flange frame (4, 4), palm centre (3,)) at q, base frame."""
    data = MODEL.make_data()
    MODEL.kinematics(np.asarray(q, dtype=float), data)
    flange = data.frames[int(MODEL.arm[-1])].copy()
    return data.tips.copy(), flange, flange[:3, 3] + PALM_Z * flange[:3, 2]


# ---------------------------------------------------------------------------------------------
# 1. Step response


def predict_response(j: int, q_cmd: np.ndarray, qd_cmd: np.ndarray, substeps: int = 50
                     ) -> np.ndarray:
    """The documented servo law's response to a command sequence (one value per tick, relative
    to the start), from plant.py's equations on the continuous state (no encoder, no velocity
    filter): I q'' = Kp e + Kd (qd_cmd - q') + Tc_hat sat(qd_cmd / v_ff + e / e_ff) + i - B q'
    - Coulomb, e = q_cmd - q (Kp = I wn^2, Kd = 2 zeta wn I - B from the documented wn, zeta, I,
    B), the integrator i stepped once a tick (Ki e dt while the command rests and |e| is inside
    the band, clamped), Coulomb friction with stiction, gravity compensated. Returns q at the
    end of each tick."""
    p = PARAMS
    inertia, b, kp, kd = p.inertia[j], p.viscous[j], p.kp[j], p.kd[j]
    tcp, tcn = p.coulomb_pos[j], p.coulomb_neg[j]
    assert kp == pytest.approx(inertia * p.wn[j] ** 2)
    assert kd == pytest.approx(2 * p.zeta[j] * p.wn[j] * inertia - b)
    assert p.ki[j] == pytest.approx(kp * p.zeta[j] * p.wn[j] / 4)
    e_ff = plant.FRICTION_FF_COUNTS * p.resolution[j]
    h = DT / substeps
    q = v = i = 0.0
    out = np.empty(len(q_cmd))
    for k, (qc, qdc) in enumerate(zip(q_cmd, qd_cmd, strict=True)):
        e = qc - q
        if abs(qdc) <= p.rest_speed[j] and abs(e) < p.band[j]:
            i = min(max(i + p.ki[j] * e * DT, -p.integral_max[j]), p.integral_max[j])
        for _ in range(substeps):
            e = qc - q
            ff = p.friction_ff[j] * min(max(qdc / plant.FRICTION_FF_RAD_S + e / e_ff, -1.0), 1.0)
            net = kp * e + kd * (qdc - v) + ff + i
            if v == 0.0 and tcn <= net <= tcp:
                continue  # stuck
            friction = tcp if (v > 0.0 or (v == 0.0 and net > tcp)) else tcn
            v_new = v + h * (net - b * v - friction) / inertia
            if v != 0.0 and v_new * v < 0.0:
                v_new = 0.0
            v = v_new
            q += h * v
        out[k] = q
    return out


def ideal_step(zeta: float, wn: float) -> tuple[float, float]:
    """Rise time (10-90 %) and overshoot of wn^2 / (s^2 + 2 zeta wn s + wn^2)."""
    t = np.linspace(0.0, 6.0 / wn, 200001)
    wd = wn * math.sqrt(1 - zeta**2)
    y = 1 - np.exp(-zeta * wn * t) / math.sqrt(1 - zeta**2) * np.sin(wd * t + math.acos(zeta))
    return crossing(t, y, 0.9) - crossing(t, y, 0.1), float(y.max() - 1)


STEP = 0.05  # rad
# (controller, local joint index, ramp speed rad/s): the set-point checks refuse a 0.05 rad jump
# in one 1 ms period (velocity limits), so the "step" is the steepest ramp that keeps the
# amplifier out of saturation; the prediction takes the commanded ramp as it is.
STEP_JOINTS = (("puma", 2, 0.5), ("hand_a", 1, 3.0))
HOLD_COUNTS = {"puma": 4, "hand_a": 2}  # the hold tolerance after the move (encoder counts)


def test_step_response_matches_the_documented_second_order_loop(
        emulator: EmulatorLauncher) -> None:
    bus = emulator(NO_OBJECT)
    bus.start_running(["puma", "hand_a"])  # two set-points per tick at most (see below)
    hold(bus, 20)
    k0 = bus.ticks
    q0 = ref_q(bus, k0)
    window = 1000
    stepped = ("puma", "hand_a")
    cmd_start = {c: bus.last_setpoint[c].copy() for c in stepped}
    sent = {c: np.zeros((window, len(cmd_start[c]))) for c in stepped}
    for i in range(1, window + 1):
        sps: dict[str, tuple[np.ndarray, np.ndarray | None]] = {}
        for c in stepped:
            q, qd = cmd_start[c].copy(), np.zeros(len(cmd_start[c]))
            for cc, j, speed in STEP_JOINTS:
                if cc == c:
                    ramp = min(i * speed * DT, STEP)
                    q[j] += ramp
                    qd[j] = speed if ramp < STEP else 0.0
            sps[c] = (q, qd)
            sent[c][i - 1] = q
        bus.step(sps)
    ticks, q_all = bus.system_series(k0 + 1, k0 + window)
    assert len(ticks) >= 0.95 * window
    t = (ticks - k0) * DT
    moved = []
    for c, j, speed in STEP_JOINTS:
        sj = FIRST[c] + j
        moved.append(sj)
        # with a 1 ms set-point period the command reaches each set-point within its tick
        cmd_ticks, q_cmd_seen = bus.series(c, "q_cmd", k0 + 1, k0 + window)
        np.testing.assert_allclose(q_cmd_seen, sent[c][cmd_ticks - k0 - 1], rtol=0, atol=1e-12)
        q_cmd = sent[c][:, j] - cmd_start[c][j]
        qd_cmd = np.diff(np.concatenate([[0.0], q_cmd])) / DT
        _, tau = bus.series(c, "tau", k0 + 1, k0 + window)
        y = q_all[:, sj] - q0[sj]
        y_pred = predict_response(sj, q_cmd, qd_cmd)[ticks - k0 - 1]
        # the friction feed-forward and the integrator take out Coulomb's offset of the step
        rise = crossing(t, y, 0.9 * STEP) - crossing(t, y, 0.1 * STEP)
        rise_pred = crossing(t, y_pred, 0.9 * STEP) - crossing(t, y_pred, 0.1 * STEP)
        overshoot = y.max() / STEP - 1
        overshoot_pred = y_pred.max() / STEP - 1
        ideal_rise, ideal_over = ideal_step(PARAMS.zeta[sj], PARAMS.wn[sj])
        report(f"step {MODEL.joint_names[sj]}", ramp_rad_s=speed, rise_ms=rise * 1e3,
               rise_pred_ms=rise_pred * 1e3, overshoot_pct=overshoot * 100,
               overshoot_pred_pct=overshoot_pred * 100, ideal_step_rise_ms=ideal_rise * 1e3,
               ideal_step_overshoot_pct=ideal_over * 100, tau_peak=float(np.abs(tau).max()),
               tau_max=float(PARAMS.tau_max[sj]), final_mrad=float(y[-1] * 1e3),
               lost_ticks=len(bus.lost_ticks))
        # a linear test: the amplifier never saturates
        assert np.abs(tau[:, j]).max() < 0.95 * PARAMS.tau_max[sj]
        assert rise == pytest.approx(rise_pred, rel=0.20)
        assert abs(overshoot - overshoot_pred) < 0.03
        assert overshoot > 0.01  # under-damped as documented (zeta 0.7, not 1)
        # it settles within the hold tolerance of the step, as the prediction does
        assert abs(y[-1] - STEP) <= HOLD_COUNTS[c] * RES[sj], (y[-1] - STEP) / RES[sj]
        assert abs(y_pred[-1] - STEP) <= HOLD_COUNTS[c] * RES[sj]
    others = [k for k in range(15) if k not in moved]
    drift_counts = np.abs(q_all[:, others] - q0[others]) / RES[others]
    report("step, other joints", max_counts=float(drift_counts.max()))
    assert drift_counts.max() <= 3.0 + 1e-6


# ---------------------------------------------------------------------------------------------
# 2. Interpolation over a 28 ms set-point period


def test_interpolation_is_linear_between_28_ms_setpoints(emulator: EmulatorLauncher) -> None:
    period = 28
    bus = emulator(NO_OBJECT, "emulator.setpoint_period_s=0.028", "emulator.watchdog_s=0.2")
    status = bus.wait_status("puma", lambda s: s["mode"] == "READY")
    assert status["setpoint_period_ms"] == pytest.approx(28.0)
    assert status["watchdog_ms"] == pytest.approx(200.0)
    # ramps: puma1 +0.5 rad/s, f1_abd +1 rad/s, f3_abd -1 rad/s (feed-forward = the ramp rate)
    speed = {"puma": (0, 0.5), "hand_a": (0, 1.0), "hand_b": (0, -1.0)}
    # at most two set-points per tick (SPEC QoS: a burst of express DROP messages can lose its
    # third one in a full 2-batch queue): hand_b runs one tick behind the other two
    hold0 = bus.start_running(["puma", "hand_a"])  # the first set-point (== hold_q)
    begin = {"puma": bus.ticks, "hand_a": bus.ticks}
    hold0.update(bus.start_running(["hand_b"]))
    begin["hand_b"] = bus.ticks
    goals: dict[str, list[np.ndarray]] = {c: [hold0[c]] for c in CONTROLLERS}
    segments = 6
    last = max(begin.values()) + (segments + 1) * period - 1
    while bus.ticks < last:
        k = bus.ticks + 1
        sps = {}
        for c in CONTROLLERS:
            s, phase = divmod(k - begin[c], period)
            if phase == 0 and 1 <= s <= segments:
                j, v = speed[c]
                goal = hold0[c].copy()
                goal[j] += v * s * period * DT
                qd = np.zeros(len(goal))
                qd[j] = v
                goals[c].append(goal)
                sps[c] = (goal, qd)  # applied with tick begin[c] + s * period
        bus.step(sps)
    worst_line = worst_increment = 0.0
    for c in CONTROLLERS:
        k0 = begin[c]
        ticks, q_cmd = bus.series(c, "q_cmd", k0, k0 + (segments + 1) * period - 1)
        _, seqs = bus.series(c, "setpoint_seq", k0, k0 + (segments + 1) * period - 1)
        assert len(ticks) >= 0.95 * (segments + 1) * period
        seg = (ticks - k0) // period  # set-point s is applied with tick k0 + s * period
        i = (ticks - k0) % period + 1  # this tick's command is i ticks along its segment
        start = np.array([goals[c][max(s - 1, 0)] for s in seg])  # the previous one: reached
        goal = np.array([goals[c][s] for s in seg])
        line = start + (goal - start) * (i / period)[:, None]
        worst_line = max(worst_line, float(np.abs(q_cmd - line).max()))
        assert np.abs(q_cmd - line).max() < 1e-9, c  # on the line, and at i = 28 on the goal
        # equal increments: (goal - start) / 28 on every tick of a segment (consecutive ticks)
        both = np.diff(ticks) == 1
        increments = np.diff(q_cmd, axis=0)[both]
        expected = ((goal - start) / period)[1:][both]
        worst_increment = max(worst_increment, float(np.abs(increments - expected).max()))
        assert np.abs(increments - expected).max() < 1e-9, c
        j, v = speed[c]
        ramp = both & (seg[1:] >= 1)
        assert np.abs(np.diff(q_cmd[:, j])[ramp] - v * DT).max() < 1e-9  # the ramp's v * 1 ms
        np.testing.assert_array_equal(seqs, seg + 1)  # seq 1 = the first set-point (hold_q)
    report("interpolation", worst_line_error=worst_line, worst_increment_error=worst_increment,
           lost_ticks=len(bus.lost_ticks))
    boundary = bus.counters("puma")["tick"]  # a periodic status of all three
    for c in CONTROLLERS:  # no set-points since: the 200 ms watchdog has not run out yet
        status = bus.wait_status(c, lambda s: s["tick"] == boundary, since=boundary)
        assert status["mode"] == "RUNNING"
        assert status["applied"] == status["received"] == segments + 1
        # every whole period since the last set-point without a new one counts as missed
        assert status["missed_periods"] == (boundary - begin[c] - segments * period) // period


# ---------------------------------------------------------------------------------------------
# 3. Rejections

REJECTION_FIELDS = ("received", "applied", "rejected_limits", "rejected_invalid",
                    "rejected_stale", "rejected_mode")


def run_rejections(bus: LockstepClient, bad: Sequence[tuple[str, Any]], spacing: int = 50
                   ) -> tuple[dict[str, int], float]:
    """From RUNNING (puma holding hold_q with a set-point every tick): each bad set-point, sent
    before that tick's valid one, then `spacing` ticks. Returns the counter deltas (and
    "sent": every set-point sent in between, all numbered by the puma Encoder) and the largest
    encoder excursion (counts) of any joint."""
    before = bus.counters("puma", bus.hold_setpoints)
    seq_before = bus.sp_enc["puma"].seq
    q_ref = ref_q(bus, bus.ticks)
    hold_p = bus.last_setpoint["puma"].copy()
    worst = 0.0
    for _what, send in bad:
        send()
        for _ in range(spacing):
            state = bus.step(bus.hold_setpoints()).get("puma")
            if state is not None:  # (None: lost to congestion)
                assert state["mode"] == "RUNNING"
                np.testing.assert_array_equal(state["q_cmd"], hold_p)
            worst = max(worst, worst_counts(bus, bus.ticks, q_ref))
    after = bus.counters("puma", bus.hold_setpoints)
    delta = {k: after[k] - before[k] for k in REJECTION_FIELDS}
    delta["sent"] = bus.sp_enc["puma"].seq - seq_before
    return delta, worst


def test_setpoints_beyond_the_limits_are_rejected(emulator: EmulatorLauncher) -> None:
    start = MODEL.q0.copy()
    start[0] = QLIM[1, 0] - 5e-4  # puma1 half a mrad inside its upper limit
    bus = emulator(NO_OBJECT, f"emulator.start={toml(start)}")
    hold_p = bus.start_running(["puma"])["puma"]
    hold(bus, 5)
    limit = hold_p.copy()
    limit[0] = QLIM[1, 0] + 2e-4  # outside the limit, but a jump of only ~0.7 mrad:
    assert abs(limit[0] - hold_p[0]) < VMAX[0] * DT  # only the position limit refuses it
    feed = np.zeros(6)
    feed[2] = 1.1 * VMAX[2]  # velocity feed-forward 10 % above puma3's limit
    jump = hold_p.copy()
    jump[2] += 0.1  # inside the limits, 42 times what one 1 ms period allows
    bad = [
        ("position limit", lambda: bus.send_setpoint("puma", limit, remember=False)),
        ("velocity ff", lambda: bus.send_setpoint("puma", hold_p, feed, remember=False)),
        ("jump", lambda: bus.send_setpoint("puma", jump, remember=False)),
    ]
    delta, worst = run_rejections(bus, bad)
    report("rejections (limits)", max_encoder_counts=worst, **delta)
    assert delta["rejected_limits"] == 3
    assert delta["rejected_invalid"] == delta["rejected_stale"] == delta["rejected_mode"] == 0
    assert delta["received"] == delta["sent"]
    assert delta["applied"] == delta["sent"] - 3  # every valid set-point in between applied
    assert worst <= 2.0 + 1e-9


def crafted_setpoint(bus: LockstepClient, controller: str, fields: Mapping[str, Any]
                     ) -> dict[str, Any]:
    """A SetPoint map built by hand per SPEC.md (the Encoder would refuse these): hold_q,
    qdot 0, the next seq (the Encoder then carries on after it), with `fields` replaced."""
    enc = bus.sp_enc[controller]
    enc.seq += 1  # the next valid set-point follows it
    m = bus.raw_setpoint_map(controller, bus.last_setpoint[controller],
                             np.zeros(msg.CONTROLLER_JOINTS[controller]), enc.seq)
    m.update(fields)
    return m


def test_invalid_setpoints_are_rejected(emulator: EmulatorLauncher) -> None:
    """NaN, Inf and a wrong array length: rejected_invalid, and the emulator carries on."""
    bus = emulator(NO_OBJECT)
    hold_p = bus.start_running(["puma"])["puma"]
    hold(bus, 5)
    nan_q = [float(x) for x in hold_p]
    nan_q[1] = math.nan
    inf_qd = [0.0] * 6
    inf_qd[3] = math.inf
    five = [float(x) for x in hold_p[:5]]
    bad = [
        ("NaN", lambda: bus.send_raw("puma", crafted_setpoint(bus, "puma", {"q": nan_q}))),
        ("Inf", lambda: bus.send_raw("puma", crafted_setpoint(bus, "puma", {"qdot": inf_qd}))),
        ("5 joints", lambda: bus.send_raw("puma", crafted_setpoint(bus, "puma", {"q": five}))),
    ]
    delta, worst = run_rejections(bus, bad)
    report("rejections (invalid)", max_encoder_counts=worst, **delta)
    assert delta["rejected_invalid"] == 3
    assert delta["rejected_limits"] == delta["rejected_stale"] == delta["rejected_mode"] == 0
    assert delta["received"] == delta["sent"]
    assert delta["applied"] == delta["sent"] - 3
    assert worst <= 2.0 + 1e-9


def test_setpoint_naming_another_controller_is_invalid(emulator: EmulatorLauncher) -> None:
    """A well-formed set-point on ctrl/puma/setpoint that says controller hand_a (6 joints
    too): received, rejected_invalid (SPEC: every set-point received counts in `received`,
    then in exactly one of applied or a rejected_* counter)."""
    bus = emulator(NO_OBJECT)
    bus.start_running(["puma"])
    hold(bus, 5)
    bad = [("other controller",
            lambda: bus.send_raw("puma", crafted_setpoint(bus, "puma", {"controller": "hand_a"})))]
    delta, worst = run_rejections(bus, bad)
    report("rejections (other controller)", max_encoder_counts=worst, **delta)
    assert delta["rejected_invalid"] == 1
    assert delta["applied"] == delta["sent"] - 1
    assert delta["received"] == delta["sent"]
    assert worst <= 2.0 + 1e-9


def test_undecodable_command_is_ignored(emulator: EmulatorLauncher) -> None:
    """A ControllerCommand that does not decode (an unknown command) is dropped; the
    controller and the process carry on (SPEC: decoding never raises past the receiver)."""
    bus = emulator(NO_OBJECT)
    bus.start_running(["puma"])
    hold(bus, 5)
    now = 1
    bad = {"v": 1, "sender": "servo_comm/pytest", "epoch": bus.epoch, "seq": 1, "t_ns": now,
           "origin_ns": now, "controller": "puma", "command": "explode", "reason": "test"}
    bus.send_raw_command("puma", bad)
    states = hold(bus, 30)
    assert bus.process is not None and bus.process.alive()
    assert states.get("puma") is None or states["puma"]["mode"] == "RUNNING"
    assert bus.latest_status("puma")["mode"] == "RUNNING"


# ---------------------------------------------------------------------------------------------
# 4. Watchdog, SAFE_HOLD, reset


def test_watchdog_stop_standstill_and_reset(emulator: EmulatorLauncher) -> None:
    decel = 4.0
    bus = emulator(NO_OBJECT, f"emulator.arm_decel_rad_s2={decel}")
    hold0 = bus.start_running(["puma"])
    j = 0  # puma1 at half its velocity limit
    v0 = 0.5 * VMAX[j]
    q = hold0["puma"].copy()
    qd = np.zeros(6)
    qd[j] = v0
    for _ in range(120):
        q = q.copy()
        q[j] += v0 * DT
        bus.step({"puma": (q, qd)})
    k_last = bus.ticks  # the tick the last valid set-point was applied with
    bus.tick(25)
    # the trip: its status comes at once (a mode change; statuses are never dropped)
    trip = bus.wait_status("puma", lambda s: s["mode"] == "SAFE_HOLD")
    assert trip["fault"] == "watchdog"
    k_trip = trip["tick"]
    ticks, modes = bus.series("puma", "mode", k_last + 1, bus.ticks)
    first_safe = min(int(k) for k, m in zip(ticks, modes, strict=True) if m == "SAFE_HOLD")
    report("watchdog", status_trip_after_ticks=k_trip - k_last,
           state_trip_after_ticks=first_safe - k_last, states_seen=len(ticks), of=25)
    assert k_trip - k_last in (20, 21)
    for k, m in zip(ticks, modes, strict=True):  # every tick's state: never earlier
        assert m == ("SAFE_HOLD" if k >= k_trip else "RUNNING"), (k, m)
    # the stop: decelerate within the limit, then stand still
    stop_ticks = math.ceil((v0 / decel + 0.05) / DT)
    standstill = None
    while standstill is None:
        bus.tick()
        assert bus.ticks < k_trip + 10 * stop_ticks, "no standstill"
        standstill = bus.find_status("puma", lambda s: s["mode"] == "SAFE_HOLD"
                                     and s["standstill"])
    k_still = standstill["tick"]
    ticks, q_cmd = bus.series("puma", "q_cmd", k_last - 2, k_still - 1)
    three = ticks[2:] - ticks[:-2] == 2
    accel = (np.diff(q_cmd, 2, axis=0) / DT**2)[three]
    two = np.diff(ticks) == 1
    vel_cmd = (np.diff(q_cmd, axis=0) / DT)[two]
    stopped = ticks[1:][two][np.all(np.abs(vel_cmd) < 1e-12, axis=1)]
    # the tick the command stopped: the standstill's own if the joints were already still when
    # the deceleration ended (the standstill tick snaps the command to the measured position)
    stop_tick = int(stopped.min()) if stopped.size else k_still
    # at standstill the command becomes the measured position (SPEC: "then holds the measured
    # position"): that last step is not part of the deceleration
    at_still = bus.state("puma", k_still)
    snap = math.nan if at_still is None else float(np.abs(at_still["q_cmd"] - q_cmd[-1]).max())
    # every joint's measured speed over 20 ticks (encoder), from the trip to the standstill
    slow_ticks, fast_ticks = [], []
    for k in range(k_trip, k_still + 1):
        now, back = bus.system(k), bus.system(k - 20)
        if now is not None and back is not None:
            fast = np.abs(now - back).max() / (20 * DT) >= 0.01
            (fast_ticks if fast else slow_ticks).append(k)
    slow_after = (max(fast_ticks) + 1 if fast_ticks else k_trip) - k_trip
    report("safe hold", max_decel=float(np.abs(accel).max()), decel_limit=decel,
           command_stopped_after_ms=float(stop_tick - k_trip),
           expected_ms=v0 / decel * 1e3, speed_below_0_01_after_ms=float(slow_after),
           allowed_ms=float(stop_ticks), standstill_after_ms=float(k_still - k_trip),
           standstill_snap_mrad=snap * 1e3)
    assert np.abs(accel).max() <= decel * (1 + 1e-9) + 1e-6
    assert np.abs(np.abs(accel).max() - decel) < 1e-6  # it does decelerate at the limit
    assert abs(stop_tick - k_trip - v0 / decel / DT) <= 2
    assert slow_after <= stop_ticks
    # drift over 5 s of ticks at standstill
    q_still = ref_q(bus, k_still)
    bus.advance(5000)
    drift = np.abs(ref_q(bus, bus.ticks) - q_still).max()
    report("standstill drift", drift_mrad=float(drift * 1e3), lost_ticks=len(bus.lost_ticks))
    assert drift < 1e-3
    # latched: set-points are refused, nothing moves
    before = bus.counters("puma")
    hold_q = np.asarray(before["hold_q"])
    q_ref = ref_q(bus, bus.ticks)
    nudged = hold_q.copy()
    nudged[j] += 1e-3
    worst = 0.0
    for i in range(60):
        if i < 20:
            bus.send_setpoint("puma", hold_q if i % 2 else nudged)
        state = bus.tick().get("puma")
        assert state is None or state["mode"] == "SAFE_HOLD"
        worst = max(worst, worst_counts(bus, bus.ticks, q_ref))
    after = bus.counters("puma")
    report("safe hold latched", rejected_mode=after["rejected_mode"] - before["rejected_mode"],
           max_encoder_counts=worst)
    assert after["rejected_mode"] - before["rejected_mode"] == 20
    assert before["applied"] == 121  # the first set-point and the 120 of the ramp, all of them
    assert after["applied"] == before["applied"]
    assert after["mode"] == "SAFE_HOLD" and after["fault"] == "watchdog"
    assert worst <= 2.0 + 1e-9
    # reset at standstill -> READY (status at once), first set-point = hold_q -> RUNNING
    k_reset = bus.ticks
    bus.command("puma", "reset", "test: reset after the watchdog")
    ready = None
    for _ in range(20):
        bus.tick()
        ready = bus.find_status("puma", lambda s: s["mode"] == "READY", since=k_reset + 1)
        if ready is not None:
            break
    assert ready is not None, "the reset was not accepted"
    assert ready["fault"] == "none"
    hold_q = np.asarray(ready["hold_q"])
    assert np.abs(hold_q - ref_q(bus, ready["tick"])[sl("puma")]).max() <= 2 * RES[:6].max()
    # in READY a first set-point 3 counts away from hold_q is refused (bumpless start)
    away = hold_q.copy()
    away[j] += 3 * RES[j]
    mode_before = bus.latest_status("puma")["rejected_mode"]
    bus.send_setpoint("puma", away)
    assert next_state(bus)["mode"] == "READY"
    status = bus.counters("puma")
    assert status["mode"] == "READY" and status["rejected_mode"] == mode_before + 1
    applied = status["applied"]
    state = bus.step({"puma": (hold_q, None)}).get("puma")
    if state is not None:
        assert state["mode"] == "RUNNING"
        np.testing.assert_array_equal(state["q_cmd"], hold_q)
    running = bus.wait_status("puma", lambda s: s["mode"] == "RUNNING", since=bus.ticks)
    assert running["applied"] == applied + 1
    assert running["fault"] == "none"


# ---------------------------------------------------------------------------------------------
# 5. Duplicates and reordering


def next_state(bus: LockstepClient, controller: str = "puma") -> Message:
    """The controller's state of the next tick; if it was lost, that of the tick after (no
    set-point in between: the state shows the same set-point)."""
    for _ in range(3):
        state = bus.tick().get(controller)
        if state is not None:
            return state
    raise AssertionError("three states lost in a row")


def test_duplicate_and_reordered_setpoints_are_stale(emulator: EmulatorLauncher) -> None:
    bus = emulator(NO_OBJECT)
    initial = bus.wait_status("puma", lambda s: s["mode"] == "READY")
    assert initial["received"] == 0 and initial["applied"] == 0
    hold0 = bus.start_running(["puma"])  # seq 1, applied
    base = hold0["puma"]
    enc = bus.sp_enc["puma"]
    epoch = enc.epoch

    def q_of(seq: int) -> np.ndarray:  # each set-point's position encodes its seq
        q = base.copy()
        q[0] += 1e-5 * seq
        return q

    # the seqs sent before each tick, in this order
    # (at most two per tick: a burst of express DROP messages can lose its third one)
    plan = [[2], [3], [3], [5], [4], [6], [6, 6], [8, 7], [9], [2], [10, 12], [11], [13],
            [13, 14], [1], [15], [15], [17, 16], [16], [18], [18, 19], [18]]
    latest, applied, stale, sent = 1, 1, 0, 1
    previous_seq = 1
    for seqs in plan:
        for seq in seqs:
            bus.send_setpoint("puma", q_of(seq), seq=seq)
            sent += 1
            if seq > latest:
                latest, applied = seq, applied + 1
            else:
                stale += 1
        state = next_state(bus)
        assert state["setpoint_seq"] >= previous_seq  # never decreases
        previous_seq = state["setpoint_seq"]
        assert state["setpoint_seq"] == latest, seqs
        assert np.abs(state["q_cmd"] - q_of(latest)).max() < 1e-12  # the newest one's q
    # an older epoch of the same sender, a newer one, another sender: foreign, never adopted
    foreign = 0
    for other in (epoch - 1, epoch + 1):
        bus.send_setpoint("puma", q_of(latest + 1), seq=latest + 1, epoch=other)
        sent, foreign = sent + 1, foreign + 1
        state = next_state(bus)
    assert state["setpoint_seq"] == latest
    assert np.abs(state["q_cmd"] - q_of(latest)).max() < 1e-12
    # the rest of the way to a periodic status with numbered set-points after the newest
    enc.seq = latest
    bus.last_setpoint["puma"] = q_of(latest)
    t_before = bus.ticks
    status = bus.counters("puma", bus.hold_setpoints)
    keep = bus.ticks - t_before
    sent, applied = sent + keep, applied + keep
    report("duplicates", sent=sent, applied=status["applied"], expected_applied=applied,
           rejected_stale=status["rejected_stale"], expected_stale=stale,
           rejected_foreign=status["rejected_foreign"], expected_foreign=foreign)
    assert status["received"] == sent
    assert status["applied"] == applied
    assert status["rejected_stale"] == stale
    assert status["rejected_foreign"] == foreign
    assert (status["owner"], status["owner_epoch"]) == (lockstep.SENDER, epoch)
    assert status["rejected_invalid"] == status["rejected_limits"] == 0
    assert status["rejected_mode"] == 0
    assert status["mode"] == "RUNNING"


# ---------------------------------------------------------------------------------------------
# 6. Contact, sensors

STIFFNESS = 1e4  # N/m, the plane's (set explicitly below)
F1_FLEX2 = 8  # system index of f1_flex2


def plane_overrides(point: np.ndarray, normal: np.ndarray) -> list[str]:
    return [f"world.plane.point={toml(point)}", f"world.plane.normal={toml(normal)}",
            f"world.plane.stiffness={STIFFNESS!r}", "world.plane.damping=0.0"]


def finger_plane(gap: float = 0.002) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A plane `gap` in front of fingertip 1 at the start posture, facing the hand (outward
    normal n towards the robot, mostly -x), and the posture that pushes tip 1 into it: f1_flex2
    from 1.4 to 1.0 rad (tip 1 moves +x, away from the palm; every other fingertip and the
    palm stay >= 3 mm on the free side). Returns (point, normal, target q)."""
    q0 = MODEL.q0.copy()
    normal = np.array([-1.0, 0.0, 0.2])
    normal /= np.linalg.norm(normal)
    tips, _, palm = frames(q0)
    point = tips[0, :3, 3] - gap * normal
    target = q0.copy()
    target[F1_FLEX2] -= 0.4
    tips_t, _, palm_t = frames(target)
    assert -normal @ (tips_t[0, :3, 3] - point) > 0.01  # the command goes 10 mm beyond
    for p in (tips[1, :3, 3], tips[2, :3, 3], palm, tips_t[1, :3, 3], tips_t[2, :3, 3], palm_t):
        assert normal @ (p - point) > 0.003
    return point, normal, target


def press_finger(bus: LockstepClient, target: np.ndarray, hold_ticks: int = 300) -> range:
    """RUNNING, ramp hand_a to `target` (2 rad/s), hold; returns the ticks of the hold."""
    bus.start_running(["hand_a"])
    move(bus, {"hand_a": target[sl("hand_a")]}, 200)
    first = bus.ticks + 1
    hold(bus, hold_ticks)
    return range(first, bus.ticks + 1)


def rotate_to_sensor(q: np.ndarray, tips_F: np.ndarray, palm_F: np.ndarray
                     ) -> tuple[np.ndarray, np.ndarray]:
    """Base-frame forces -> each sensor's frame (fingertip link frames, palm frame)."""
    tip_frames, flange, _ = frames(q)
    tips = np.array([tip_frames[i, :3, :3].T @ tips_F[3 * i:3 * i + 3] for i in range(3)])
    return tips, flange[:3, :3].T @ palm_F


def truth_and_samples(bus: LockstepClient, ticks: Sequence[int]
                      ) -> list[tuple[int, Message, Message]]:
    """(tick, GroundTruth, SensorSample) of the ticks whose two messages came (both streams
    drop under congestion; nearly all come)."""
    bus.settle()
    got = [(k, bus.truth[k], bus.sensors[k]) for k in ticks if k in bus.truth and k in bus.sensors]
    assert len(got) >= 0.9 * len(ticks)
    return got


def noise_stats(residual: np.ndarray, sigma: float) -> dict[str, float]:
    r = residual.reshape(-1) / sigma
    return {"max_sigma": float(np.abs(r).max()), "beyond_4_sigma": float(np.mean(np.abs(r) > 4)),
            "std_sigma": float(r.std())}


def test_fingertip_contact_force_matches_the_plane(emulator: EmulatorLauncher) -> None:
    point, normal, target = finger_plane()
    bus = emulator(NO_OBJECT, *plane_overrides(point, normal))
    sigma = 0.02  # the default sensor noise
    ticks = press_finger(bus, target)
    settled = ticks[100:]
    worst_model = depth_max = 0.0
    forces, residuals = [], []
    for _, truth, sample in truth_and_samples(bus, settled):
        q = truth["q"]
        tips, _, _ = frames(q)
        depth = -normal @ (tips[0, :3, 3] - point)
        expected = STIFFNESS * max(depth, 0.0) * normal
        f1 = truth["tips"][:3]
        worst_model = max(worst_model, float(np.abs(f1 - expected).max()))
        depth_max = max(depth_max, float(depth))
        forces.append(np.linalg.norm(f1))
        assert np.all(truth["tips"][3:] == 0.0) and np.all(truth["palm"] == 0.0)
        sensed_tips, sensed_palm = rotate_to_sensor(q, truth["tips"], truth["palm"])
        residuals.append(np.concatenate([sample["tips"] - sensed_tips.ravel(),
                                         sample["palm"] - sensed_palm]))
        assert np.all(sample["saturated"] == 0)
    res = np.array(residuals)
    stats = noise_stats(res, sigma)
    mean_res = np.abs(res.mean(axis=0)).max()
    report("fingertip contact", force_N=float(np.mean(forces)), penetration_mm=depth_max * 1e3,
           model_error_N=worst_model, mean_residual_N=float(mean_res), **stats)
    assert min(forces) > 1.0  # really pressing
    assert worst_model < 1e-6  # F = k * penetration * n, exactly (no damping)
    assert 0.0 < depth_max < 0.005  # does not pass through: ~F / k
    assert depth_max == pytest.approx(max(forces) / STIFFNESS, rel=1e-6)
    assert mean_res < 4 * sigma / math.sqrt(len(res))
    assert stats["beyond_4_sigma"] < 0.005 and stats["max_sigma"] < 6.0
    assert 0.85 < stats["std_sigma"] < 1.15
    # the fingertip is at rest against the surface
    v = np.abs(np.asarray(truth["qdot"])[F1_FLEX2])  # the last one
    assert v < 1e-3


def test_palm_contact(emulator: EmulatorLauncher) -> None:
    """The fingertips lead the palm by 69 mm at the start posture, so the fingers are curled
    back first (flex1 1.7, flex2 2.0: the tips 13 mm behind the palm centre along the flange's
    z); a plane 2 mm beyond the palm centre, facing it; the Puma translates the palm 3 mm
    along the flange's z (6x6 Jacobian of palm position and flange orientation)."""
    start = MODEL.q0.copy()
    for f in range(3):
        start[6 + 3 * f + 1], start[6 + 3 * f + 2] = 1.7, 2.0
    tips, flange, palm = frames(start)
    z = flange[:3, 2]
    gap = 0.002
    point, normal = palm + gap * z, -z
    jac = np.zeros((6, 6))
    eps = 1e-6
    for j in range(6):
        q = start.copy()
        q[j] += eps
        _, fl, pa = frames(q)
        jac[:3, j] = (pa - palm) / eps
        rot = fl[:3, :3] @ flange[:3, :3].T
        jac[3:, j] = np.array([rot[2, 1] - rot[1, 2], rot[0, 2] - rot[2, 0],
                               rot[1, 0] - rot[0, 1]]) / (2 * eps)
    travel = 0.003  # 1 mm into the plane: 10 N, well inside the palm sensor's range
    dq = np.linalg.solve(jac, np.concatenate([travel * z, np.zeros(3)]))
    target = start.copy()
    target[:6] += dq
    tips_t, _, palm_t = frames(target)
    for t in (tips, tips_t):
        for i in range(3):
            assert normal @ (t[i, :3, 3] - point) > 0.003  # the fingertips stay clear
    assert -normal @ (palm_t - point) == pytest.approx(travel - gap, abs=1e-4)
    bus = emulator(NO_OBJECT, f"emulator.start={toml(start)}", *plane_overrides(point, normal))
    bus.start_running(["puma"])
    move(bus, {"puma": target[:6]}, 300)
    first = bus.ticks + 1
    hold(bus, 200)
    forces, readings, worst_model = [], [], 0.0
    for _, truth, sample in truth_and_samples(bus, range(first + 100, bus.ticks + 1)):
        _, _, palm_k = frames(truth["q"])
        depth = -normal @ (palm_k - point)
        worst_model = max(worst_model, float(np.abs(truth["palm"] - STIFFNESS * max(depth, 0)
                                                    * normal).max()))
        _, sensed = rotate_to_sensor(truth["q"], truth["tips"], truth["palm"])
        forces.append(float(np.linalg.norm(truth["palm"])))
        readings.append((np.linalg.norm(sample["palm"]), np.abs(sample["palm"] - sensed).max()))
        assert np.all(truth["tips"] == 0.0)
    reading = np.array(readings)
    report("palm contact", palm_force_N=float(np.mean(forces)),
           palm_reading_N=float(reading[:, 0].mean()), model_error_N=worst_model,
           max_residual_N=float(reading[:, 1].max()))
    assert min(forces) > 1.0
    assert reading[:, 0].min() > 1.0  # the palm sensor responds
    assert worst_model < 1e-6
    assert reading[:, 1].max() < 6 * 0.02


@pytest.fixture(scope="module")
def noisy_sensors(module_launcher: EmulatorLauncher) -> Iterator[LockstepClient]:
    """One emulator at rest (READY, nothing in contact) with noise 0.5 N and a bias."""
    bus = module_launcher(NO_OBJECT, "emulator.sensors.noise_N=0.5",
                          "emulator.sensors.bias_N=[1.0, -2.0, 0.5]")
    yield bus


BIAS = np.array([1.0, -2.0, 0.5])


def rest_samples(bus: LockstepClient, ticks: int = 600) -> np.ndarray:
    """(n, 12) readings (tips 1-3, palm) of `ticks` ticks at rest; the truth is zero force."""
    first = bus.ticks + 1
    bus.advance(ticks)
    bus.settle()
    rows = []
    for k in range(first, bus.ticks + 1):
        sample = bus.sensors.get(k)
        if sample is None:
            continue  # dropped in a burst (advance): not needed
        assert np.all(sample["saturated"] == 0)
        rows.append(np.concatenate([sample["tips"], sample["palm"]]))
    for truth in (bus.truth[k] for k in range(first, bus.ticks + 1) if k in bus.truth):
        assert np.all(truth["tips"] == 0.0) and np.all(truth["palm"] == 0.0)
    assert len(rows) >= 500
    return np.array(rows)


def test_sensor_noise_std(noisy_sensors: LockstepClient) -> None:
    x = rest_samples(noisy_sensors)
    std = x.std(axis=0, ddof=1)
    report("sensor noise", samples=len(x), std_min=float(std.min()), std_max=float(std.max()))
    assert np.all(np.abs(std / 0.5 - 1) < 0.15)


def test_sensor_bias(noisy_sensors: LockstepClient) -> None:
    x = rest_samples(noisy_sensors)
    mean = x.mean(axis=0)
    expected = np.tile(BIAS, 4)  # each sensor's own frame
    err = np.abs(mean - expected) / (0.5 / math.sqrt(len(x)))
    report("sensor bias", samples=len(x), mean=np.round(mean, 3).tolist(),
           worst_error_in_sigma_over_sqrt_n=float(err.max()))
    assert np.all(err < 4.0)


def test_sensor_saturation(emulator: EmulatorLauncher) -> None:
    point, normal, target = finger_plane()
    sat = 0.5
    bus = emulator(NO_OBJECT, *plane_overrides(point, normal),
                   f"emulator.sensors.saturation_N={sat}")
    ticks = press_finger(bus, target, hold_ticks=150)
    clipped = 0
    pairs = truth_and_samples(bus, ticks[50:])
    for _, truth, sample in pairs:
        sensed, _ = rotate_to_sensor(truth["q"], truth["tips"], truth["palm"])
        reading = sample["tips"].reshape(3, 3)
        assert np.linalg.norm(truth["tips"][:3]) > 2 * sat
        assert np.all(np.abs(reading) <= sat)
        big = np.abs(sensed[0]) > sat + 6 * 0.02
        assert np.any(big)
        np.testing.assert_array_equal(reading[0][big], np.sign(sensed[0][big]) * sat)
        clipped += int(big.sum())
        assert sample["saturated"].tolist() == [1, 0, 0, 0]
    report("sensor saturation", clipped_components=clipped, samples=len(pairs))
