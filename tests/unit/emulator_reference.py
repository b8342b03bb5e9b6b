"""The emulated hardware's tick as plain Python and numpy, the oracle of test_hardware_tick.py.

`ReferenceHardware.tick` is `Hardware.tick` as one Python call per part: the controllers'
state machine and interpolation in numpy (`ReferenceController`, the rules of
servo_emulator/controller.py's docstring), `plant.pd_torque` (the servo law, its integrators
enabled in READY and RUNNING), `World.step`, `World.contacts` and `ForceSensors.read`, with the
faults' hooks (hardware_faults.py) between them. The compiled tick must give the same bits.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from handarm.kinematics import models
from handarm.kinematics.contact import Plane
from handarm.protocol.fault_spec import FaultSpec
from handarm.servo_emulator import plant
from handarm.servo_emulator.controller import (
    STANDSTILL_RAD_S,
    STANDSTILL_WINDOW,
    ControllerConfig,
    Counters,
)
from handarm.servo_emulator.emulator_params import EmulatorParams
from handarm.servo_emulator.hardware import JOINTS, TickResult, controller_config
from handarm.servo_emulator.hardware_faults import Faults
from handarm.servo_emulator.sensors import ForceSensors
from handarm.servo_emulator.world import World


@dataclass
class _Segment:
    start: np.ndarray
    goal: np.ndarray
    velocity_ff: np.ndarray
    start_tick: int


@dataclass
class ReferenceController:
    config: ControllerConfig
    mode: str = "INIT"
    fault: str = "none"
    tick_count: int = 0
    counters: Counters = field(default_factory=Counters)
    hold_q: np.ndarray = field(init=False)
    q_cmd: np.ndarray = field(init=False)
    qdot_cmd: np.ndarray = field(init=False)
    standstill: bool = False
    last_seq: int = 0
    owner: tuple[str, int] | None = None
    last_setpoint_tick: int = 0
    last_setpoint_q: np.ndarray | None = None
    last_origin_ns: int = 0
    last_rx_ns: int = 0
    fault_tick: int = 0
    changed: bool = True
    _segment: _Segment | None = None

    def __post_init__(self) -> None:
        n = self.config.n
        self.hold_q = np.zeros(n)
        self.q_cmd = np.zeros(n)
        self.qdot_cmd = np.zeros(n)
        self._history = np.zeros((STANDSTILL_WINDOW, n))
        self._max_age_ns = round(self.config.max_age_s * 1e9)

    def accept_setpoint(self, sp: dict, rx_ns: int) -> str:
        c = self.counters
        c.received += 1
        sender, seq = (str(sp["sender"]), int(sp["epoch"])), int(sp["seq"])
        if self.owner is not None and sender != self.owner:
            c.rejected_foreign += 1
            return "rejected_foreign"
        if seq <= self.last_seq or (
                self._max_age_ns and rx_ns - int(sp["origin_ns"]) > self._max_age_ns):
            c.rejected_stale += 1
            return "rejected_stale"
        q, qdot = np.asarray(sp["q"], dtype=float), np.asarray(sp["qdot"], dtype=float)
        if q.shape != (self.config.n,) or qdot.shape != (self.config.n,) or not (
                np.all(np.isfinite(q)) and np.all(np.isfinite(qdot))):
            c.rejected_invalid += 1
            return "rejected_invalid"
        if self.mode not in ("READY", "RUNNING"):
            c.rejected_mode += 1
            return "rejected_mode"
        if self.mode == "READY" and np.any(
                np.abs(q - self.hold_q) > self.config.resume_counts * self.config.resolution):
            c.rejected_mode += 1
            return "rejected_mode"
        if not self._within_limits(q, qdot):
            c.rejected_limits += 1
            return "rejected_limits"
        self.owner, self.last_seq = sender, seq
        self.last_setpoint_tick = self.tick_count
        self.last_setpoint_q = q
        self.last_origin_ns, self.last_rx_ns = int(sp["origin_ns"]), rx_ns
        self._segment = _Segment(start=self.q_cmd.copy(), goal=q, velocity_ff=qdot,
                                 start_tick=self.tick_count)
        if self.mode == "READY":
            self._set_mode("RUNNING")
        c.applied += 1
        return "applied"

    def _within_limits(self, q: np.ndarray, qdot: np.ndarray) -> bool:
        cfg = self.config
        if np.any(q < cfg.qlim[0]) or np.any(q > cfg.qlim[1]):
            return False
        if np.any(np.abs(qdot) > cfg.qdot_max):
            return False
        previous = self.hold_q if self.last_setpoint_q is None or self.mode == "READY" \
            else self.last_setpoint_q
        ticks = max(self.tick_count - self.last_setpoint_tick, cfg.period_ticks) \
            if self.mode == "RUNNING" else cfg.period_ticks
        step_max = cfg.qdot_max * ticks * cfg.tick_s * cfg.jump_margin
        return bool(np.all(np.abs(q - previous) <= step_max))

    def command(self, name: str, q_meas: np.ndarray, sender: str = "", epoch: int = 0) -> bool:
        if name == "estop":
            self._trip("estop")
            return True
        if name == "reset" and self.mode == "SAFE_HOLD" and self.standstill:
            self.hold_q = self._inside(q_meas)
            self.q_cmd = self.hold_q.copy()
            self.qdot_cmd[:] = 0.0
            self.fault = "none"
            self.fault_tick = 0
            self.last_setpoint_q = None
            self._segment = None
            if self.owner != (sender, epoch):
                self.owner, self.last_seq = (sender, epoch), 0
            self._set_mode("READY")
            return True
        return False

    def tick(self, q_meas: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        cfg = self.config
        self._history[self.tick_count % STANDSTILL_WINDOW] = q_meas
        if self.mode == "INIT":
            self.hold_q = self._inside(q_meas)
            self.q_cmd = self.hold_q.copy()
            self._set_mode("READY")
        elif self.mode == "READY":
            self.q_cmd = self.hold_q.copy()
            self.qdot_cmd[:] = 0.0
        elif self.mode == "RUNNING":
            since = self.tick_count - self.last_setpoint_tick
            if since >= cfg.watchdog_ticks:
                self._trip("watchdog")
            else:
                if since >= cfg.period_ticks and since % cfg.period_ticks == 0:
                    self.counters.missed_periods += 1
                self._follow()
        if self.mode == "SAFE_HOLD":
            self._decelerate(q_meas)
        self.tick_count += 1
        return self.q_cmd, self.qdot_cmd

    def _follow(self) -> None:
        seg, cfg = self._segment, self.config
        assert seg is not None
        i = self.tick_count - seg.start_tick + 1
        if i <= cfg.period_ticks:
            rate = (seg.goal - seg.start) / (cfg.period_ticks * cfg.tick_s)
            self.q_cmd = seg.start + rate * (i * cfg.tick_s)
            self.qdot_cmd = rate
        else:
            self.qdot_cmd = seg.velocity_ff.copy()
            self.q_cmd = self.q_cmd + seg.velocity_ff * cfg.tick_s

    def _trip(self, fault: str) -> None:
        if self.mode == "SAFE_HOLD":
            return
        self.fault = fault
        self.fault_tick = self.tick_count
        self.standstill = False
        self._segment = None
        self._set_mode("SAFE_HOLD")

    def measured_speed(self) -> np.ndarray:
        w = min(self.tick_count + 1, STANDSTILL_WINDOW) - 1
        if w < 1:
            return np.full(self.config.n, np.inf)
        now = self._history[self.tick_count % STANDSTILL_WINDOW]
        then = self._history[(self.tick_count - w) % STANDSTILL_WINDOW]
        return np.abs(now - then) / (w * self.config.tick_s)

    def _decelerate(self, q_meas: np.ndarray) -> None:
        cfg = self.config
        if not self.standstill:
            dv = cfg.decel_limit * cfg.tick_s
            v = self.qdot_cmd
            self.qdot_cmd = np.sign(v) * np.maximum(np.abs(v) - dv, 0.0)
            self.q_cmd = np.clip(self.q_cmd + self.qdot_cmd * cfg.tick_s, cfg.qlim[0],
                                 cfg.qlim[1])
            if not np.any(self.qdot_cmd) and np.all(self.measured_speed() < STANDSTILL_RAD_S):
                self.standstill = True
                self.hold_q = self._inside(q_meas)
                self.q_cmd = self.hold_q.copy()
                self.changed = True
        else:
            self.q_cmd = self.hold_q.copy()
            self.qdot_cmd[:] = 0.0

    def _inside(self, q_meas: np.ndarray) -> np.ndarray:
        return np.clip(q_meas, self.config.qlim[0], self.config.qlim[1])

    def _set_mode(self, mode: str) -> None:
        self.mode = mode
        self.changed = True

    def take_changed(self) -> bool:
        changed, self.changed = self.changed, False
        return changed


class ReferenceHardware:
    def __init__(self, params: EmulatorParams, plane: Plane | None) -> None:
        self.params = params
        self.model = models.get("hand-arm")
        self.plant_params = plant.hand_arm_params()
        q0 = np.asarray(params.start, dtype=float) if params.start else self.model.q0
        self.state = plant.make_state(self.plant_params, q0)
        self.controllers = {name: ReferenceController(controller_config(params, name))
                            for name in JOINTS}
        self.world = World(self.model, plane if params.plane_contact else None,
                           params.object if params.held_object else None)
        self.sensors = ForceSensors(params.sensors, params.tick_s)
        self.tick_count = 0
        self._q_cmd = q0.copy()
        self._qd_cmd = np.zeros(15)
        self._tau = np.zeros(15)
        # the joint processors' integrators and their enables (READY or RUNNING)
        self._integral = np.zeros(15)
        self._integrate = np.zeros(15)
        self._contacts = self.world.contacts(self.state.q, self.state.qd)
        self._faults = Faults(params.tick_s, params.sensors,
                              {name: int(idx[0]) for name, idx in JOINTS.items()})
        self._faulty = False

    def q_meas(self, controller: str) -> np.ndarray:
        return self.state.q_meas[JOINTS[controller]]

    def setpoint(self, controller: str, message: dict, rx_ns: int) -> str:
        if self._faulty and controller in self._faults.hung:
            return "rejected_frozen"
        return self.controllers[controller].accept_setpoint(message, rx_ns)

    def command(self, controller: str, name: str, sender: str = "", epoch: int = 0) -> bool:
        if self._faulty and controller in self._faults.hung:
            return False
        return self.controllers[controller].command(name, self.q_meas(controller), sender,
                                                    epoch)

    def inject(self, spec: FaultSpec) -> str:
        text = self._faults.inject(spec, self.tick_count, self.sensors.last, self.state.q_meas)
        self._faulty = True
        return text

    def frozen(self, controller: str) -> bool:
        return self._faulty and controller in self._faults.hung

    def tick(self) -> TickResult:
        p, s = self.params, self.state
        f = self._faults if self._faulty else None
        if f is not None:
            f.begin_tick(self.tick_count)
        for name, c in self.controllers.items():
            if f is not None and name in f.hung:
                continue
            idx = JOINTS[name]
            q_cmd, qd_cmd = c.tick(s.q_meas[idx])
            self._q_cmd[idx] = q_cmd
            self._qd_cmd[idx] = qd_cmd
            self._integrate[idx] = 1.0 if c.mode in ("READY", "RUNNING") else 0.0
        plant.pd_torque(self.plant_params, s, self._q_cmd, self._qd_cmd,
                        p.gravity_compensation, out=self._tau, integral=self._integral,
                        enable=self._integrate, dt=p.tick_s)
        if f is not None:
            f.before_step(s.q_meas)
        self.world.step(self.plant_params, s, self._tau, p.tick_s, p.substeps)
        if f is not None:
            f.after_step(self.tick_count, s.q_meas)
        self._contacts = self.world.contacts(s.q, s.qd)
        reading = None
        if self.sensors.due(self.tick_count):
            reading = self.sensors.read(self._contacts.tips, self._contacts.palm,
                                        self.world.data.tips[:, :3, :3],
                                        self.world.palm_rotation(),
                                        None if f is None else f.sensors)
        result = TickResult(self.tick_count, reading, self._contacts.tips, self._contacts.palm)
        if f is not None:
            f.end_tick(self.tick_count)
            self._faulty = f.busy()
        self.tick_count += 1
        return result
