"""The joint processors' servo law (plant.py, "Servo law") through the emulated hardware.

Set-points go in as servo_comm sends them (250 Hz, interpolated by the controllers), against
the plant's full Coulomb friction: a move in each direction ends within the hold tolerance
(4 encoder counts on the Puma, 2 on the fingers, where the PD alone may stick 13-117 counts
away),
the integrator never winds up at the torque limit, SAFE_HOLD clears it, and a reset after a
watchdog trip is bumpless.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from handarm.kinematics import models
from handarm.servo_emulator import plant
from handarm.servo_emulator.emulator_params import EmulatorParams
from handarm.servo_emulator.hardware import JOINTS, Hardware

pytestmark = pytest.mark.unit

PERIOD = 4  # ticks per set-point (250 Hz)
MOVE_TICKS, HOLD_TICKS = 600, 1000
HAND_ARM = models.get("hand-arm")
# joint -> (the move's amplitude in rad, the hold tolerance in encoder counts)
MOVES = {j: (0.1, 4) for j in range(6)} | {j: (0.2, 2) for j in range(6, 9)}


def owner(j: int) -> str:
    return next(c for c, idx in JOINTS.items() if j in idx)


class Sender:
    """servo_comm's set-points: each controller's held position, one joint's smooth move."""

    def __init__(self, hw: Hardware) -> None:
        self.hw, self.seq = hw, 0

    def send(self, name: str, q: np.ndarray, qdot: np.ndarray) -> str:
        self.seq += 1
        return self.hw.setpoint(name, {"sender": "servo_comm", "epoch": 1, "seq": self.seq,
                                       "q": q, "qdot": qdot, "origin_ns": 0}, 0)

    def run(self, ticks: int, goal: dict[str, np.ndarray],
            move: tuple[int, float, int] | None = None, start: int = 0) -> None:
        """`ticks` ticks holding `goal`; `move` = (joint, amplitude, ticks): that joint's
        minimum-jerk move from the goal over the first ticks (the goal moved to its end)."""
        for k in range(start, start + ticks):
            if k % PERIOD == 0:
                for name, q in goal.items():
                    q, qdot = q.copy(), np.zeros(len(q))
                    if move is not None:
                        j, amplitude, span = move
                        if j in JOINTS[name]:
                            i = j - JOINTS[name][0]
                            s = min(k / span, 1.0)
                            q[i] += amplitude * (10 * s ** 3 - 15 * s ** 4 + 6 * s ** 5)
                            qdot[i] = amplitude * (30 * s ** 2 - 60 * s ** 3 + 30 * s ** 4) \
                                / (span * 1e-3) if s < 1.0 else 0.0
                    assert self.send(name, q, qdot) == "applied"
            self.hw.tick()


def hardware() -> Hardware:
    """The hardware at the model's start posture, READY, without contact."""
    hw = Hardware(EmulatorParams(setpoint_period_s=PERIOD * 1e-3, plane_contact=False,
                                 held_object=False), None)
    hw.tick()
    return hw


def counts_off(hw: Hardware, target: np.ndarray) -> np.ndarray:
    return np.abs(hw.state.q_meas - target) / hw.plant_params.resolution


@pytest.mark.parametrize("direction", [1, -1], ids=["up", "down"])
@pytest.mark.parametrize("j", list(MOVES), ids=[HAND_ARM.joint_names[j] for j in MOVES])
def test_a_move_ends_within_the_hold_tolerance(j: int, direction: int) -> None:
    hw = hardware()
    goal = {name: c.hold_q.copy() for name, c in hw.controllers.items()}
    amplitude, tolerance = MOVES[j]
    amplitude *= direction
    target = np.concatenate(list(goal.values()))
    target[j] += amplitude
    sender = Sender(hw)
    sender.run(MOVE_TICKS + HOLD_TICKS, goal, (j, amplitude, MOVE_TICKS))
    off = counts_off(hw, target)
    assert off[j] <= tolerance, (off[j], tolerance)
    others = np.delete(np.arange(15), j)
    assert np.all(off[others] <= np.where(others < 6, 4, 2)), off
    # the PD alone leaves a dead band many times the tolerance: the rest of the law closed it
    p = hw.plant_params
    dead_band = min(p.coulomb_pos[j], -p.coulomb_neg[j]) / p.kp[j] / p.resolution[j]
    assert dead_band > 3 * tolerance


@pytest.mark.parametrize("trip", ["watchdog", "estop"])
def test_safe_hold_clears_the_integrator_and_a_reset_is_bumpless(trip: str) -> None:
    hw = hardware()
    puma = hw.controllers["puma"]
    integral = hw.integrators
    goal = {name: c.hold_q.copy() for name, c in hw.controllers.items()}
    sender = Sender(hw)
    sender.run(MOVE_TICKS + 500, goal, (0, 0.1, MOVE_TICKS))
    assert abs(integral[0]) > 1.0  # the moved joint's integrator holds against friction
    # servo_comm goes silent (the watchdog trips) or an estop comes: SAFE_HOLD clears the
    # integrators at once
    if trip == "estop":
        assert hw.command("puma", "estop")
    silent = 0
    while puma.mode != "SAFE_HOLD":
        hw.tick()
        silent += 1
        assert silent <= 100
    hw.tick()
    assert puma.fault == trip
    assert not np.any(integral[JOINTS["puma"]])
    for _ in range(2000):
        if puma.standstill:
            break
        hw.tick()
        assert not np.any(integral[JOINTS["puma"]])
    assert puma.standstill
    before = hw.state.q_meas[JOINTS["puma"]].copy()
    assert hw.command("puma", "reset", "servo_comm", 1) and puma.mode == "READY"
    moved = np.zeros(6)
    for _ in range(1000):
        hw.tick()
        moved = np.maximum(moved, np.abs(hw.state.q_meas[JOINTS["puma"]] - before))
    assert np.all(moved / hw.plant_params.resolution[:6] <= 2.0), moved
    # READY integrates again (from zero), and the bumpless first set-point is accepted
    assert np.all(np.abs(integral[JOINTS["puma"]]) <= hw.plant_params.integral_max[:6])
    q = puma.hold_q.copy()
    assert sender.send("puma", q, np.zeros(6)) == "applied" and puma.mode == "RUNNING"


def test_the_integrator_is_clamped_and_frozen_at_the_torque_limit() -> None:
    p = plant.hand_arm_params()
    state = plant.make_state(p, HAND_ARM.q0)
    q_cmd = state.q_meas + 0.5 * p.band  # inside the band: the integrator acts
    qd_cmd = np.zeros(15)
    integral, enable = np.zeros(15), np.ones(15)
    tau = np.empty(15)
    for _ in range(20000):  # 20 s of a static error the plant never closes (it is not stepped)
        plant.pd_torque(p, state, q_cmd, qd_cmd, True, tau, integral, enable)
        assert np.all(np.abs(integral) <= p.integral_max)
    assert np.allclose(integral, p.integral_max)
    # a measured velocity that saturates the output in the direction of e freezes it
    integral[:] = 0.0
    state.x[plant.QD_MEAS] = -2.0 * p.tau_max / p.kd
    frozen = []
    for _ in range(10):
        plant.pd_torque(p, state, q_cmd, qd_cmd, True, tau, integral, enable)
        frozen.append(integral.copy())
    assert np.all(np.abs(tau) == p.tau_max) and not np.any(frozen)
    # enable 0 (a controller not READY or RUNNING) clears it
    integral[:] = 1.0
    plant.pd_torque(p, state, q_cmd, qd_cmd, True, tau, integral, np.zeros(15))
    assert not np.any(integral)
    with pytest.raises(ValueError, match="both"):
        plant.pd_torque(p, state, q_cmd, qd_cmd, True, tau, integral)


def test_the_integrator_waits_for_the_command_to_rest() -> None:
    """A moving command (faster than 0.01 rad/s) or an error beyond the band: the
    integrator holds its value."""
    p = plant.hand_arm_params()
    state = plant.make_state(p, HAND_ARM.q0)
    integral, enable, tau = np.full(15, 0.01), np.ones(15), np.empty(15)
    moving = 2.0 * p.rest_speed
    plant.pd_torque(p, state, state.q_meas + 0.5 * p.band, moving, True, tau, integral, enable)
    assert np.all(integral == 0.01)
    plant.pd_torque(p, state, state.q_meas + 1.5 * p.band, np.zeros(15), True, tau, integral,
                    enable)
    assert np.all(integral == 0.01)
    assert math.isclose(p.ki[0], p.kp[0] * p.zeta[0] * p.wn[0] / plant.INTEGRAL_TIME_FACTOR)


@pytest.mark.parametrize("direction", [1, -1], ids=["up", "down"])
def test_a_step_overshoots_at_most_5_percent_and_settles(direction: int) -> None:
    """A 0.05 rad step of the position command on every joint at once (the joint processors'
    command, no interpolation), the whole law at rest with the integrator enabled: the
    overshoot stays within 5 % of the step and each joint ends within its hold tolerance."""
    p = plant.hand_arm_params()
    state = plant.make_state(p, HAND_ARM.q0)
    start = state.q_meas.copy()
    step = direction * 0.05
    q_cmd, qd_cmd = start + step, np.zeros(15)
    integral, enable, tau = np.zeros(15), np.ones(15), np.empty(15)
    beyond = np.zeros(15)
    for _ in range(1500):
        plant.pd_torque(p, state, q_cmd, qd_cmd, True, tau, integral, enable)
        plant.step(p, state, tau, out=state)
        beyond = np.maximum(beyond, direction * (state.q - q_cmd))
    assert np.all(beyond <= 0.05 * abs(step)), beyond / abs(step)
    off = np.abs(state.q_meas - q_cmd) / p.resolution
    assert np.all(off <= np.where(np.arange(15) < 6, 4, 2)), off
