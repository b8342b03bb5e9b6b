"""The emulated hardware as one tick-driven object: three controllers, the plant, the world.

No I/O and no clock: `process.py` feeds it decoded messages and calls `tick` (every servo
period in real time, or once per tick message in lockstep). Controllers (SPEC.md):
`puma` drives joints 0-5, `hand_a` fingers 1 and 2 (joints 6-11: a Unimation controller has
six joint processors), `hand_b` the opposed finger 3 (joints 12-14). Contact couples them,
which is why the three run in one process by default.

Per tick: each controller turns its set-points into (q_cmd, qdot_cmd); the joint processors'
saturated PD laws (`plant.pd_torque`) give the motor torques; the plant integrates in
`substeps` sub-steps with the contact torques J^T F of the world re-evaluated at each one
(a stiff surface needs it); the sensors sample the contact forces.

Faults (hardware_faults.py): `inject` a sensor or controller FaultSpec, `clear`, `frozen` (publish
nothing for a frozen controller), `active_faults`. Without a fault the tick only checks a flag
and a few `is None` (tens of ns).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from handarm.kinematics import models
from handarm.kinematics.contact import Plane
from handarm.protocol import messages as msg
from handarm.protocol.fault_spec import FaultSpec, FaultSpecError

from . import plant
from .controller import Controller, ControllerConfig, servo_data
from .emulator_params import EmulatorParams
from .hardware_faults import Faults
from .sensors import ForceSensors, Reading
from .world import World

# Each controller's joints as indices into the 15-joint arrays (protocol/messages.py's map).
JOINTS = {c: np.arange(s.start, s.stop) for c, s in msg.CONTROLLER_SLICES.items()}


def controller_config(params: EmulatorParams, name: str) -> ControllerConfig:
    """The controller `name`'s limits (from the hand-arm model and the plant) and timing."""
    idx = JOINTS[name]
    model, resolution = models.get("hand-arm"), plant.hand_arm_params().resolution
    decel = params.arm_decel_rad_s2 if name == "puma" else params.hand_decel_rad_s2
    return ControllerConfig(name=name, qlim=model.qlim[:, idx],
                            qdot_max=model.qdot_max[idx], resolution=resolution[idx],
                            decel_limit=np.full(len(idx), decel), tick_s=params.tick_s,
                            setpoint_period_s=params.setpoint_period_s,
                            watchdog_s=params.watchdog_s, max_age_s=params.setpoint_max_age_s)


@dataclass
class TickResult:
    tick: int
    reading: Reading | None  # a new sensor sample, or None between samples
    tips: np.ndarray  # true contact forces (3, 3), base frame
    palm: np.ndarray


class Hardware:
    def __init__(self, params: EmulatorParams, plane: Plane | None) -> None:
        self.params = params
        self.model = models.get("hand-arm")
        self.plant_params = plant.hand_arm_params()
        q0 = np.asarray(params.start, dtype=float) if params.start else self.model.q0
        self.state = plant.make_state(self.plant_params, q0)
        data = servo_data([msg.CONTROLLER_SLICES[name] for name in JOINTS])
        self.controllers = {name: Controller(controller_config(params, name), d)
                            for name, d in zip(JOINTS, data, strict=True)}
        self.world = World(self.model, plane if params.plane_contact else None,
                           params.object if params.held_object else None)
        self.sensors = ForceSensors(params.sensors, params.tick_s)
        self.tick_count = 0
        self._q_cmd = q0.copy()
        self._qd_cmd = np.zeros(15)
        self._tau = np.zeros(15)
        self._contacts = self.world.contacts(self.state.q, self.state.qd)
        self._faults = Faults(params.tick_s, params.sensors,
                              {name: int(idx[0]) for name, idx in JOINTS.items()})
        self._faulty = False  # any fault active (or a glitched encoder read to restore)

    def q_meas(self, controller: str) -> np.ndarray:
        """The controller's encoder positions (a new array: fancy indexing copies)."""
        return self.state.q_meas[JOINTS[controller]]

    def setpoint(self, controller: str, message: dict, rx_ns: int) -> str:
        if self._faulty and controller in self._faults.hung:
            return "rejected_frozen"
        return self.controllers[controller].accept_setpoint(message, rx_ns)

    def command(self, controller: str, name: str) -> bool:
        if self._faulty and controller in self._faults.hung:
            return False
        return self.controllers[controller].command(name, self.q_meas(controller))

    # ---------------------------------------------------------------- faults

    def inject(self, spec: FaultSpec) -> str:
        """Start a sensor or controller fault (or clear them all); a one-line description.
        FaultSpecError for message faults, a stream's clear, or anything unsupported."""
        if spec.kind == "clear":
            if spec.stream:
                raise FaultSpecError(f"fault stream: {spec.stream} has no faults in the "
                                     "emulated hardware (message faults are the publisher's)")
            self.clear()
            return spec.describe()
        text = self._faults.inject(spec, self.tick_count, self.sensors.last, self.state.q_meas)
        self._faulty = True
        return text

    def clear(self) -> None:
        """End every fault now."""
        self._faults.clear(self.state.q_meas)
        self._faulty = False

    def frozen(self, controller: str) -> bool:
        """The controller's processor hangs (a freeze fault): publish nothing for it."""
        return self._faulty and controller in self._faults.hung

    def active_faults(self) -> list[str]:
        return self._faults.descriptions() if self._faulty else []

    # ---------------------------------------------------------------- the tick

    def tick(self) -> TickResult:
        p, s = self.params, self.state
        f = self._faults if self._faulty else None
        if f is not None:
            f.begin_tick(self.tick_count)
        for name, c in self.controllers.items():
            if f is not None and name in f.hung:
                continue  # hung: its joints keep servoing its last command
            idx = JOINTS[name]
            q_cmd, qd_cmd = c.tick(s.q_meas[idx])
            self._q_cmd[idx] = q_cmd
            self._qd_cmd[idx] = qd_cmd
        plant.pd_torque(self.plant_params, s, self._q_cmd, self._qd_cmd,
                        p.gravity_compensation, out=self._tau)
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
