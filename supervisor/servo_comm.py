"""Board 1, servo communication: the only process that commands the controllers.

Four loops (board.serve), each read -> update -> write:

- upstream (per controller state: once per set-point period): the newest ControllerState of
  each controller -> `Assembly` ->
  one SystemState at the kinematics rate, and at once on a mode change (origin_ns kept:
  latency is measured from the controllers' sample);
- downstream (per kinematics set-point): JointSetpoint -> `SetpointGuard` (the last line of
  defence: joint limits, velocity limits, jumps) -> three SetPoints at the controllers'
  set-point period; a refused set-point puts the system in safe hold;
- supervision (100 Hz): controller statuses, liveliness of controllers and boards, state age,
  heartbeats (3.5 periods), the start-up timeout, operator commands -> `Supervisor` ->
  controller commands (estop, reset) and SystemStatus;
- fault reports (on event): a board's FaultReport (force reflex, stale forces) -> safe hold
  and estop to every controller at once.

System modes: STARTING (a controller or a required board missing), READY (every controller
READY or RUNNING), RUNNING (all RUNNING), SAFE_HOLD (latched fault: one controller faulted,
lost or silent, a board lost, silent (heartbeat) or never started, a fault report, a refused
set-point, an operator estop; every controller is sent estop). Leaving SAFE_HOLD needs an
operator reset, accepted only once the fault's cause is gone; servo_comm then resets each
controller (retrying until it is at standstill) and the system is READY when all are.
"""

from __future__ import annotations

import logging
import secrets
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import zenoh

from handarm.config import Config
from handarm.kinematics import models
from handarm.protocol import keys, session
from handarm.protocol import messages as msg
from handarm.protocol.codec import DecodeStats, Encoder, SeqTracker, new_epoch
from handarm.protocol.heartbeat import TIMEOUT_PERIODS
from handarm.runtime.signals import StopFlag

from . import board
from .board_params import ServoCommParams
from .rate import RateGate, decimation

ROLE = "servo_comm"
CONTROLLERS = msg.CONTROLLERS
SLICES = msg.CONTROLLER_SLICES


# ------------------------------------------------------------------------------------ pure parts


def fresh_nonce() -> int:
    """A reset nonce no one can guess or have recorded: 63 random bits, never 0 (0: none)."""
    return secrets.randbits(63) or 1


class Assembly:
    """Collects the three controllers' states of one tick into the 15-joint system state."""

    def __init__(self) -> None:
        n = msg.SYSTEM_JOINTS
        self.q, self.qdot, self.q_cmd = np.zeros(n), np.zeros(n), np.zeros(n)
        self.ticks = dict.fromkeys(CONTROLLERS, -1)
        self.epochs = dict.fromkeys(CONTROLLERS, -1)  # a new one: the hardware restarted
        self.modes = dict.fromkeys(CONTROLLERS, "INIT")
        self.origin_ns = 0
        self.published_tick = -1

    def add(self, m: dict[str, Any]) -> int | None:
        """Take one decoded ControllerState; the tick once all three hold it, else None."""
        c, sl = m["controller"], SLICES[m["controller"]]
        if m["epoch"] != self.epochs[c]:  # a restarted controller counts its ticks from 0
            self.epochs[c] = m["epoch"]
            self.published_tick = -1
        self.q[sl], self.qdot[sl], self.q_cmd[sl] = m["q"], m["qdot"], m["q_cmd"]
        self.ticks[c], self.modes[c] = m["tick"], m["mode"]
        if c == CONTROLLERS[0]:
            self.origin_ns = m["origin_ns"]
        tick = m["tick"]
        if tick > self.published_tick and all(t == tick for t in self.ticks.values()):
            self.published_tick = tick
            return tick
        return None

    def modes_text(self) -> str:
        return ",".join(self.modes[c] for c in CONTROLLERS)


class SetpointGuard:
    """The last line of defence on every outgoing set-point (15-joint system order)."""

    def __init__(self, qlim: np.ndarray, qdot_max: np.ndarray, tick_s: float,
                 margin: float) -> None:
        self.qlim, self.qdot_max, self.tick_s, self.margin = qlim, qdot_max, tick_s, margin
        self._previous: tuple[int, np.ndarray] | None = None

    def forget(self) -> None:
        """After a reset the controllers themselves check the first set-point (= hold_q)."""
        self._previous = None

    def check(self, tick: int, q: np.ndarray, qdot: np.ndarray, period_ticks: int = 1
              ) -> str | None:
        """None if the set-point may go out, else why not (it is then not remembered).
        A jump is allowed the velocity limit over the ticks since the previous set-point, at
        least one set-point period (`period_ticks`): the kinematics integrates over its own
        period, and a late cycle's set-point can follow the previous one by a single tick."""
        low, high = q < self.qlim[0], q > self.qlim[1]
        if low.any() or high.any():
            j = int(np.flatnonzero(low | high)[0])
            return f"joint {j} position {q[j]:.4f} outside [{self.qlim[0, j]:.4f}, " \
                   f"{self.qlim[1, j]:.4f}] rad"
        fast = np.abs(qdot) > self.qdot_max * (1.0 + 1e-9)  # the solver scales to the limit
        if fast.any():
            j = int(np.flatnonzero(fast)[0])
            return f"joint {j} velocity {qdot[j]:.3f} above {self.qdot_max[j]:.3f} rad/s"
        if self._previous is not None:
            tick0, q0 = self._previous
            if tick <= tick0:
                return f"tick {tick} not after the previous set-point's {tick0}"
            ticks = max(tick - tick0, period_ticks)
            step = self.qdot_max * (ticks * self.tick_s * self.margin) + 1e-12
            jump = np.abs(q - q0) > step
            if jump.any():
                j = int(np.flatnonzero(jump)[0])
                return f"joint {j} jumps {q[j] - q0[j]:+.4f} rad in {ticks} tick(s) " \
                       f"(at most {step[j]:.4f})"
        self._previous = (tick, q.copy())
        return None


@dataclass
class Supervisor:
    """The system mode from the controllers, the boards and the operator (no I/O, no clock:
    `update(now_s)` returns the controller commands to send)."""

    params: ServoCommParams
    mode: str = "STARTING"
    fault: str = ""
    controller_modes: dict[str, str] = field(default_factory=lambda: dict.fromkeys(
        CONTROLLERS, "INIT"))
    controller_faults: dict[str, str] = field(default_factory=lambda: dict.fromkeys(
        CONTROLLERS, "none"))
    last_state_s: dict[str, float] = field(default_factory=dict)
    alive: set[str] = field(default_factory=set)  # controllers and boards holding a token
    seen: set[str] = field(default_factory=set)  # ... that ever held one
    heartbeats: dict[str, tuple[float, float]] = field(default_factory=dict)  # role: last, period
    started_s: float | None = None  # the first update: the start-up timeout runs from it
    generation: int = 0  # +1 on every reset and every fault: the guard forgets on a change
    # in SAFE_HOLD, what a reset must carry (SystemStatus.reset_nonce); drawn by `nonces`
    reset_nonce: int = 0
    nonces: Callable[[], int] = field(default=fresh_nonce, repr=False)
    _estop_sent_s: float = -1.0
    _reset_started_s: float | None = None
    _reset_sent_s: float = -1.0

    def trip(self, fault: str) -> None:
        """Latch a fault (the first one is kept as the reason)."""
        if self.mode != "SAFE_HOLD":
            self.fault = fault
            self.mode = "SAFE_HOLD"
            self.reset_nonce = self.nonces()
            self._reset_started_s = None
            self._estop_sent_s = -1.0
            self.generation += 1

    def refine(self, c: str, fault: str) -> None:
        """A hold latched on a controller's state before its status named the fault: name it
        now ("controller puma: safe hold" -> "controller puma: watchdog")."""
        if self.mode == "SAFE_HOLD" and fault != "none" and \
                self.fault == f"controller {c}: safe hold":
            self.fault = f"controller {c}: {fault}"

    def request_reset(self, now_s: float, nonce: int) -> str | None:
        """An operator reset carrying `nonce`; None if taken, else why it is refused. Only
        this hold's nonce is taken, once: a reset taken draws the next (a reset that times out
        leaves the system in SAFE_HOLD, and the next reset needs the new one)."""
        if self.mode != "SAFE_HOLD":
            return f"nothing to reset (system {self.mode})"
        if nonce != self.reset_nonce:
            return f"refused: nonce {nonce} is not this safe hold's (a reset carries the " \
                   "reset_nonce of the newest SystemStatus)"
        cause = self._missing(now_s)
        if cause:
            return f"cannot reset: {cause}"
        self.reset_nonce = self.nonces()
        self._reset_started_s = now_s
        self._reset_sent_s = -1.0
        return None

    def _missing(self, now_s: float) -> str:
        for c in CONTROLLERS:
            if c not in self.alive:
                return f"controller {c} is not alive"
            age = now_s - self.last_state_s.get(c, -1e9)
            if age > self.params.state_timeout_s:
                return f"controller {c} silent for {age * 1e3:.0f} ms"
        for role in self.params.required:
            if role not in self.alive:
                return f"board {role} is not alive"
        return self._silent(now_s)

    def _silent(self, now_s: float) -> str:
        """The first process whose heartbeat is overdue (3.5 of its periods), or ''."""
        for role in ("emulator", *self.params.required):
            last, period = self.heartbeats.get(role, (now_s, 1.0))
            if now_s - last > TIMEOUT_PERIODS * period:
                return f"process {role} silent: no heartbeat for {(now_s - last) * 1e3:.0f} ms " \
                       f"(period {period * 1e3:.0f} ms)"
        return ""

    def update(self, now_s: float) -> list[tuple[str, str, str]]:
        """One supervision step: (controller, command, reason) to send."""
        commands: list[tuple[str, str, str]] = []
        if self.started_s is None:
            self.started_s = now_s
        if self.mode != "SAFE_HOLD":
            self._check_faults(now_s)
        if self.mode == "SAFE_HOLD":
            if self._reset_started_s is not None:
                return self._resetting(now_s)
            if now_s - self._estop_sent_s >= 0.1:  # until every controller holds
                commands = [(c, "estop", self.fault) for c in CONTROLLERS
                            if self.controller_modes[c] != "SAFE_HOLD" and c in self.alive]
                self._estop_sent_s = now_s
            return commands
        modes = set(self.controller_modes.values())
        if self._missing(now_s) or not modes <= {"READY", "RUNNING"}:
            self.mode = "STARTING"
        else:
            self.mode = "RUNNING" if modes == {"RUNNING"} else "READY"
        return commands

    def _check_faults(self, now_s: float) -> None:
        for c in CONTROLLERS:
            if self.controller_modes[c] == "SAFE_HOLD":
                fault = self.controller_faults[c]  # its status may not have come yet
                return self.trip(f"controller {c}: {fault if fault != 'none' else 'safe hold'}")
        watched = {*CONTROLLERS, *self.params.required}
        for name in sorted((self.seen - self.alive) & watched):
            kind = "controller" if name in CONTROLLERS else "board"
            return self.trip(f"{kind} {name} lost")
        silent = self._silent(now_s)
        if silent:
            return self.trip(silent)
        assert self.started_s is not None
        if now_s - self.started_s > self.params.startup_timeout_s:
            for name in sorted(watched - self.seen):
                kind = "controller" if name in CONTROLLERS else "board"
                return self.trip(f"{kind} {name} never started (start-up timeout "
                                 f"{self.params.startup_timeout_s:g} s)")
        if self.mode != "STARTING":  # a controller that falls silent once the system ran
            for c in CONTROLLERS:
                age = now_s - self.last_state_s.get(c, now_s)
                if age > self.params.state_timeout_s:
                    return self.trip(f"controller {c} silent for {age * 1e3:.0f} ms")
        return None

    def _resetting(self, now_s: float) -> list[tuple[str, str, str]]:
        assert self._reset_started_s is not None
        if all(m == "READY" for m in self.controller_modes.values()):
            self.mode, self.fault = "READY", ""
            self._reset_started_s = None
            self.generation += 1
            return []
        if now_s - self._reset_started_s > self.params.reset_timeout_s:
            self.fault = f"{self.fault} (reset timed out: not every controller reached " \
                         "standstill)"
            self._reset_started_s = None
            return []
        if now_s - self._reset_sent_s < 0.05:
            return []
        self._reset_sent_s = now_s
        return [(c, "reset", "operator reset") for c in CONTROLLERS
                if self.controller_modes[c] == "SAFE_HOLD"]


# ------------------------------------------------------------------------------------ the board


class ServoComm:
    role = ROLE

    def __init__(self, cfg: Config, bus: session.Bus, log: logging.Logger) -> None:
        self.inputs = board.Inputs()
        self.log, self.params = log, cfg.supervisor.servo_comm
        model = models.get("hand-arm")
        self.guard = SetpointGuard(model.qlim, model.qdot_max, cfg.emulator.tick_s,
                                   self.params.jump_margin)
        self.tick_s = cfg.emulator.tick_s
        self.supervisor = Supervisor(self.params)
        self.assembly = Assembly()
        self.state_gate = RateGate(decimation(cfg.supervisor.kinematics.rate_hz,
                                              cfg.emulator.tick_s))
        self.sent_modes = ("", "")  # (controller modes, system mode) last sent
        self.lock = threading.Lock()  # the supervisor's state: supervision vs. the others
        self.command_lock = threading.Lock()
        self.stats = {name: DecodeStats() for name in ("state", "status", "setpoint", "ops",
                                                       "heartbeat", "fault")}
        self.setpoint_seq = SeqTracker()
        # the controllers' set-point period, from the configuration they share with us; their
        # status says theirs, and a controller on another period is a fault (_drain_status)
        self.period_ticks = round(cfg.emulator.setpoint_period_s / cfg.emulator.tick_s)
        self.next_due = 0
        self.guard_generation = -1
        self.forwarded = self.rejected = 0
        self._status_changed = True
        # inputs
        self.sub_state = self.inputs.subscribe(bus, keys.CTRL_STATE)
        self.sub_status = self.inputs.subscribe(bus, keys.CTRL_STATUS)
        self.sub_setpoint = self.inputs.subscribe(bus, keys.SYS_SETPOINT)
        self.ops = board.OperatorCommands(bus, ROLE, self.inputs, ("estop", "reset"),
                                          self.stats["ops"])
        self.sub_heartbeat = self.inputs.subscribe(bus, keys.PROC_HEARTBEAT)
        self.sub_fault = self.inputs.subscribe(bus, keys.SYS_FAULT)
        liveliness = bus.session.liveliness()
        self.sub_alive = [self.inputs.add(
            liveliness.declare_subscriber(bus.subscription(token), history=True,
                                          handler=zenoh.handlers.FifoChannel(256)))
            for token in (keys.CTRL_ALIVE, keys.PROC_ALIVE)]
        # outputs, one boot epoch for all (the controllers' set-points are owned by the
        # (sender, epoch) of the reset that started them)
        epoch = new_epoch()
        self.pub_state = bus.publisher(keys.SYS_STATE)
        self.enc_state = Encoder(msg.SYSTEM_STATE, ROLE, epoch=epoch)
        self.pub_status = bus.publisher(keys.SYS_STATUS)
        self.enc_status = Encoder(msg.SYSTEM_STATUS, ROLE, epoch=epoch)
        self.pub_setpoint = {c: bus.publisher(keys.CTRL_SETPOINT, c) for c in CONTROLLERS}
        self.enc_setpoint = {c: Encoder(msg.SETPOINT, ROLE, epoch=epoch) for c in CONTROLLERS}
        self.pub_command = {c: bus.publisher(keys.CTRL_COMMAND, c) for c in CONTROLLERS}
        self.enc_command = {c: Encoder(msg.CONTROLLER_COMMAND, ROLE, epoch=epoch)
                            for c in CONTROLLERS}
        self._status_every = 1.0 / self.params.status_hz
        self._status_sent_s = -1.0

    def cycles(self) -> list[board.Cycle]:
        return [self.upstream, self.downstream, self.supervise, self.fault_reports]

    # ---------------------------------------------------------------- upstream: states

    def upstream(self) -> None:
        """The newest state of each controller that has come: behind after a stall, the
        older ones are skipped (never decoded), so the system state catches up at once
        instead of feeding the loop a backlog whose set-points arrive stale."""
        newest: dict[str, zenoh.Sample] = {}
        sample = self.sub_state.recv()
        while sample is not None:
            newest[str(sample.key_expr)] = sample
            sample = self.sub_state.try_recv()
        for key, sample in newest.items():
            self._take_state(key, sample)

    def _take_state(self, key: str, sample: zenoh.Sample) -> None:
        c = key.split("/")[-2]
        if c not in SLICES:
            return
        m = self.stats["state"].decode(msg.CONTROLLER_STATE, sample.payload.to_bytes(),
                                       msg.CONTROLLER_JOINTS[c])
        if m is None or m["controller"] != c:
            return
        a = self.assembly
        tick = a.add(m)
        with self.lock:
            self.supervisor.last_state_s[c] = time.monotonic()
            self.supervisor.controller_modes[c] = m["mode"]
            mode = self.supervisor.mode
        if tick is None:
            return
        modes = (a.modes_text(), mode)
        # at the kinematics rate (as the loop takes it), and at once when a mode changes
        if self.state_gate.due(tick) or modes != self.sent_modes:
            self.state_gate.take(tick)
            self.sent_modes = modes
            self.pub_state.put(self.enc_state.encode({
                "tick": tick, "q": a.q, "qdot": a.qdot, "q_cmd": a.q_cmd,
                "modes": modes[0], "mode": mode}, origin_ns=a.origin_ns))

    # ---------------------------------------------------------------- downstream: set-points

    def downstream(self) -> None:
        sample = self.sub_setpoint.recv()
        m = self.stats["setpoint"].decode(msg.JOINT_SETPOINT, sample.payload.to_bytes())
        if m is None or self.setpoint_seq.check(m) == "stale":
            return
        with self.lock:
            mode, generation = self.supervisor.mode, self.supervisor.generation
        if mode not in ("READY", "RUNNING"):
            return
        if generation != self.guard_generation:
            self.guard.forget()
            self.guard_generation = generation
            self.next_due = 0
        tick = m["tick"]
        if tick < self.next_due:
            return  # the controllers take one set-point per period: the newest at its start
        why = self.guard.check(tick, m["q"], m["qdot"], self.period_ticks)
        if why is not None:
            self.rejected += 1
            with self.lock:
                self.supervisor.trip(f"set-point refused: {why}")
            self.log.error("set-point of tick %d refused: %s", tick, why)
            return
        self.next_due = (tick // self.period_ticks + 1) * self.period_ticks
        for c in CONTROLLERS:
            sl = SLICES[c]
            self.pub_setpoint[c].put(self.enc_setpoint[c].encode(
                {"controller": c, "q": m["q"][sl], "qdot": m["qdot"][sl]},
                origin_ns=m["origin_ns"]))
        self.forwarded += 1

    # ---------------------------------------------------------------- fault reports

    def fault_reports(self) -> None:
        """A board's fault report (force reflex, stale forces): safe hold at once, every
        controller sent estop from this loop (the supervision loop's 10 ms would be late)."""
        sample = self.sub_fault.recv()
        m = self.stats["fault"].decode(msg.FAULT_REPORT, sample.payload.to_bytes())
        if m is None:
            return
        fault = f"{m['sender'].split('/')[0]}: {m['fault']}"
        with self.lock:
            first = self.supervisor.mode != "SAFE_HOLD"
            self.supervisor.trip(fault)
        if first:
            for c in CONTROLLERS:
                self._command(c, "estop", fault)
            self._status_changed = True
        self.log.error("fault report (tick %d): %s", m["tick"], fault)

    # ---------------------------------------------------------------- supervision

    def supervise(self) -> None:
        time.sleep(1.0 / self.params.supervise_hz)
        now = time.monotonic()
        with self.lock:
            before = (self.supervisor.mode, self.supervisor.fault)
            self._drain_status()
            self._drain_alive()
            self._drain_heartbeats(now)
            self._drain_ops(now)
            commands = self.supervisor.update(now)
            after = (self.supervisor.mode, self.supervisor.fault)
        if after != before:
            self.log.warning("system %s%s", after[0], f": {after[1]}" if after[1] else "")
            self._status_changed = True
        for c, command, reason in commands:
            self._command(c, command, reason)
        if self._status_changed or now - self._status_sent_s >= self._status_every:
            self._publish_status(now)

    def _drain_status(self) -> None:
        while (sample := self.sub_status.try_recv()) is not None:
            c = str(sample.key_expr).split("/")[-2]
            m = self.stats["status"].decode(msg.CONTROLLER_STATUS, sample.payload.to_bytes(),
                                            msg.CONTROLLER_JOINTS.get(c))
            if m is None or m["controller"] != c:
                continue
            # the mode comes from the states alone (in order, and one at every change): a
            # status that raced a newer state would set an old mode (a safe hold already reset)
            self.supervisor.controller_faults[c] = m["fault"]
            self.supervisor.refine(c, m["fault"])
            period = round(m["setpoint_period_ms"] * 1e-3 / self.tick_s)
            if period != self.period_ticks:
                self.supervisor.trip(f"controller {c}: set-point period {period} ticks, "
                                     f"configured {self.period_ticks} (emulator."
                                     "setpoint_period_s must be the same in every process)")

    def _drain_alive(self) -> None:
        for sub in self.sub_alive:
            while (sample := sub.try_recv()) is not None:
                parts = str(sample.key_expr).split("/")
                name = parts[-2]
                if sample.kind == zenoh.SampleKind.PUT:
                    self.supervisor.alive.add(name)
                    self.supervisor.seen.add(name)
                else:
                    self.supervisor.alive.discard(name)
                    self.log.warning("%s %s: liveliness token gone",
                                     "controller" if parts[-3] == "ctrl" else "process", name)

    def _drain_heartbeats(self, now: float) -> None:
        while (sample := self.sub_heartbeat.try_recv()) is not None:
            m = self.stats["heartbeat"].decode(msg.HEARTBEAT, sample.payload.to_bytes())
            if m is not None:
                role = str(sample.key_expr).split("/")[-2]
                self.supervisor.heartbeats[role] = (now, m["period_ms"] * 1e-3)

    def _drain_ops(self, now: float) -> None:
        for m in self.ops.take():
            if m["command"] == "estop":
                self.log.warning("operator estop (%s)", m["argument"] or "no reason given")
                self.supervisor.trip("operator estop")
                self.ops.replies.send(m, True, f"safe hold ({self.supervisor.fault})")
            else:  # reset
                refused = self.supervisor.request_reset(now, m["nonce"])
                self.log.warning("operator reset %s", refused or "taken")
                self.ops.replies.send(m, refused is None, refused or
                                      "resetting every controller (READY once at standstill)")
                self._status_changed = True  # the next nonce, at once

    def _command(self, c: str, command: str, reason: str) -> None:
        with self.command_lock:  # two loops command: one numbering of each controller's
            self.pub_command[c].put(self.enc_command[c].encode(
                {"controller": c, "command": command, "reason": reason[:200]}))

    def _publish_status(self, now: float) -> None:
        with self.lock:
            s = self.supervisor
            fields = {"mode": s.mode, "fault": s.fault[:200], "modes": ",".join(
                s.controller_modes[c] for c in CONTROLLERS), "forwarded": self.forwarded,
                "rejected": self.rejected,
                "reset_nonce": s.reset_nonce if s.mode == "SAFE_HOLD" else 0}
        self.pub_status.put(self.enc_status.encode(fields))
        self._status_changed = False
        self._status_sent_s = now

    def shutdown(self) -> None:
        """A controlled stop: every controller to safe hold before the session closes."""
        with self.lock:
            self.supervisor.trip("servo_comm stopping")
        for c in CONTROLLERS:
            self._command(c, "estop", "servo_comm stopping")
        self._publish_status(time.monotonic())


def run(cfg: Config, zconfig: zenoh.Config, stop: StopFlag, log: logging.Logger) -> int:
    return board.serve(ROLE, zconfig, lambda bus: ServoComm(cfg, bus, log), cfg, stop, log)
