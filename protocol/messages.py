"""Every message schema of the system (the hardware's and the supervisor's).

Units: rad, rad/s, N m, N, m, ns. Joint arrays are in the controller's joint order (SPEC.md,
"Controllers"), or in the system's 15-joint order (arm joints, then fingers 1, 2, 3, each
proximal to distal) for the `sys/` messages.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

from .schema import REASONS, Field, Schema

# The one joint map of the system. Each controller's joints, in its order (the order of every
# per-controller array); the system's 15-joint order is the controllers' in turn: the Puma's
# six, then fingers 1 and 2 (hand_a: six joint processors, like a Unimation controller), then
# the opposed finger 3 (hand_b), each finger proximal to distal.
CONTROLLER_JOINT_NAMES: dict[str, tuple[str, ...]] = {
    "puma": ("puma1", "puma2", "puma3", "puma4", "puma5", "puma6"),
    "hand_a": ("f1_abd", "f1_flex1", "f1_flex2", "f2_abd", "f2_flex1", "f2_flex2"),
    "hand_b": ("f3_abd", "f3_flex1", "f3_flex2"),
}
CONTROLLERS = tuple(CONTROLLER_JOINT_NAMES)
CONTROLLER_JOINTS = {c: len(names) for c, names in CONTROLLER_JOINT_NAMES.items()}
SYSTEM_JOINT_NAMES: tuple[str, ...] = sum(CONTROLLER_JOINT_NAMES.values(), ())
SYSTEM_JOINTS = len(SYSTEM_JOINT_NAMES)


def _slices() -> dict[str, slice]:
    out, start = {}, 0
    for c, n in CONTROLLER_JOINTS.items():
        out[c] = slice(start, start + n)
        start += n
    return out


# Where each controller's joints sit in the system's order.
CONTROLLER_SLICES = _slices()
MODES = ("INIT", "READY", "RUNNING", "SAFE_HOLD")
FAULTS = ("none", "watchdog", "estop", "command")
SENSORS = ("tip1", "tip2", "tip3", "palm")
SENSOR_FAULTS = ("ok", "frozen", "non-finite", "saturated", "stale")
SYSTEM_MODES = ("STARTING", "READY", "RUNNING", "SAFE_HOLD")
OPERATOR_COMMANDS = ("reset", "estop", "task", "behaviour", "tare")

BIG = 1e6  # generous bound on any physical value: a sanity range, not a limit

CONTROLLER_STATE = Schema("ControllerState", 1, "A controller's joint state, once per set-point "
                          "period.", (
    Field("controller", "str", choices=CONTROLLERS),
    Field("tick", "int", doc="servo ticks since the controller started", lo=0, hi=2**62),
    Field("mode", "str", doc="state machine (SPEC.md)", choices=MODES),
    Field("q", "floats", "rad", "measured joint positions (encoder, quantised)", size="joints",
          lo=-10.0, hi=10.0),
    Field("qdot", "floats", "rad/s", "measured joint velocities", size="joints", lo=-BIG,
          hi=BIG),
    Field("q_cmd", "floats", "rad", "interpolated position command in use by the PD law",
          size="joints", lo=-10.0, hi=10.0),
    Field("tau", "floats", "N m", "joint torque applied by the PD law", size="joints", lo=-BIG,
          hi=BIG),
    Field("setpoint_seq", "int", doc="seq of the last applied set-point (0: none yet)", lo=0,
          hi=2**63 - 1),
    Field("setpoint_origin_ns", "int", "ns", "origin_ns of the last applied set-point", lo=0,
          hi=2**63 - 1),
    Field("setpoint_rx_ns", "int", "ns", "controller's monotonic time when that set-point was "
          "received and validated", lo=0, hi=2**63 - 1),
))

SETPOINT = Schema("SetPoint", 1, "Joint set-point for one controller, at the set-point period.", (
    Field("controller", "str", choices=CONTROLLERS),
    Field("q", "floats", "rad", "position set-point", size="joints", lo=-10.0, hi=10.0),
    Field("qdot", "floats", "rad/s", "velocity feed-forward", size="joints", lo=-100.0,
          hi=100.0),
))

CONTROLLER_STATUS = Schema("ControllerStatus", 2,
                           "A controller's state machine and counters, 10 Hz and on change.", (
    Field("controller", "str", choices=CONTROLLERS),
    Field("mode", "str", choices=MODES),
    Field("fault", "str", doc="why the controller is in SAFE_HOLD ('none' otherwise)",
          choices=FAULTS),
    Field("standstill", "bool", doc="every joint below 0.01 rad/s"),
    Field("hold_q", "floats", "rad", "position held in READY and SAFE_HOLD: the first set-point "
          "after a reset must equal it", size="joints", lo=-10.0, hi=10.0),
    Field("tick", "int", lo=0, hi=2**62),
    Field("watchdog_ms", "float", "ms", "command timeout", lo=0.0, hi=1000.0),
    Field("setpoint_period_ms", "float", "ms", lo=0.0, hi=1000.0),
    Field("received", "int", doc="set-points received", lo=0, hi=2**63 - 1),
    Field("applied", "int", doc="set-points applied", lo=0, hi=2**63 - 1),
    Field("rejected_stale", "int", doc="seq not above the last applied one, or too old", lo=0,
          hi=2**63 - 1),
    Field("rejected_foreign", "int", doc="from a sender or epoch other than the owner's", lo=0,
          hi=2**63 - 1),
    Field("owner", "str", doc="the sender whose set-points apply ('' before the first one)",
          max_len=64),
    Field("owner_epoch", "int", doc="the owner's epoch (0 before the first set-point)", lo=0,
          hi=2**63 - 1),
    Field("rejected_invalid", "int", doc="undecodable, wrong shape, NaN/Inf", lo=0,
          hi=2**63 - 1),
    Field("rejected_limits", "int", doc="outside joint or velocity limits", lo=0, hi=2**63 - 1),
    Field("rejected_mode", "int", doc="not accepted in this mode (SAFE_HOLD, or a first "
          "set-point away from hold_q)", lo=0, hi=2**63 - 1),
    Field("missed_periods", "int", doc="set-point periods that passed without a set-point",
          lo=0, hi=2**63 - 1),
    Field("overruns", "int", doc="servo ticks that started late by more than one period", lo=0,
          hi=2**63 - 1),
    Field("setpoint_tick", "int", doc="tick at which the last set-point was applied", lo=0,
          hi=2**62),
    Field("fault_tick", "int", doc="tick at which the fault latched (0: none): with "
          "setpoint_tick, when the watchdog tripped even if no state got out meanwhile",
          lo=0, hi=2**62),
))

CONTROLLER_COMMAND = Schema("ControllerCommand", 1, "An explicit command to one controller.", (
    Field("controller", "str", choices=CONTROLLERS),
    Field("command", "str", doc="reset: SAFE_HOLD (at standstill) -> READY; estop: -> SAFE_HOLD",
          choices=("reset", "estop")),
    Field("reason", "str", max_len=200),
))

# Sensor samples go out in blocks of consecutive samples (the emulator's RowBlock), of at most
# this many samples
SENSOR_BLOCK_MAX = 8

SENSOR_SAMPLE = Schema("SensorSample", 2,
                       "Raw fingertip and palm force readings, each in its sensor's frame. One "
                       "message holds the consecutive samples `sample` .. `sample + samples - "
                       "1`, taken `period_ticks` servo ticks apart from tick `tick` on, each "
                       "array one row per sample, oldest first.", (
    Field("tick", "int", doc="the block's first sample's tick", lo=0, hi=2**62),
    Field("period_ticks", "int", doc="servo ticks from one sample to the next", lo=1,
          hi=1000),
    Field("sample", "int", doc="the block's first sample's count (the sensors' counter)",
          lo=0, hi=2**62),
    Field("samples", "int", doc="samples in the block (rows of each array)", lo=1,
          hi=SENSOR_BLOCK_MAX),
    Field("tips", "floats", "N", "fingertip forces, 3 per fingertip, fingers 1, 2, 3",
          size=9, rows="samples", lo=-BIG, hi=BIG),
    Field("palm", "floats", "N", "palm force", size=3, rows="samples", lo=-BIG, hi=BIG),
    Field("saturated", "ints", doc="per sensor (tip1, tip2, tip3, palm): 1 if saturated",
          size=4, rows="samples", lo=0, hi=1),
))

# Ground truth goes out in blocks of consecutive ticks (the emulator's TruthBlock), of at most
# this many ticks
TRUTH_BLOCK_MAX = 8

TRUTH = Schema("GroundTruth", 2, "The emulator's true state, for tests and recordings only: "
               "the supervisor never subscribes to it. One message holds the consecutive "
               "ticks `tick` .. `tick + ticks - 1`, each array one row per tick, oldest first.", (
    Field("tick", "int", doc="the block's first tick", lo=0, hi=2**62),
    Field("ticks", "int", doc="ticks in the block (rows of each array)", lo=1,
          hi=TRUTH_BLOCK_MAX),
    Field("q", "floats", "rad", "true joint positions, system order", size=SYSTEM_JOINTS,
          rows="ticks", lo=-10.0, hi=10.0),
    Field("qdot", "floats", "rad/s", size=SYSTEM_JOINTS, rows="ticks", lo=-BIG, hi=BIG),
    Field("tips", "floats", "N", "true contact forces on the fingertips, base frame", size=9,
          rows="ticks", lo=-BIG, hi=BIG),
    Field("palm", "floats", "N", "true contact force on the palm, base frame", size=3,
          rows="ticks", lo=-BIG, hi=BIG),
))


def _row_fields(schema: Schema) -> list[tuple[str, int]]:
    return [(f.name, f.size) for f in schema.fields if isinstance(f.size, int) and f.rows]


_TRUTH_ROWS = _row_fields(TRUTH)
_SENSOR_ROWS = _row_fields(SENSOR_SAMPLE)


def truth_rows(m: Mapping[str, Any]) -> list[dict[str, Any]]:
    """A GroundTruth block as one dict per tick (tick, q, qdot, tips, palm), oldest first: of
    a decoded message (numpy arrays) or of its JSON in a recording (lists)."""
    return [{"tick": m["tick"] + i,
             **{name: m[name][i * size:(i + 1) * size] for name, size in _TRUTH_ROWS}}
            for i in range(m["ticks"])]


def sensor_rows(m: Mapping[str, Any]) -> list[dict[str, Any]]:
    """A SensorSample block as one dict per sample (tick, sample, tips, palm, saturated),
    oldest first: of a decoded message (numpy arrays) or of its JSON in a recording (lists)."""
    return [{"tick": m["tick"] + i * m["period_ticks"], "sample": m["sample"] + i,
             **{name: m[name][i * size:(i + 1) * size] for name, size in _SENSOR_ROWS}}
            for i in range(m["samples"])]


TICK = Schema("Tick", 1, "Lockstep clock: advance the hardware to this tick count.", (
    Field("tick", "int", doc="target tick (absolute: a duplicate is harmless)", lo=0,
          hi=2**62),
))

SYSTEM_STATE = Schema("SystemState", 1, "The three controllers' states as one 15-joint state "
                      "(origin_ns: the controllers' state sample it was built from).", (
    Field("tick", "int", doc="the controllers' servo tick (all three share the hardware clock)",
          lo=0, hi=2**62),
    Field("q", "floats", "rad", "measured joint positions", size=SYSTEM_JOINTS, lo=-10.0,
          hi=10.0),
    Field("qdot", "floats", "rad/s", size=SYSTEM_JOINTS, lo=-BIG, hi=BIG),
    Field("q_cmd", "floats", "rad", "the controllers' position commands: in READY the held "
          "position that a first set-point must equal (bumpless start)", size=SYSTEM_JOINTS,
          lo=-10.0, hi=10.0),
    Field("modes", "str", doc="controller modes, comma separated in CONTROLLERS order",
          max_len=64),
    Field("mode", "str", doc="system mode (SystemStatus)", choices=SYSTEM_MODES),
))

FILTERED_FORCES = Schema("FilteredForces", 1, "Tared, filtered forces in the base frame.", (
    Field("tick", "int", doc="servo tick of the raw sample", lo=0, hi=2**62),
    Field("tips", "floats", "N", size=9, lo=-BIG, hi=BIG),
    Field("palm", "floats", "N", size=3, lo=-BIG, hi=BIG),
    Field("contact", "ints", doc="per sensor: 1 in contact", size=4, lo=0, hi=1),
    Field("faults", "ints", doc="per sensor: " + ", ".join(
        f"{i} {name}" for i, name in enumerate(SENSOR_FAULTS)), size=4, lo=0,
        hi=len(SENSOR_FAULTS) - 1),
))

JOINT_SETPOINT = Schema("JointSetpoint", 1, "The kinematics board's 15-joint set-point "
                        "(origin_ns: the controllers' state sample it derives from).", (
    Field("tick", "int", doc="tick of the system state it derives from", lo=0, hi=2**62),
    Field("q", "floats", "rad", size=SYSTEM_JOINTS, lo=-10.0, hi=10.0),
    Field("qdot", "floats", "rad/s", size=SYSTEM_JOINTS, lo=-100.0, hi=100.0),
))

SOLVER_DIAGNOSTICS = Schema("SolverDiagnostics", 1, "The solver's diagnostics, each step.", (
    Field("tick", "int", doc="tick of the system state of this step", lo=0, hi=2**62),
    Field("task", "str", doc="task name ('hold' when none is given)", max_len=64),
    Field("behaviour", "str", max_len=32),
    Field("task_t", "float", "s", "time along the task (frozen while not RUNNING)", lo=0.0,
          hi=BIG),
    Field("done", "bool", doc="the task's time law has ended"),
    Field("x_d", "floats", "m, rad", "desired task vector x_d(t)", max_size=9, lo=-BIG,
          hi=BIG),
    Field("x", "floats", "m, rad", "f(q_setpoint): the algorithm's own task vector",
          max_size=9, lo=-BIG, hi=BIG),
    Field("x_meas", "floats", "m, rad", "f(q_measured): from the encoders", max_size=9,
          lo=-BIG, hi=BIG),
    Field("e", "floats", "m, rad", "task error", max_size=9, lo=-BIG, hi=BIG),
    Field("e_norm", "float", "m", lo=0.0, hi=BIG),
    Field("alpha", "floats", doc="a1, a2, a3", size=3, lo=0.0, hi=1.0),
    Field("lam", "float", "1/s", lo=-BIG * BIG, hi=BIG * BIG),
    Field("latched", "bool"),
    Field("stuck", "bool"),
    Field("damped", "bool"),
    Field("velocity_scale", "float", lo=0.0, hi=1.0),
    Field("late", "int", doc="loop cycles that started late so far", lo=0, hi=2**63 - 1),
    Field("cycles", "int", doc="loop cycles so far", lo=0, hi=2**63 - 1),
))

SYSTEM_STATUS = Schema("SystemStatus", 2, "servo_comm's view of the whole system.", (
    Field("mode", "str", choices=SYSTEM_MODES),
    Field("fault", "str", doc="why the system is in SAFE_HOLD ('' otherwise)", max_len=200),
    Field("modes", "str", doc="controller modes, comma separated in CONTROLLERS order",
          max_len=64),
    Field("forwarded", "int", doc="set-points forwarded to the controllers", lo=0,
          hi=2**63 - 1),
    Field("rejected", "int", doc="set-points refused by the last line of defence", lo=0,
          hi=2**63 - 1),
    Field("reset_nonce", "int", doc="in SAFE_HOLD, the nonce a reset must carry: drawn afresh "
          "at every safe hold and after every reset taken, so that no recorded reset leaves a "
          "later hold (0 outside SAFE_HOLD)", lo=0, hi=2**63 - 1),
))

OPERATOR_COMMAND = Schema("OperatorCommand", 2, "`handarm ctl` commands. Each board takes "
                          "a sender's commands in (epoch, seq) order: an older or replayed "
                          "one is refused, with an OperatorReply.", (
    Field("command", "str", choices=OPERATOR_COMMANDS),
    Field("argument", "str", doc="task text (TOML) or behaviour name", max_len=8192),
    Field("nonce", "int", doc="reset: the `reset_nonce` of the newest SystemStatus (a reset "
          "with another is refused); 0 for the other commands", lo=0, hi=2**63 - 1),
), max_bytes=16384)

OPERATOR_REPLY = Schema("OperatorReply", 1, "A board's answer to one OperatorCommand.", (
    Field("to", "str", doc="the command's sender", max_len=64),
    Field("command_seq", "int", doc="the command's seq", lo=0, hi=2**63 - 1),
    Field("command", "str", choices=OPERATOR_COMMANDS),
    Field("accepted", "bool"),
    Field("detail", "str", doc="what was done, or why it was refused", max_len=200),
))

# What a receiver refuses, per reason: every decoding reason, and `stale` (a message older than
# the newest taken from its sender: replayed, reordered, or of an older epoch)
REJECT_REASONS = (*REASONS, "stale")

INPUT_STATUS = Schema("InputStatus", 1, "What a process refused on its inputs (the messages "
                      "it never used), per reason, since it started.", (
    Field("accepted", "int", doc="messages taken on every input", lo=0, hi=2**63 - 1),
    Field("rejected", "ints", doc="messages refused, one count per reason in REJECT_REASONS "
          "order (SPEC.md, \"Rejects\")", size=len(REJECT_REASONS), lo=0, hi=2**63 - 1),
    Field("last_reject", "str", doc="the newest refusal: input, reason, detail ('' if none)",
          max_len=200),
))

HEARTBEAT = Schema("Heartbeat", 1, "A process is alive and scheduled: its consumers time it "
                   "out after 3.5 periods.", (
    Field("period_ms", "float", "ms", "the period the producer promises", lo=0.1, hi=10000.0),
))

FAULT_REPORT = Schema("FaultReport", 1, "A fault a board detected in what it consumes; "
                      "servo_comm puts the system in safe hold at once.", (
    Field("tick", "int", doc="servo tick of the input that showed the fault", lo=0, hi=2**62),
    Field("fault", "str", doc="what was detected", max_len=200),
))

FAULT_COMMAND = Schema("FaultCommand", 1, "A fault to inject (`handarm inject`): "
                       "protocol/fault_spec.py's FaultSpec as JSON.", (
    Field("spec", "str", doc="FaultSpec JSON", max_len=2048),
))

FAULT_REPLY = Schema("FaultReply", 1, "A process's answer to one FaultCommand.", (
    Field("to", "str", doc="the command's sender", max_len=64),
    Field("command_seq", "int", doc="the command's seq", lo=0, hi=2**63 - 1),
    Field("accepted", "bool"),
    Field("detail", "str", doc="what was injected, or why it was refused", max_len=200),
))

ALL = (CONTROLLER_STATE, SETPOINT, CONTROLLER_STATUS, CONTROLLER_COMMAND, SENSOR_SAMPLE, TRUTH,
       TICK, SYSTEM_STATE, FILTERED_FORCES, JOINT_SETPOINT, SOLVER_DIAGNOSTICS, SYSTEM_STATUS,
       OPERATOR_COMMAND, OPERATOR_REPLY, INPUT_STATUS, HEARTBEAT, FAULT_REPORT, FAULT_COMMAND,
       FAULT_REPLY)
