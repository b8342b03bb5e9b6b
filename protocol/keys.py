"""The one table of every key of the system: who publishes, who subscribes, rate, QoS, schema.

SPEC.md's key list, the router's access-control rules and the recorder's subscriptions are all
derived from `STREAMS`. Keys live under `handarm/<deployment>/`; `{controller}` expands to each
of `messages.CONTROLLERS`.
"""

from __future__ import annotations

import re
from dataclasses import dataclass

from . import messages as msg
from .schema import Schema

ROLES = ("emulator", "servo_comm", "force_acq", "kinematics", "recorder", "operator",
         "monitor", "clock", "injector")
DEPLOYMENT = re.compile(r"^[a-z0-9][a-z0-9_-]{0,31}$")


@dataclass(frozen=True)
class QoS:
    priority: str  # zenoh.Priority name
    congestion: str  # zenoh.CongestionControl name: DROP (newest wins) or BLOCK
    express: bool  # send at once, no batching
    receive: str  # "ring": a subscriber keeps only the newest `depth`; "fifo": all, in order
    depth: int


REALTIME = QoS("REAL_TIME", "DROP", True, "ring", 1)
REALTIME_FIFO = QoS("REAL_TIME", "DROP", True, "fifo", 64)
REALTIME_RELIABLE = QoS("REAL_TIME", "BLOCK", True, "fifo", 1024)
CONTROL = QoS("INTERACTIVE_HIGH", "BLOCK", True, "fifo", 64)
# Commands that a loop drains while it waits on another input (force_acq on the sensor
# samples, kinematics on the states): a full FIFO would stall the session's whole reception,
# the input the loop waits for with it, and nothing would drain it again. A ring drops the
# oldest instead.
CONTROL_NEWEST = QoS("INTERACTIVE_HIGH", "BLOCK", True, "ring", 64)
BULK = QoS("DATA_LOW", "DROP", False, "fifo", 256)
# What the emulated hardware publishes in real time: never BLOCK. A servo loop does not wait for
# its host: with BLOCK, a peer that stopped reading (a board shutting down) would freeze the
# emulator's tick in put() for zenoh's 5 s block timeout. A full queue holds a put at most
# wait_before_drop (5 ms), then the newest message is dropped and counted (sequence gaps). In
# lockstep it all BLOCKs.
HARDWARE = QoS("REAL_TIME", "DROP", True, "fifo", 1024)
HARDWARE_STATUS = QoS("INTERACTIVE_HIGH", "DROP", True, "fifo", 64)


@dataclass(frozen=True)
class Stream:
    key: str  # below handarm/<deployment>/
    schema: Schema | None  # None: a liveliness token
    # one role; "*": every process on its own {role} key; a tuple: each of these on its own
    publisher: str | tuple[str, ...]
    subscribers: tuple[str, ...]
    rate: str
    qos: QoS
    doc: str
    targets: tuple[str, ...] = ()  # {role} names the receiver, one of these (fault/{role})

    @property
    def per_controller(self) -> bool:
        return "{controller}" in self.key

    @property
    def roles(self) -> tuple[str, ...]:
        """The roles that fill {role}: the target, or else the publisher's own key."""
        if self.targets:
            return self.targets
        return ROLES if self.publisher == "*" else tuple(self.publisher)  # a tuple of roles

    @property
    def publisher_text(self) -> str:
        if self.publisher == "*":
            return "every process (role = its own)"
        if isinstance(self.publisher, tuple):
            return f"each of {', '.join(self.publisher)} (role = its own)"
        return self.publisher


HW_READERS = ("servo_comm", "recorder")
HARDWARE_ROLES = ("emulator", "servo_comm", "force_acq", "kinematics")
# The roles that watch and steer but run no loop. The bus never waits for them, nor for any
# session but the loop's (session.ONLY_LOOPS_HOLD: decided by the link, not the role).
OBSERVER_ROLES = ("recorder", "operator", "monitor", "injector")
STREAMS: tuple[Stream, ...] = (
    Stream("ctrl/{controller}/state", msg.CONTROLLER_STATE, "emulator", HW_READERS,
           "set-point period (1 ms; 4 ms at the 250 Hz kinematics rate), and on a mode change",
           HARDWARE, "joint state, once per set-point period"),
    Stream("ctrl/{controller}/setpoint", msg.SETPOINT, "servo_comm", ("emulator", "recorder"),
           "set-point period (1 ms; 4 ms at the 250 Hz kinematics rate, as launched; 28 ms "
           "like the original)", REALTIME_FIFO,
           "joint set-points with velocity feed-forward"),
    Stream("ctrl/{controller}/status", msg.CONTROLLER_STATUS, "emulator",
           (*HW_READERS, "monitor", "operator"), "10 Hz and on every change", HARDWARE_STATUS,
           "state machine and counters"),
    Stream("ctrl/{controller}/command", msg.CONTROLLER_COMMAND, "servo_comm",
           ("emulator", "recorder"), "on event", CONTROL, "reset and emergency stop"),
    Stream("ctrl/{controller}/alive", None, "emulator", ("servo_comm", "monitor"), "token",
           CONTROL, "liveliness token of the controller"),
    Stream("sensors/raw", msg.SENSOR_SAMPLE, "emulator", ("force_acq", "recorder"),
           "the sensor rate (1 kHz), in blocks of a set-point period (250 Hz)", HARDWARE,
           "fingertip and palm force readings"),
    Stream("truth", msg.TRUTH, "emulator", ("recorder",),
           "every tick (1 kHz), in blocks of a set-point period (250 Hz)", BULK,
           "ground truth for tests and recordings; never read by the supervisor"),
    Stream("clock/tick", msg.TICK, "clock", ("emulator",), "lockstep only",
           REALTIME_RELIABLE, "advance the hardware to a tick (never dropped; on the "
           "set-points' priority lane, so it does not overtake the set-points sent before it)"),
    Stream("sys/state", msg.SYSTEM_STATE, "servo_comm", ("kinematics", "force_acq",
                                                        "recorder", "monitor"),
           "kinematics rate (250 Hz), and when a mode changes", REALTIME,
           "15-joint system state"),
    Stream("sys/forces", msg.FILTERED_FORCES, "force_acq", ("kinematics", "recorder",
                                                           "monitor"),
           "kinematics rate (250 Hz), and when a sensor fault changes", REALTIME,
           "filtered forces, base frame"),
    Stream("sys/setpoint", msg.JOINT_SETPOINT, "kinematics", ("servo_comm", "recorder"),
           "kinematics rate (250 Hz)", REALTIME_FIFO, "15-joint set-point"),
    Stream("sys/diag", msg.SOLVER_DIAGNOSTICS, "kinematics", ("recorder", "monitor",
                                                               "operator"),
           "kinematics rate", BULK, "solver diagnostics"),
    Stream("sys/status", msg.SYSTEM_STATUS, "servo_comm", ("kinematics", "force_acq",
                                                          "recorder", "monitor", "operator"),
           "10 Hz and on every change", CONTROL, "system mode"),
    Stream("ops/command", msg.OPERATOR_COMMAND, "operator", ("servo_comm", "kinematics",
                                                            "force_acq", "recorder"),
           "on event", CONTROL_NEWEST, "operator commands"),
    Stream("ops/reply/{role}", msg.OPERATOR_REPLY, ("servo_comm", "force_acq", "kinematics"),
           ("operator", "recorder", "monitor"),
           "on event", CONTROL, "each board's answer to an operator command it handles"),
    Stream("proc/{role}/alive", None, "*", ("monitor", "servo_comm", "operator"), "token",
           CONTROL,
           "liveliness token of every process"),
    Stream("proc/{role}/heartbeat", msg.HEARTBEAT, HARDWARE_ROLES, ("servo_comm", "recorder",
                                                                    "monitor"),
           "heartbeat_hz (20 Hz)", REALTIME_FIFO, "scheduled and alive: a liveliness token "
           "outlives a stopped process by zenoh's lease (10 s), a heartbeat does not"),
    Stream("proc/{role}/inputs", msg.INPUT_STATUS, HARDWARE_ROLES, ("recorder", "monitor",
                                                                    "operator"),
           "1 Hz, and within 0.1 s of a refusal", HARDWARE_STATUS,
           "what the process refused on its inputs, per reason (never waits for a reader)"),
    Stream("sys/fault/{role}", msg.FAULT_REPORT, ("force_acq", "kinematics"),
           ("servo_comm", "recorder", "monitor", "operator"), "on event", REALTIME_RELIABLE,
           "a fault detected in an input (force reflex, stale or frozen forces): safe hold"),
    Stream("fault/{role}", msg.FAULT_COMMAND, "injector", (*HARDWARE_ROLES, "recorder"),
           "on event", CONTROL, "a fault to inject, to the process of the key (applied only "
           "where fault injection is enabled)", targets=HARDWARE_ROLES),
    Stream("fault/reply/{role}", msg.FAULT_REPLY, HARDWARE_ROLES, ("injector", "recorder"),
           "on event", CONTROL, "each process's answer to a fault command"),
)


def stream(rel_key: str) -> Stream:
    """The table row of a key template, e.g. stream('ctrl/{controller}/state')."""
    for s in STREAMS:
        if s.key == rel_key:
            return s
    raise KeyError(f"no stream {rel_key!r} in the key table")


# Each row by name: code names a stream by its constant, text (a fault spec, a CLI argument)
# by its key through `stream`.
CTRL_STATE = stream("ctrl/{controller}/state")
CTRL_SETPOINT = stream("ctrl/{controller}/setpoint")
CTRL_STATUS = stream("ctrl/{controller}/status")
CTRL_COMMAND = stream("ctrl/{controller}/command")
CTRL_ALIVE = stream("ctrl/{controller}/alive")
SENSORS_RAW = stream("sensors/raw")
TRUTH = stream("truth")
CLOCK_TICK = stream("clock/tick")
SYS_STATE = stream("sys/state")
SYS_FORCES = stream("sys/forces")
SYS_SETPOINT = stream("sys/setpoint")
SYS_DIAG = stream("sys/diag")
SYS_STATUS = stream("sys/status")
OPS_COMMAND = stream("ops/command")
OPS_REPLY = stream("ops/reply/{role}")
PROC_ALIVE = stream("proc/{role}/alive")
PROC_HEARTBEAT = stream("proc/{role}/heartbeat")
PROC_INPUTS = stream("proc/{role}/inputs")
SYS_FAULT = stream("sys/fault/{role}")
FAULT = stream("fault/{role}")
FAULT_REPLY = stream("fault/reply/{role}")


def prefix(deployment: str) -> str:
    if not DEPLOYMENT.match(deployment):
        raise ValueError(f"deployment name {deployment!r}: use 1-32 of a-z 0-9 _ -, "
                         "starting with a letter or digit")
    return f"handarm/{deployment}"


def key(deployment: str, stream: Stream, controller: str | None = None,
        role: str | None = None) -> str:
    """The concrete key of a stream."""
    rel = stream.key
    if stream.per_controller:
        if controller not in msg.CONTROLLERS:
            raise ValueError(f"{stream.key}: controller must be one of {msg.CONTROLLERS}")
        rel = rel.replace("{controller}", controller)
    if "{role}" in rel:
        if role not in stream.roles:
            raise ValueError(f"{stream.key}: role must be one of {stream.roles}")
        rel = rel.replace("{role}", role)
    return f"{prefix(deployment)}/{rel}"


def wildcard(deployment: str, s: Stream) -> str:
    """A key expression matching every concrete key of a stream."""
    rel = s.key.replace("{controller}", "*").replace("{role}", "*")
    return f"{prefix(deployment)}/{rel}"


def key_of_role(s: Stream, role: str) -> bool:
    """Whether `role` publishes on its own {role} key of `s` (a token, a reply)."""
    return s.publisher == "*" or (isinstance(s.publisher, tuple) and role in s.publisher)


def publications(deployment: str, role: str) -> tuple[str, ...]:
    """Key expressions `role` may publish on (the access-control rules derive from this)."""
    if role not in ROLES:
        raise ValueError(f"unknown role {role!r}; roles: {', '.join(ROLES)}")
    out = []
    for s in STREAMS:
        if s.publisher == role:
            out.append(wildcard(deployment, s))
        elif key_of_role(s, role):
            out.append(key(deployment, s, role=role))  # its own key only
    return tuple(out)


def subscriptions(deployment: str, role: str) -> tuple[str, ...]:
    """Key expressions `role` subscribes to (the recorder's list derives from this)."""
    if role not in ROLES:
        raise ValueError(f"unknown role {role!r}; roles: {', '.join(ROLES)}")
    return tuple(wildcard(deployment, s) for s in STREAMS if role in s.subscribers)
