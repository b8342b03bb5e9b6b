"""`handarm bench servo`: the joint processors' servo law (plant.py, "Servo law") per joint.

Per joint of the hand-arm model (puma1..6, f1_abd..f3_flex2), each measure from a fresh start
at the model's posture q0 on the plant `plant.hand_arm_params()` (its full Coulomb friction
with stiction, the encoder's counts, 10 sub-steps a tick), the other joints held where they
are, the integrator enabled and gravity compensated:

1. Step (`step_response`): the law driven directly at the joint-processor level, since the
   controllers' set-point checks refuse such a jump: at t = 0 the joint's position command
   steps by STEP_RAD from its encoder reading, zero velocity command, for STEP_S of 1 ms
   ticks. On the true position q (at t = 0 and at each tick's end, linearly interpolated
   between them) as a fraction y of the step: the rise time from y = 0.1 to y = 0.9 (ms) and
   the overshoot max(y) - 1 (% of the step, 0 if y never passes 1). On the encoder: the
   settling time, from which on |q_meas - q_cmd| stays within SETTLE_COUNTS counts to the
   end of the run (null if it is outside at the end), and that error at the end. The peak
   applied motor torque |tau| (after the amplifier's clip) against tau_max.
2. Hold (`hold_error`): the whole emulated hardware (`Hardware`, no contact) driven by
   set-points as servo_comm sends them (every PERIOD ticks: 250 Hz), every controller's joints
   at the position it held when READY, the joint's by a rest-to-rest quintic move of MOVE_RAD
   (0.1 rad on a Puma joint, 0.2 rad on a finger joint), up and down, over MOVE_S, then HOLD_S
   of hold: the error |q_cmd - q_meas| the law sees at the last tick, q_cmd the final
   set-point (which lies between two counts, in general), in counts and rad.
3. Ramp (`ramp_error`): the same hardware, the joint's set-points a ramp at a fraction (10 %,
   50 %) of its qd_max towards its farther joint limit. Its speed blends in and out over
   `blend_ms` (a cubic smoothstep of the velocity, at least MIN_BLEND_S, long enough that the
   inertia's torque at the blend's peak acceleration is at most BLEND_TORQUE_SHARE of
   tau_max); it lasts RAMP_MAX_S, or less where the travel would pass RAMP_ROOM_SHARE of the
   room to that limit. Per tick the law's error e = q_cmd - q_meas: the controller's
   interpolated command of the tick (it trails the set-points by a set-point period, which e
   does not count) against the encoder read the law used. The steady-state error: the median
   of |e| over the ramp's middle half; the max: the largest |e| from the first set-point until
   the command has come to rest. In counts and rad.

The figures are the emulator's behaviour, not timings: deterministic, the same on any
machine, so tests/unit/test_bench_servo.py asserts the issue's targets on them (TARGETS: a
Puma joint holds within 4 counts of its set-point after a move, a finger joint within 2; a
step overshoots at most 5 %). Exit status 1 if a target is missed.
"""

from __future__ import annotations

import argparse
import json
import math
from collections.abc import Callable
from typing import Any

import numpy as np

from handarm.console import ProgressLine, table
from handarm.kinematics import models
from handarm.kinematics.trajectory import quintic
from handarm.servo_emulator import plant
from handarm.servo_emulator.emulator_params import EmulatorParams
from handarm.servo_emulator.hardware import JOINTS, Hardware

MODEL = models.get("hand-arm")
PARAMS = plant.hand_arm_params()  # the plant Hardware builds
TICK_S = plant.TICK_S  # the joint processors' servo period
STEP_RAD, STEP_S, SETTLE_COUNTS = 0.05, 5.0, 2.0
PERIOD = 4  # ticks per set-point: servo_comm's 250 Hz
MOVE_RAD = {"puma": 0.1, "finger": 0.2}
MOVE_S, HOLD_S = 0.6, 1.0
RAMPS = {"10%": 0.1, "50%": 0.5}  # fractions of the joint's qd_max
RAMP_MAX_S, RAMP_ROOM_SHARE = 1.0, 0.8
MIN_BLEND_S, BLEND_TORQUE_SHARE = 0.02, 0.5
# the targets: the hold error (counts) per joint kind, a step's overshoot (%)
TARGETS = {"hold_error_counts_max": {"puma": 4.0, "finger": 2.0}, "overshoot_pct_max": 5.0}

# t (s) -> the moved joint's set-point offset from its held position (rad) and velocity (rad/s)
Path = Callable[[float], tuple[float, float]]


def kind(j: int) -> str:
    """Joint j's kind, which sets its move and its hold target: "puma" or "finger"."""
    return "puma" if j in JOINTS["puma"] else "finger"


def joint_indices(names: str) -> list[int]:
    """The hand-arm joints a comma list names ("all": every one), in the model's order."""
    if names == "all":
        return list(range(MODEL.n))
    wanted = [n.strip() for n in names.split(",") if n.strip()]
    unknown = [n for n in wanted if n not in MODEL.joint_names]
    if unknown or not wanted:
        raise ValueError(f"--joints: unknown joint {', '.join(unknown) or '(none given)'}; "
                         f"the hand-arm's are {', '.join(MODEL.joint_names)}, or all")
    return [j for j, n in enumerate(MODEL.joint_names) if n in wanted]


# ---------------------------------------------------------------- 1. at the joint processors

def _crossing_s(t: np.ndarray, y: np.ndarray, level: float) -> float | None:
    """When y first reaches `level`, linearly interpolated between samples (None: never)."""
    reached = np.flatnonzero(y >= level)
    if not reached.size:
        return None
    k = int(reached[0])
    if k == 0:
        return float(t[0])
    return float(t[k - 1] + (level - y[k - 1]) * (t[k] - t[k - 1]) / (y[k] - y[k - 1]))


def step_response(j: int) -> dict[str, Any]:
    """Joint j's response to a STEP_RAD step of its position command (module docstring, 1)."""
    p = PARAMS
    state = plant.make_state(p, MODEL.q0)
    q_cmd, qd_cmd = state.q_meas.copy(), np.zeros(p.n)
    q_cmd[j] += STEP_RAD
    integral, enable, tau = np.zeros(p.n), np.ones(p.n), np.empty(p.n)
    ticks = round(STEP_S / TICK_S)
    q, q_meas, torque = np.empty(ticks + 1), np.empty(ticks + 1), np.empty(ticks)
    q[0], q_meas[0] = state.q[j], state.q_meas[j]
    for k in range(ticks):
        plant.pd_torque(p, state, q_cmd, qd_cmd, True, tau, integral, enable)
        plant.step(p, state, tau, out=state)
        q[k + 1], q_meas[k + 1], torque[k] = state.q[j], state.q_meas[j], state.tau[j]
    t = np.arange(ticks + 1) * TICK_S
    y = (q - (q_cmd[j] - STEP_RAD)) / STEP_RAD
    t10, t90 = (_crossing_s(t, y, level) for level in (0.1, 0.9))
    # the step leaves the encoder beyond the band at t = 0: the last sample outside exists
    off = np.abs(q_meas - q_cmd[j]) / p.resolution[j]
    last_outside = int(np.flatnonzero(off > SETTLE_COUNTS)[-1])
    overshoot = 100.0 * max(0.0, float(y.max()) - 1.0)
    peak = float(np.abs(torque).max())
    return {"rise_ms": None if t10 is None or t90 is None else 1e3 * (t90 - t10),
            "overshoot_pct": overshoot,
            "settling_ms": None if last_outside == ticks else 1e3 * float(t[last_outside + 1]),
            "final_error_counts": float(off[-1]),
            "peak_torque_Nm": peak, "tau_max_Nm": float(p.tau_max[j]),
            "peak_torque_pct": 100.0 * peak / float(p.tau_max[j]),
            "overshoot_met": overshoot <= TARGETS["overshoot_pct_max"]}


# ---------------------------------------------------------------- 2., 3. through the hardware

def drive(j: int, path: Path, ticks: int) -> np.ndarray:
    """A fresh `Hardware` (start posture, no contact) for `ticks` ticks, servo_comm's
    set-points every PERIOD ticks: every joint at the position its controller held when
    READY, joint j offset by path(t). Returns the law's error q_cmd - q_meas of joint j at
    each tick (rad): the controller's command of the tick against the encoder read it used."""
    hw = Hardware(EmulatorParams(setpoint_period_s=PERIOD * TICK_S, plane_contact=False,
                                 held_object=False), None)
    hw.tick()  # INIT -> READY, holding the measured position
    owner = next(c for c, idx in JOINTS.items() if j in idx)
    i = j - int(JOINTS[owner][0])
    held = {c: ctrl.hold_q.copy() for c, ctrl in hw.controllers.items()}
    error = np.empty(ticks)
    for k in range(ticks):
        if k % PERIOD == 0:
            offset, speed = path(k * TICK_S)
            for c, hold in held.items():
                q, qdot = hold.copy(), np.zeros(len(hold))
                if c == owner:
                    q[i] += offset
                    qdot[i] = speed
                verdict = hw.setpoint(c, {"sender": "bench", "epoch": 1,
                                          "seq": k // PERIOD + 1, "q": q, "qdot": qdot,
                                          "origin_ns": 0}, 0)
                if verdict != "applied":
                    raise RuntimeError(f"bench servo: {c} refused a set-point ({verdict})")
        q_meas = hw.state.q_meas[j]
        hw.tick()
        error[k] = hw.controllers[owner].q_cmd[i] - q_meas
    return error


def hold_error(j: int, direction: int) -> dict[str, Any]:
    """Joint j's error at the end of a hold after a move of MOVE_RAD in `direction` (+1 up,
    -1 down) (module docstring, 2)."""
    amplitude = direction * MOVE_RAD[kind(j)]

    def move(t: float) -> tuple[float, float]:
        s, ds = quintic(t, MOVE_S)
        return amplitude * s, amplitude * ds

    error = abs(float(drive(j, move, round((MOVE_S + HOLD_S) / TICK_S))[-1]))
    counts = error / float(PARAMS.resolution[j])
    target = TARGETS["hold_error_counts_max"][kind(j)]
    return {"move_rad": amplitude, "hold_error_counts": counts, "hold_error_rad": error,
            "target_counts": target, "met": counts <= target}


def ramp(speed: float, blend_s: float, duration_s: float) -> Path:
    """A ramp at `speed` rad/s for `duration_s`, its speed blended in from 0 and out to 0 over
    `blend_s` each by a cubic smoothstep: travel speed (duration_s - blend_s)."""

    def started(t: float) -> tuple[float, float]:
        """Distance and speed of a ramp that blends in from t = 0 and never stops."""
        u = min(max(t / blend_s, 0.0), 1.0)
        distance = speed * (blend_s * u ** 3 * (1.0 - 0.5 * u) + max(t - blend_s, 0.0))
        return distance, speed * u * u * (3.0 - 2.0 * u)

    def path(t: float) -> tuple[float, float]:
        # the blend out: the same ramp started at duration_s - blend_s, taken off
        (d_in, v_in), (d_out, v_out) = started(t), started(t - (duration_s - blend_s))
        return d_in - d_out, v_in - v_out

    return path


def ramp_error(j: int, fraction: float) -> dict[str, Any]:
    """Joint j's tracking error on a ramp at `fraction` of its qd_max (module docstring, 3)."""
    p = PARAMS
    speed = fraction * float(p.qd_max[j])
    blend = max(MIN_BLEND_S, 1.5 * speed * float(p.inertia[j])
                / (BLEND_TORQUE_SHARE * float(p.tau_max[j])))  # smoothstep: peak 1.5 v / blend
    blend_ticks = math.ceil(blend / TICK_S)
    blend = blend_ticks * TICK_S
    up, down = p.qlim[1, j] - MODEL.q0[j], MODEL.q0[j] - p.qlim[0, j]
    direction = 1.0 if up >= down else -1.0
    ticks = math.floor(min(RAMP_MAX_S, RAMP_ROOM_SHARE * max(up, down) / speed + blend)
                       / TICK_S)
    duration = ticks * TICK_S
    ms = TICK_S * 1e3  # per tick
    path = ramp(direction * speed, blend, duration)
    # two periods more: the set-point at the ramp's end goes out within a period of it, and
    # the controller's command reaches it a period later
    error = np.abs(drive(j, path, ticks + 2 * PERIOD))
    res = float(p.resolution[j])
    steady = float(np.median(error[ticks // 4: 3 * ticks // 4]))
    worst = float(error.max())
    return {"speed_rad_s": direction * speed, "travel_rad": path(duration)[0],
            "duration_ms": ticks * ms, "blend_ms": blend_ticks * ms,
            "steady_error_counts": steady / res, "steady_error_rad": steady,
            "max_error_counts": worst / res, "max_error_rad": worst}


# ---------------------------------------------------------------- the bench

def measure_joint(j: int) -> dict[str, Any]:
    """Every measure of joint j, in the shape of the bench's JSON."""
    return {"step": step_response(j),
            "hold": {"up": hold_error(j, 1), "down": hold_error(j, -1)},
            "ramp": {label: ramp_error(j, f) for label, f in RAMPS.items()}}


def failures(joints: dict[str, dict[str, Any]]) -> list[str]:
    """The targets the measured joints miss, one line each."""
    out = []
    for name, r in joints.items():
        if not r["step"]["overshoot_met"]:
            out.append(f"{name}: step overshoot {r['step']['overshoot_pct']:.2f} % > "
                       f"{TARGETS['overshoot_pct_max']:g} %")
        for way, h in r["hold"].items():
            if not h["met"]:
                out.append(f"{name}: hold {way} {h['hold_error_counts']:.1f} counts > "
                           f"{h['target_counts']:g}")
    return out


def bench(joints: list[int], progress: ProgressLine | None = None) -> dict[str, Any]:
    results = {}
    for n, j in enumerate(joints):
        results[MODEL.joint_names[j]] = measure_joint(j)
        if progress:
            progress.update("bench servo", (n + 1) / len(joints))
    missed = failures(results)
    return {"joints": results, "targets": {**TARGETS, "met": not missed, "failed": missed}}


def register_bench(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("servo", help="the servo law per joint: step response, hold error "
                       "after a move, ramp tracking error, against the issue's targets",
                       description=__doc__.split("\n\n")[0])
    p.add_argument("--joints", default="all", metavar="NAMES",
                   help="comma-separated joints of the hand-arm model (puma1..puma6, "
                   "f1_abd..f3_flex2), or all")
    p.add_argument("--json", action="store_true", help="print the result as JSON")
    p.set_defaults(func=cmd_bench)


def _ok(met: bool) -> str:
    return "ok" if met else "FAIL"


def _fixed(value: float | None, digits: int) -> str | None:
    """`value` with `digits` decimals; None (the table's "-") stays None."""
    return None if value is None else f"{value:.{digits}f}"


def text(result: dict[str, Any]) -> str:
    rows = []
    for name, r in result["joints"].items():
        s, up, down = r["step"], r["hold"]["up"], r["hold"]["down"]
        rows.append([name, _fixed(s["rise_ms"], 1), _fixed(s["overshoot_pct"], 2),
                     _fixed(s["settling_ms"], 0), _fixed(s["peak_torque_pct"], 0),
                     f"{up['hold_error_counts']:.1f} / {down['hold_error_counts']:.1f}",
                     *(f"{v['steady_error_counts']:.1f} / {v['max_error_counts']:.1f}"
                       for v in r["ramp"].values()),
                     _ok(s["overshoot_met"]),
                     f"{_ok(up['met'] and down['met'])} (<= {up['target_counts']:g})"])
    targets = result["targets"]
    return "\n".join([
        table(["joint", "rise ms", "overshoot %", "settling ms", "peak |tau| % of max",
               "hold up / down counts", *(f"ramp {label}: steady / max counts" for label in RAMPS),
               f"overshoot <= {targets['overshoot_pct_max']:g} %", "hold"], rows),
        f"step: {STEP_RAD:g} rad at the joint processors, rise 10-90 %, settling to within "
        f"{SETTLE_COUNTS:g} counts over {STEP_S:g} s (- if not settled); hold: "
        f"{HOLD_S:g} s after a {MOVE_S:g} s move of {MOVE_RAD['puma']:g} rad (Puma), "
        f"{MOVE_RAD['finger']:g} rad (finger); ramps at {', '.join(RAMPS)} of qd_max",
        "targets met" if targets["met"] else "targets missed: " + "; ".join(targets["failed"])])


def cmd_bench(args: argparse.Namespace) -> int:
    joints = joint_indices(args.joints)
    result = bench(joints, None if args.json else ProgressLine())
    print(json.dumps(result, indent=2) if args.json else text(result))
    return 0 if result["targets"]["met"] else 1
