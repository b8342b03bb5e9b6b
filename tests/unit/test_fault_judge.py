"""The fault suite's judge of a safe hold's braking, on hand-made recordings (no bus)."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest

from handarm import config
from handarm.deploy.faults.judge import Window, _hold_checks, _longest_gap
from handarm.servo_emulator.hardware import controller_config

CFG = config.load()
TICK_S = CFG.emulator.tick_s
DECEL = CFG.emulator.hand_decel_rad_s2  # rad/s^2
QLIM = controller_config(CFG.emulator, "hand_a").qlim


def _window(q_cmd: list[np.ndarray], every: int = 1) -> Window:
    """hand_a in SAFE_HOLD from tick 100 on, commanding q_cmd, its state recorded every
    `every` ticks (a set-point period) and at the hold; at standstill after the last
    command, and its measured position still from there on."""
    w = Window()
    for i, q in enumerate(q_cmd):
        if i % every == 0 or i == 1:  # the hold's own state comes at once, off the grid
            w.states["hand_a"].append({"tick": 100 + i, "t_ns": 1000 + i,
                                       "mode": "SAFE_HOLD", "q_cmd": q.tolist()})
    end = 100 + len(q_cmd)
    w.statuses["hand_a"].append({"epoch": 1, "tick": end, "t_ns": 1000 + len(q_cmd),
                                 "standstill": True})
    # the truth's rows: one before the standstill (still moving), three from it on
    w.truth = [{"epoch": 1, "tick": end - 1, "q": q_cmd[-2] + 0.01}] + [
        {"epoch": 1, "tick": end + i, "q": q_cmd[-1].copy()} for i in range(3)]
    return w


def _braking(q0: np.ndarray, v0: np.ndarray, decel: float, lo: np.ndarray,
             hi: np.ndarray) -> list[np.ndarray]:
    """The controller's braking: |v| down by decel per second, the command clipped."""
    q, v, out = q0.copy(), v0.copy(), [q0.copy()]
    while np.any(v):
        v = np.sign(v) * np.maximum(np.abs(v) - decel * TICK_S, 0.0)
        q = np.clip(q + v * TICK_S, lo, hi)
        out.append(q.copy())
    return out


HOLD: dict[str, Any] = {"controller": "hand_a", "t_ns": 1000, "tick": 100}
MID = 0.5 * (QLIM[0] + QLIM[1])
V0 = np.zeros(QLIM.shape[1])
V0[:2] = 1.0, -0.5


@pytest.mark.parametrize("every", [1, 4])
def test_braking_at_the_limit_passes(every: int) -> None:
    commands = _braking(MID, V0, DECEL, QLIM[0], QLIM[1])
    assert _hold_checks(_window(commands, every), HOLD, CFG) == []


@pytest.mark.parametrize("every", [1, 4])
def test_braking_harder_than_the_limit_is_named(every: int) -> None:
    commands = _braking(MID, V0, 2 * DECEL, QLIM[0], QLIM[1])
    problems = _hold_checks(_window(commands, every), HOLD, CFG)
    assert len(problems) == 1 and problems[0].startswith("hand_a braked at 80.00 rad/s^2")


def test_a_command_stopped_by_its_joint_limit_is_not_braking() -> None:
    # joint 0 at 1 rad/s needs 12.5 mrad to brake at 40 rad/s^2; it has 5 mrad to its limit
    q0 = MID.copy()
    q0[0] = QLIM[1, 0] - 5e-3
    commands = _braking(q0, V0, DECEL, QLIM[0], QLIM[1])
    assert commands[-1][0] == QLIM[1, 0]
    assert _hold_checks(_window(commands), HOLD, CFG) == []
    # the same step short of the limit is a violation
    lower = QLIM.copy()
    lower[1, 0] -= 1e-3
    stopped_short = _braking(q0, V0, DECEL, QLIM[0], lower[1])
    assert _hold_checks(_window(stopped_short), HOLD, CFG)[0].startswith("hand_a braked at")


@pytest.mark.parametrize("drift", [0.0, 2e-3])
def test_drift_in_hold_is_measured_on_the_true_position(drift: float) -> None:
    w = _window(_braking(MID, V0, DECEL, QLIM[0], QLIM[1]))
    w.truth[-1]["q"] = w.truth[-1]["q"] + drift
    assert _hold_checks(w, HOLD, CFG) == ([] if drift == 0.0 else ["drift in hold 2.00 mrad"])


def test_the_soak_reports_its_command_gaps_and_the_set_points_age_margin() -> None:
    """puma RUNNING, a state every 4 ticks; a new set-point at every state but two (a 12-tick
    gap); the k-th set-point k / 10 ms old when received, the one of state 70 19 ms."""
    w, seq, ages = Window(), 0, []
    for i in range(103):
        if i not in (50, 51):
            seq += 1
        age_ms = 19.0 if i == 70 else seq / 10
        w.states["puma"].append({"tick": 4 * i, "t_ns": 4_000_000 * i, "mode": "RUNNING",
                                 "setpoint_seq": seq, "setpoint_origin_ns": 10**9,
                                 "setpoint_rx_ns": 10**9 + round(age_ms * 1e6)})
        if i and i not in (50, 51):  # a change of seq: counted from the second state on
            ages.append(age_ms)
    gaps = [4] * 98 + [12]  # between the 100 changes
    detail = _longest_gap(w, CFG)
    assert detail.startswith(f"longest command gap 12 ms (p99.9 "
                             f"{np.percentile(gaps, 99.9):.0f} ms, 99 set-points); ")
    p50, p99, p999 = np.percentile(ages, [50, 99, 99.9])
    assert f"set-point age at the controller p50 {p50:.1f}, p99 {p99:.1f}, p99.9 " \
           f"{p999:.1f}, max 19.0 ms (stale above 20)" in detail
    assert detail.endswith("; 0 safe holds")
