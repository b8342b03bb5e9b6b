"""The supervisor boards' pure parts, called directly (no bus): numbers, not mocks."""

from __future__ import annotations

import numpy as np
import pytest

from handarm import config
from handarm.kinematics import models
from handarm.sim import runner
from handarm.sim.scenarios import puma_finger_line
from handarm.supervisor.board_params import ForceAcqParams, ServoCommParams
from handarm.supervisor.force_acq import FAULT, ForceFilter, sensor_frames
from handarm.supervisor.kinematics_board import Kinematics, decimation
from handarm.supervisor.servo_comm import Assembly, SetpointGuard, Supervisor
from handarm.supervisor.task import Task, TaskError, parse, to_toml

HAND_ARM = models.get("hand-arm")
LINE = Task(name="line", kind="line", model="puma-finger", behaviour="finger-first",
            direction=(0.0, 1.0, 0.0), length_m=0.15, duration_s=5.0, hold_s=1.0)


# ------------------------------------------------------------------------- kinematics board


def test_kinematics_core_reproduces_the_simulation() -> None:
    """Closed on an ideal manipulator (q_s integrates itself), the board's core is the
    simulation of Figs. 11-13, step for step."""
    cfg = config.Config()
    sim = runner.run(puma_finger_line(cfg)[1])  # the modified (finger-first) scheme
    core = Kinematics(cfg.solver, LINE)
    core.seed(HAND_ARM.q0)
    steps = len(sim.t)
    errors, latch = np.zeros(steps), None
    for k in range(steps):
        r = core.step(np.zeros(3))
        errors[k] = np.linalg.norm(r.x_d - r.diag.x)
        if latch is None and r.diag.latched:
            latch = core.task_t - cfg.solver.dt
    sim_errors = np.linalg.norm(sim.x_d - sim.x, axis=1)
    assert errors.max() == pytest.approx(sim_errors.max(), rel=1e-6)
    assert latch == pytest.approx(float(sim.t[np.argmax(sim.flags["latched"])]), abs=1e-9)
    assert np.abs(core.q[:9] - (sim.q[-1] + cfg.solver.dt * sim.qdot[-1])).max() < 1e-9
    assert np.all(core.q[9:] == HAND_ARM.q0[9:])  # the joints outside the model are held


def test_kinematics_seed_is_bumpless_and_task_starts_from_the_setpoint() -> None:
    core = Kinematics(config.Config().solver, LINE)
    held = HAND_ARM.q0 + 1e-3
    core.seed(held)
    r = core.step(np.zeros(3))
    assert np.abs(r.q - held).max() < 2.0 * 1e-3 * 6.0  # one step at most qdot_max * T
    assert r.x_d == pytest.approx(models.get("puma-finger").task(held[:9]), abs=1e-12)


def test_a_task_under_way_resumes_after_a_reset_without_a_jump() -> None:
    """Estop at 2 s, the held position 5 mm short of x_d: x_d restarts at f(q_held), the
    offset fades out (resume_s), and the line still ends where it was going."""
    cfg = config.Config()
    pf = models.get("puma-finger")
    core = Kinematics(cfg.solver, LINE, resume_s=0.2)
    core.seed(HAND_ARM.q0)
    for _ in range(2000):
        core.step(np.zeros(3))
    x_before = core.reference(core.task_t).x.copy()
    held = core.q.copy()
    held[0] -= 5e-3 / 0.7  # the arm braked ~5 mm short (joint 1, 0.7 m of reach)
    core.seed(held)
    x_held = pf.task(held[:9])
    assert core.reference(core.task_t).x == pytest.approx(x_held, abs=1e-12)  # no jump
    assert np.linalg.norm(x_held - x_before) > 3e-3
    r = core.step(np.zeros(3))
    assert np.abs(r.q - held).max() < 1e-3 * 6.0  # one step at most qdot_max * T
    assert r.diag.e_norm < 1e-4  # nothing to catch up with at once
    while not core.law.done(core.task_t):
        core.step(np.zeros(3))
    for _ in range(round(4 * 0.2 / cfg.solver.dt)):  # the offset is gone (e^-4 of 5 mm)
        core.step(np.zeros(3))
    goal = pf.task(HAND_ARM.q0[:9]) + np.array([0.0, 0.15, 0.0])
    assert core.reference(core.task_t).x == pytest.approx(goal, abs=1e-9)


def test_a_task_the_model_cannot_do_is_refused_and_changes_nothing() -> None:
    core = Kinematics(config.Config().solver, LINE)
    with pytest.raises(TaskError, match="point task model"):
        core.set_task(Task(name="push", kind="force", model="hand-arm", force_N=1.0))
    with pytest.raises(TaskError, match="direction needs"):
        core.set_task(Task(name="bad", kind="line", model="hand-arm", length_m=0.1,
                           duration_s=1.0, direction=(0.0, 1.0)))
    assert core.task is LINE


def test_behaviour_change_is_validated() -> None:
    core = Kinematics(config.Config().solver, LINE)
    core.set_behaviour("arm-only")
    assert core.params.behaviour == "arm-only"
    with pytest.raises(ValueError):
        core.set_behaviour("sideways")


def test_decimation() -> None:
    assert decimation(1000.0, 1e-3) == 1
    assert decimation(250.0, 1e-3) == 4
    with pytest.raises(ValueError, match="must divide"):
        decimation(300.0, 1e-3)


def test_task_text_round_trip_and_errors() -> None:
    assert parse(to_toml(LINE)) == LINE
    for text, match in (("kind = 'spiral'", "kind"), ("lenght_m = 1.0", "unknown key"),
                        ("kind = 'line'", "length_m > 0"), ("direction = [0, 'a', 0]", "list"),
                        ("behaviour = 'sideways'", "behaviour"), ("= 3", "not TOML")):
        with pytest.raises(TaskError, match=match):
            parse(text)


# ------------------------------------------------------------------------- servo_comm


def _state(c: str, tick: int, mode: str = "RUNNING", epoch: int = 7) -> dict:
    n = {"puma": 6, "hand_a": 6, "hand_b": 3}[c]
    return {"controller": c, "tick": tick, "mode": mode, "q": np.full(n, 0.1),
            "qdot": np.zeros(n), "q_cmd": np.full(n, 0.2), "origin_ns": 1000 + tick,
            "epoch": epoch}


def test_assembly_publishes_a_tick_once_all_three_hold_it() -> None:
    a = Assembly()
    assert a.add(_state("puma", 5)) is None
    assert a.add(_state("hand_a", 5)) is None
    assert a.add(_state("hand_b", 5, "READY")) == 5
    assert a.add(_state("hand_b", 5)) is None  # a duplicate is not published twice
    assert a.origin_ns == 1005 and a.modes_text() == "RUNNING,RUNNING,RUNNING"
    assert np.all(a.q == 0.1) and np.all(a.q_cmd == 0.2)


def test_assembly_starts_over_when_the_hardware_restarts() -> None:
    a = Assembly()
    for c in ("puma", "hand_a", "hand_b"):
        a.add(_state(c, 5000))
    assert [a.add(_state(c, 3, epoch=8)) for c in ("puma", "hand_a", "hand_b")] == [
        None, None, 3]  # a new epoch: its ticks from 0 are published
    assert a.add(_state("puma", 2, epoch=8)) is None  # an old tick of the new epoch is not


def test_guard_refuses_limits_speed_and_jumps() -> None:
    g = SetpointGuard(HAND_ARM.qlim, HAND_ARM.qdot_max, 1e-3, 1.05)
    q, qd = HAND_ARM.q0.copy(), np.zeros(15)
    assert g.check(10, q, qd) is None
    step = HAND_ARM.qdot_max[0] * 1e-3
    assert g.check(11, q + np.r_[step, np.zeros(14)], qd) is None
    assert "jumps" in g.check(12, q + np.r_[3 * step, np.zeros(14)], qd)
    assert g.check(14, q + np.r_[3 * step, np.zeros(14)], qd) is None  # 3 ticks later: fine
    # at a 4-tick set-point period, a late cycle's set-point one tick after: 4 ticks' worth
    assert g.check(15, q + np.r_[7 * step, np.zeros(14)], qd, period_ticks=4) is None
    assert "jumps" in g.check(16, q + np.r_[12 * step, np.zeros(14)], qd, period_ticks=4)
    g.forget()
    assert g.check(14, q + np.r_[3 * step, np.zeros(14)], qd) is None
    fast = qd.copy()
    fast[2] = 2.0 * HAND_ARM.qdot_max[2]
    assert "velocity" in g.check(15, q, fast)
    out = q.copy()
    out[7] = HAND_ARM.qlim[1, 7] + 1e-6
    assert "outside" in g.check(15, out, qd)
    assert "not after" in g.check(14, q, qd)


def _live(s: Supervisor, now: float) -> None:
    s.alive |= {"puma", "hand_a", "hand_b", "force_acq", "kinematics"}
    s.seen |= s.alive
    for c in ("puma", "hand_a", "hand_b"):
        s.last_state_s[c] = now


def test_supervisor_modes_fault_estop_and_reset() -> None:
    s = Supervisor(ServoCommParams())
    assert s.update(0.0) == [] and s.mode == "STARTING"
    _live(s, 0.0)
    s.controller_modes.update(puma="READY", hand_a="READY", hand_b="READY")
    assert s.update(0.0) == [] and s.mode == "READY"
    s.controller_modes.update(puma="RUNNING", hand_a="RUNNING", hand_b="RUNNING")
    s.update(0.01)
    assert s.mode == "RUNNING"
    s.controller_modes["hand_b"], s.controller_faults["hand_b"] = "SAFE_HOLD", "watchdog"
    commands = s.update(0.02)
    assert s.mode == "SAFE_HOLD" and s.fault == "controller hand_b: watchdog"
    assert sorted(commands) == [("hand_a", "estop", s.fault), ("puma", "estop", s.fault)]
    assert s.update(0.03) == []  # estops repeat at most every 100 ms
    s.controller_modes.update(puma="SAFE_HOLD", hand_a="SAFE_HOLD")
    s.alive.discard("kinematics")
    nonce = s.reset_nonce
    assert nonce != 0
    assert "board kinematics" in s.request_reset(0.04, nonce)  # the cause must be gone first
    s.alive.add("kinematics")
    _live(s, 0.05)
    assert s.request_reset(0.05, nonce) is None
    assert s.reset_nonce not in (0, nonce)  # taken: the next reset needs the next nonce
    assert len(s.update(0.05)) == 3 and s.mode == "SAFE_HOLD"  # reset sent to all three
    s.controller_modes.update(puma="READY", hand_a="READY", hand_b="READY")
    s.update(0.06)
    assert s.mode == "READY" and s.fault == ""


def test_a_reset_needs_this_holds_nonce_once_and_no_recorded_one() -> None:
    drawn = iter(range(101, 200))
    s = Supervisor(ServoCommParams(), nonces=lambda: next(drawn))
    _live(s, 0.0)
    s.controller_modes.update(puma="RUNNING", hand_a="RUNNING", hand_b="RUNNING")
    s.update(0.0)
    assert s.mode == "RUNNING" and s.reset_nonce == 0
    s.trip("operator estop")
    assert s.reset_nonce == 101
    s.controller_modes.update(puma="SAFE_HOLD", hand_a="SAFE_HOLD", hand_b="SAFE_HOLD")
    for wrong in (0, 100, 102):  # none, an older hold's, a guess
        assert "nonce" in s.request_reset(0.01, wrong) and s.reset_nonce == 101
    assert s.request_reset(0.01, 101) is None and s.reset_nonce == 102
    assert "nonce 101 is not" in s.request_reset(0.02, 101)  # the same reset, replayed
    s.controller_modes.update(puma="READY", hand_a="READY", hand_b="READY")
    s.update(0.03)
    assert s.mode == "READY"
    s.controller_modes.update(puma="RUNNING", hand_a="RUNNING", hand_b="RUNNING")
    s.update(0.04)
    s.trip("operator estop")  # a later hold: every earlier nonce is void
    assert s.reset_nonce == 103
    assert all("nonce" in s.request_reset(0.05, n) for n in (101, 102))
    assert "nothing to reset" in Supervisor(ServoCommParams()).request_reset(0.0, 0)


def test_supervisor_trips_on_a_lost_board_and_a_silent_controller() -> None:
    s = Supervisor(ServoCommParams(state_timeout_s=0.1))
    _live(s, 0.0)
    s.controller_modes.update(puma="RUNNING", hand_a="RUNNING", hand_b="RUNNING")
    s.update(0.0)
    s.alive.discard("force_acq")
    s.update(0.01)
    assert s.fault == "board force_acq lost"
    s = Supervisor(ServoCommParams(state_timeout_s=0.1))
    _live(s, 0.0)
    s.controller_modes.update(puma="RUNNING", hand_a="RUNNING", hand_b="RUNNING")
    s.update(0.0)
    s.last_state_s["puma"] = 0.0
    for c in ("hand_a", "hand_b"):
        s.last_state_s[c] = 0.2
    s.update(0.2)
    assert s.mode == "SAFE_HOLD" and s.fault.startswith("controller puma silent for 200")


def test_supervisor_times_out_a_silent_heartbeat_at_3_5_periods() -> None:
    s = Supervisor(ServoCommParams())
    _live(s, 0.0)
    s.controller_modes.update(puma="RUNNING", hand_a="RUNNING", hand_b="RUNNING")
    for role in ("emulator", "force_acq", "kinematics"):
        s.heartbeats[role] = (0.0, 0.05)
    for now in (0.05, 0.1, 0.17):  # 170 ms: under 3.5 periods of 50 ms
        _live(s, now)
        s.heartbeats["emulator"] = s.heartbeats["force_acq"] = (now, 0.05)
        s.update(now)
        assert s.mode == "RUNNING", s.fault
    _live(s, 0.176)
    s.update(0.176)
    assert s.mode == "SAFE_HOLD"
    assert s.fault == "process kinematics silent: no heartbeat for 176 ms (period 50 ms)"
    assert "kinematics silent" in s.request_reset(0.18, s.reset_nonce)  # the cause remains


def test_supervisor_start_up_timeout_names_what_never_started() -> None:
    s = Supervisor(ServoCommParams(startup_timeout_s=10.0))
    s.alive |= {"puma", "hand_a", "hand_b", "force_acq"}
    s.seen |= s.alive
    s.update(0.0)
    s.update(9.9)
    assert s.mode == "STARTING"
    s.update(10.1)
    assert s.mode == "SAFE_HOLD"
    assert s.fault == "board kinematics never started (start-up timeout 10 s)"


# ------------------------------------------------------------------------- force_acq


def test_force_filter_tares_filters_and_rotates_into_the_base_frame() -> None:
    params = ForceAcqParams(cutoff_hz=30.0, tare_samples=10, frozen_samples=5)
    f = ForceFilter(params, 1e-3)
    data, R = HAND_ARM.make_data(), np.zeros((4, 3, 3))
    sensor_frames(HAND_ARM, data, HAND_ARM.q0, R)
    bias = np.array([[0.1, -0.2, 0.3]] * 4)
    f.tare()
    rng = np.random.default_rng(1)
    for _ in range(10):
        f.update(bias + rng.normal(0, 1e-3, (4, 3)), np.zeros(4), R)
    assert np.abs(f.bias - bias).max() < 2e-3
    F_base = np.array([0.0, 0.0, -2.0])  # pushing down on fingertip 1
    raw = bias.copy()
    raw[0] += R[0].T @ F_base  # what the sensor reads in its own frame
    for _ in range(200):  # 200 ms >> the 5.3 ms time constant
        forces, contact, faults = f.update(raw + rng.normal(0, 1e-4, (4, 3)), np.zeros(4), R)
    assert np.abs(forces[0] - F_base).max() < 5e-3
    assert contact.tolist() == [1, 0, 0, 0] and faults.tolist() == [0, 0, 0, 0]
    for _ in range(5):  # bit-identical readings: frozen
        _, _, faults = f.update(raw, np.array([0, 0, 1, 0]), R)
    assert faults.tolist() == [FAULT["frozen"], FAULT["frozen"], FAULT["saturated"],
                               FAULT["frozen"]]


def test_force_filter_step_response_matches_the_cutoff() -> None:
    f = ForceFilter(ForceAcqParams(cutoff_hz=30.0, frozen_samples=0), 1e-3)
    R = np.tile(np.eye(3), (4, 1, 1))
    f.update(np.zeros((4, 3)), np.zeros(4), R)
    tau = 1.0 / (2 * np.pi * 30.0)
    k = round(tau / 1e-3)
    for _ in range(k):
        forces, _, _ = f.update(np.ones((4, 3)), np.zeros(4), R)
    assert forces[0, 0] == pytest.approx(1.0 - np.exp(-k * 1e-3 / tau), abs=1e-9)


def test_force_alarms_reflex_on_one_unfiltered_sample_and_sensor_faults() -> None:
    f = ForceFilter(ForceAcqParams(reflex_N=18.0, frozen_samples=6), 1e-3)
    R = np.tile(np.eye(3), (4, 1, 1))
    rng = np.random.default_rng(2)
    for _ in range(50):
        f.update(rng.normal(0, 0.02, (4, 3)), np.zeros(4), R)
        assert f.alarm == ""
    spike = rng.normal(0, 0.02, (4, 3))
    spike[1] += [11.0, 11.0, 11.0]  # |F| 19 N on tip2: the low-pass would pass ~3.5 N of it
    forces, _, _ = f.update(spike, np.zeros(4), R)
    assert np.linalg.norm(forces[1]) < 5.0
    assert f.alarm.startswith("force reflex: tip2 |F| 19.")
    still = rng.normal(0, 0.02, (4, 3))
    for i in range(6):  # the first reading, then 5 bit-identical ones: the 6th is frozen
        f.update(still, np.zeros(4), R)
        assert (f.alarm == "sensor tip1 frozen") == (i == 5), (i, f.alarm)
    f.update(rng.normal(0, 0.02, (4, 3)), np.array([0, 0, 0, 1]), R)
    assert f.alarm == "sensor palm saturated"


def test_a_hold_seen_in_a_state_first_is_named_when_the_status_comes() -> None:
    s = Supervisor(ServoCommParams())
    _live(s, 0.0)
    s.controller_modes.update(puma="RUNNING", hand_a="RUNNING", hand_b="RUNNING")
    s.update(0.0)
    s.controller_modes["puma"] = "SAFE_HOLD"  # from its state; its status not yet drained
    s.update(0.01)
    assert s.fault == "controller puma: safe hold"
    s.refine("hand_a", "estop")  # another controller's status names nothing of this hold
    s.refine("puma", "watchdog")
    assert s.fault == "controller puma: watchdog"
    s.refine("puma", "estop")  # named once: the first cause stays
    assert s.fault == "controller puma: watchdog"
