"""The emulator process: the hardware on the bus (read -> update -> write, once per tick).

read:   drain commands and set-points (untrusted bytes: decoded and validated, rejects
        counted; in real time a thread takes each set-point as it arrives, stamps it and
        queues it for the next tick), and in lockstep wait for the clock's tick;
update: `Hardware.tick` (controllers, PD laws, plant, world, sensors);
write:  each controller's state (once per set-point period, and at once when its mode
        changes), status (10 Hz and on change), the sensor samples (taken at the sensor
        rate, sent in blocks the tick before the states: force_acq filters them and its
        forces are there when the kinematics cycle of the states starts), the ground truth
        (every tick, sent in blocks with the states), the heartbeat (heartbeat_hz); a frozen
        controller (an injected fault) publishes nothing. Blocks: `blocks.RowBlock`.

A controller exchanges one state and one set-point with the host per set-point period
(`setpoint_period_s`; 28 ms is the LSI-11 period of the Unimation controllers); its joint
processors servo at every tick in between. A state every tick would send, at the 250 Hz
kinematics rate, three of four states that no board uses, and their transport and decoding
take the CPU the loop needs.

Fault commands (`fault/emulator`) are taken every FAULT_POLL_TICKS ticks: message faults go to
the interposer (installed only with fault injection enabled), sensor and controller faults to
`Hardware.inject`.

Real-time clock: ticks are scheduled on absolute deadlines of the monotonic clock (sleep to
the next deadline; a tick that starts more than one period late counts as an overrun and the
schedule restarts from now, it is not caught up in a burst). Lockstep: the process advances
exactly to the tick number each clock/tick message gives.
"""

from __future__ import annotations

import collections
import contextlib
import dataclasses
import gc
import logging
import threading
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import zenoh

from handarm.config import Config
from handarm.protocol import interposer, keys, session
from handarm.protocol import messages as msg
from handarm.protocol.codec import DecodeStats, Encoder
from handarm.protocol.fault_port import FaultPort
from handarm.protocol.fault_spec import FaultSpec
from handarm.protocol.heartbeat import Heartbeat
from handarm.protocol.input_status import InputReport
from handarm.runtime import realtime
from handarm.runtime.signals import StopFlag
from handarm.runtime.ticker import run_ticks

from .blocks import RowBlock
from .controller import STANDSTILL_WINDOW
from .hardware import JOINTS, Hardware, TickResult

SENDER = ROLE = "emulator"
FAULT_POLL_TICKS = 10


@dataclass
class _Ports:
    """The emulator's publishers, subscribers and encoders."""

    state: dict[str, zenoh.Publisher] = field(default_factory=dict)
    status: dict[str, zenoh.Publisher] = field(default_factory=dict)
    setpoint: Any = None  # ctrl/*/setpoint: one subscriber for the three controllers
    command: dict[str, Any] = field(default_factory=dict)
    tokens: list[Any] = field(default_factory=list)
    enc_state: dict[str, Encoder] = field(default_factory=dict)
    enc_status: dict[str, Encoder] = field(default_factory=dict)
    sensors: zenoh.Publisher | None = None
    truth: zenoh.Publisher | None = None
    tick: Any = None
    enc_sensors: Encoder | None = None
    enc_truth: Encoder | None = None


def warm_up(cfg: Config) -> None:
    """Compile (or load from numba's cache) every kernel the loop may call, before going live
    (a kernel first called in the loop stalls it: the first tick, the heartbeat's, did): a
    scratch hardware through a tick, a set-point, an estop, a tick with a fault (its kernels
    one call at a time), standstill and a reset."""
    hw = Hardware(cfg.emulator, cfg.world.plane)
    hw.tick()
    for c, ctrl in hw.controllers.items():
        hw.setpoint(c, {"sender": "warm-up", "epoch": 0, "seq": 1, "q": ctrl.hold_q.copy(),
                        "qdot": np.zeros(len(ctrl.hold_q)), "origin_ns": 0}, 0)
        hw.command(c, "estop")
    hw.inject(FaultSpec(kind="sensor", action="nan", sensor="all", count=1))
    for _ in range(STANDSTILL_WINDOW * 10):
        hw.tick()
        if all(ctrl.standstill for ctrl in hw.controllers.values()):
            break
    for c in hw.controllers:
        hw.command(c, "reset", "warm-up", 0)


class Emulator:
    def __init__(self, cfg: Config, zsession: zenoh.Session, lockstep: bool,
                 log: logging.Logger) -> None:
        self.cfg, self.session, self.lockstep, self.log = cfg, zsession, lockstep, log
        # in lockstep a tick takes what wall time its client takes: no set-point age check
        params = dataclasses.replace(cfg.emulator, setpoint_max_age_s=0.0) if lockstep \
            else cfg.emulator
        started = time.monotonic()
        warm_up(cfg)
        log.info("kernels compiled or loaded from the cache in %.1f s",
                 time.monotonic() - started)
        self.hw = Hardware(params, cfg.world.plane)
        # per controller: commands (the tick's thread), set-points (the receiving thread)
        self.stats = {name: DecodeStats() for name in JOINTS}
        self.setpoint_stats = {name: DecodeStats() for name in JOINTS}
        self.overruns = 0
        # (controller, decoded set-point or None if refused, rx ns), oldest first
        self.inbox: collections.deque[tuple[str, dict[str, Any] | None, int]] = \
            collections.deque()
        self.status_every = max(1, round(1.0 / (cfg.emulator.status_hz * cfg.emulator.tick_s)))
        # the states go out once per set-point period (the exchange with the host), and at
        # once when a controller's mode changes
        self.state_every = {c: ctrl.config.period_ticks for c, ctrl in self.hw.controllers.items()}
        self.sent_mode = dict.fromkeys(JOINTS, "")
        period = min(self.state_every.values())
        self.truth = RowBlock(msg.TRUTH, min(period, msg.TRUTH_BLOCK_MAX))
        self.sensor_block = RowBlock(msg.SENSOR_SAMPLE, max(1, min(
            period // self.hw.sensors.every, msg.SENSOR_BLOCK_MAX)))
        self.block_period = period
        self.bus = session.Bus(zsession, cfg.bus.deployment)
        self.ports = self._declare()
        self.heartbeat = Heartbeat(self.bus, ROLE, cfg.bus.heartbeat_hz)
        self.refusals = InputReport(self.bus, ROLE, {
            **{f"ctrl/{c}/command": s for c, s in self.stats.items()},
            **{f"ctrl/{c}/setpoint": s for c, s in self.setpoint_stats.items()}}, log)
        self.interposer = interposer.installed()
        self.faults = FaultPort(self.bus, ROLE, self.interposer is not None,
                                self._apply_fault, log)

    def _apply_fault(self, spec: FaultSpec) -> str:
        assert self.interposer is not None, "the fault port refuses without fault injection"
        if spec.kind == "message":
            return self.interposer.apply(spec)
        if spec.kind == "clear":
            self.interposer.clear(spec.stream)
            if not spec.stream:
                self.hw.clear()
            return spec.describe()
        return self.hw.inject(spec)

    def _publisher(self, stream: keys.Stream, controller: str | None = None) -> zenoh.Publisher:
        """A publisher with the stream's QoS; in lockstep nothing may be dropped (BLOCK)."""
        if self.lockstep:
            stream = dataclasses.replace(stream, qos=dataclasses.replace(stream.qos,
                                                                         congestion="BLOCK"))
        return self.bus.publisher(stream, controller)

    def _declare(self) -> _Ports:
        bus, b = self.bus, _Ports()
        for c in msg.CONTROLLERS:
            n = msg.CONTROLLER_JOINTS[c]
            b.state[c] = self._publisher(keys.CTRL_STATE, c)
            b.status[c] = self._publisher(keys.CTRL_STATUS, c)
            b.command[c] = bus.subscriber(keys.CTRL_COMMAND, c)
            b.enc_state[c] = Encoder(msg.CONTROLLER_STATE, f"{SENDER}/{c}", joints=n)
            b.enc_status[c] = Encoder(msg.CONTROLLER_STATUS, f"{SENDER}/{c}", joints=n)
            b.tokens.append(bus.token(keys.CTRL_ALIVE, c))
        b.setpoint = bus.subscriber(keys.CTRL_SETPOINT)
        b.sensors = self._publisher(keys.SENSORS_RAW)
        b.truth = self._publisher(keys.TRUTH)
        b.enc_sensors = Encoder(msg.SENSOR_SAMPLE, SENDER)
        b.enc_truth = Encoder(msg.TRUTH, SENDER)
        if self.lockstep:
            b.tick = bus.subscriber(keys.CLOCK_TICK)
        b.tokens.append(bus.token(keys.PROC_ALIVE, role=ROLE))
        return b

    # ---------------------------------------------------------------- read

    def _read(self) -> None:
        if self.hw.tick_count % FAULT_POLL_TICKS == 0:
            self.faults.poll()
            self.refusals.poll(time.monotonic())
        for c in msg.CONTROLLERS:
            stats = self.stats[c]
            while (sample := self.ports.command[c].try_recv()) is not None:
                m = stats.decode(msg.CONTROLLER_COMMAND, sample.payload.to_bytes())
                if m is None or m["controller"] != c:
                    continue  # refused (counted in stats)
                accepted = self.hw.command(c, m["command"], m["sender"], m["epoch"])
                self.log.info("%s: command %s (%s) %s", c, m["command"], m["reason"],
                              "accepted" if accepted else "refused")
        if self.lockstep:  # in the order they came, before the tick that followed them
            while (sample := self.ports.setpoint.try_recv()) is not None:
                self._take_setpoint(sample)
        inbox = self.inbox
        while inbox:
            c, m, rx = inbox.popleft()
            if m is None:
                counters = self.hw.controllers[c].counters
                counters.received += 1
                counters.rejected_invalid += 1
            else:
                self.hw.setpoint(c, m, rx)

    def _take_setpoint(self, sample: zenoh.Sample) -> None:
        """Decode one set-point as it arrives; it is applied at the next tick (`_read`).
        rx = when it was received and validated: the end of the loop's latency."""
        c = str(sample.key_expr).split("/")[-2]
        if c not in JOINTS:
            return
        m = self.setpoint_stats[c].decode(msg.SETPOINT, sample.payload.to_bytes(),
                                 joints=msg.CONTROLLER_JOINTS[c])
        if m is not None and m["controller"] != c:
            m = None
        self.inbox.append((c, m, time.monotonic_ns()))

    def _receive_setpoints(self, stop: StopFlag) -> None:
        """Real time: a thread blocked in recv, so that a set-point is taken when it arrives,
        not at the next tick (closing the session wakes it)."""
        try:
            while not stop.is_set():
                self._take_setpoint(self.ports.setpoint.recv())
        except zenoh.ZError:
            if not stop.is_set():
                raise

    # ---------------------------------------------------------------- write

    def _write(self, r: TickResult, report: bool) -> None:
        hw, b = self.hw, self.ports
        now = time.monotonic_ns()
        self.heartbeat.beat(now * 1e-9)
        for c, ctrl in hw.controllers.items():
            if hw.frozen(c):
                continue  # its processor hangs: nothing from it (its status change waits)
            idx = JOINTS[c]
            if report or hw.tick_count % self.state_every[c] == 0 or \
                    ctrl.mode != self.sent_mode[c]:
                self.sent_mode[c] = ctrl.mode
                b.state[c].put(b.enc_state[c].encode({
                    "controller": c, "tick": hw.tick_count, "mode": ctrl.mode,
                    "q": hw.state.q_meas[idx], "qdot": hw.state.qd_meas[idx],
                    "q_cmd": ctrl.q_cmd, "tau": hw.state.tau[idx],
                    "setpoint_seq": ctrl.last_seq, "setpoint_origin_ns": ctrl.last_origin_ns,
                    "setpoint_rx_ns": ctrl.last_rx_ns}, origin_ns=now))
            if ctrl.take_changed() or hw.tick_count % self.status_every == 0:
                self._status(c)
        reading = r.reading
        if reading is not None:
            full = self.sensor_block.add(hw.tick_count, reading.tips, reading.palm,
                                         reading.saturated)
            if full or (hw.tick_count + 1) % self.block_period == 0:
                self.send_sensors(now)
        if report:
            self.send_sensors(now)
        if self.truth.add(hw.tick_count, hw.state.q, hw.state.qd, r.tips, r.palm) or report:
            self.send_truth(now)

    def send_sensors(self, origin_ns: int | None = None) -> None:
        """The sensor samples held, if any (origin_ns: the last sample's time)."""
        if self.sensor_block.rows:
            fields = self.sensor_block.take()
            sensors = self.hw.sensors  # its count is the newest sample's
            fields["sample"] = sensors.samples - fields["samples"] + 1
            fields["period_ticks"] = sensors.every
            self.ports.sensors.put(self.ports.enc_sensors.encode(fields, origin_ns=origin_ns))

    def send_truth(self, origin_ns: int | None = None) -> None:
        """The truth rows held, if any (origin_ns: the last row's time)."""
        if self.truth.rows:
            self.ports.truth.put(self.ports.enc_truth.encode(self.truth.take(),
                                                         origin_ns=origin_ns))

    def _status(self, c: str) -> None:
        ctrl, cfg = self.hw.controllers[c], self.cfg.emulator
        k = ctrl.counters
        self.ports.status[c].put(self.ports.enc_status[c].encode({
            "controller": c, "mode": ctrl.mode, "fault": ctrl.fault,
            "standstill": ctrl.standstill, "hold_q": ctrl.hold_q, "tick": self.hw.tick_count,
            "watchdog_ms": cfg.watchdog_s * 1e3, "setpoint_period_ms": cfg.setpoint_period_s
            * 1e3, "received": k.received, "applied": k.applied,
            "rejected_stale": k.rejected_stale, "rejected_foreign": k.rejected_foreign,
            "owner": "" if ctrl.owner is None else ctrl.owner[0],
            "owner_epoch": 0 if ctrl.owner is None else ctrl.owner[1],
            "rejected_invalid": k.rejected_invalid,
            "rejected_limits": k.rejected_limits, "rejected_mode": k.rejected_mode,
            "missed_periods": k.missed_periods, "overruns": self.overruns,
            "setpoint_tick": ctrl.last_setpoint_tick, "fault_tick": ctrl.fault_tick}))

    # ---------------------------------------------------------------- the loop

    def step(self, report: bool = False) -> None:
        """One tick; `report`: its states go out whatever the set-point period (in lockstep,
        the tick a client asked for: it waits for them)."""
        self._read()
        self._write(self.hw.tick(), report)

    def run(self, stop: StopFlag) -> None:
        gc.collect()
        gc.freeze()  # start-up objects never again scanned: shorter collector pauses
        if self.lockstep:
            self._run_lockstep(stop)
        else:
            self._run_realtime(stop)

    def _run_realtime(self, stop: StopFlag) -> None:
        def overrun() -> None:  # counted live: every ControllerStatus reports it
            self.overruns += 1

        realtime.promote(self.cfg.realtime.priority, self.log, self.cfg.realtime.required)
        receiver = threading.Thread(target=self._receive_setpoints, args=(stop,),
                                    name="emulator-setpoints", daemon=True)
        receiver.start()
        try:
            run_ticks(round(self.cfg.emulator.tick_s * 1e9), self.step, stop, overrun)
        finally:
            stop.set()
            # an undrained channel stalls close(); one still borrowed by the receiver blocked
            # in recv() is empty, and closing the session wakes it (RuntimeError: borrowed)
            with contextlib.suppress(zenoh.ZError, RuntimeError):
                self.ports.setpoint.undeclare()
            receiver.join(1.0)

    def _run_lockstep(self, stop: StopFlag) -> None:
        stats = DecodeStats()
        while not stop.is_set():
            sample = self._recv(stop)
            if sample is None:
                continue
            m = stats.decode(msg.TICK, sample.payload.to_bytes())
            if m is None:
                self.log.warning("clock/tick refused: %s", stats.last_error)
                continue
            while self.hw.tick_count < m["tick"] and not stop.is_set():
                self.step(report=self.hw.tick_count + 1 == m["tick"])

    def _recv(self, stop: StopFlag) -> Any:
        """Wait for the next tick message without blocking shutdown (polls at 1 ms: a blocking
        recv would not return to the interpreter for SIGINT/SIGTERM; lockstep has no timing
        to keep)."""
        while not stop.is_set():
            sample = self.ports.tick.try_recv()
            if sample is not None:
                return sample
            self.faults.poll()  # between ticks too: a lockstep client may not be ticking
            stop.wait(0.001)
        return None


def run(cfg: Config, zconfig: zenoh.Config, lockstep: bool, stop: StopFlag,
        log: logging.Logger) -> int:
    faulty = interposer.install(ROLE) if cfg.faults.enabled else None
    try:
        with session.open_session(zconfig) as zs:
            emulator = Emulator(cfg, zs, lockstep, log)
            log.info("up: deployment %s, clock %s, %d controllers, watchdog %.0f ms, set-point "
                     "period %.0f ms%s", cfg.bus.deployment, "lockstep" if lockstep else "real",
                     len(JOINTS), cfg.emulator.watchdog_s * 1e3,
                     cfg.emulator.setpoint_period_s * 1e3,
                     ", fault injection enabled" if faulty else "")
            try:
                emulator.run(stop)
            finally:
                try:
                    emulator.send_sensors()  # the last ticks' rows
                    emulator.send_truth()
                finally:
                    emulator.faults.close()
                log.info("stopping after %d ticks (%d overruns)", emulator.hw.tick_count,
                         emulator.overruns)
    finally:
        if faulty is not None:
            interposer.uninstall()
    return 0
