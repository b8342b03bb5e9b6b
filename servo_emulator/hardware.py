"""The emulated hardware as one tick-driven object: three controllers, the plant, the world.

No I/O and no clock: `process.py` feeds it decoded messages and calls `tick` (every servo
period in real time, or once per tick message in lockstep). Controllers (SPEC.md):
`puma` drives joints 0-5, `hand_a` fingers 1 and 2 (joints 6-11: a Unimation controller has
six joint processors), `hand_b` the opposed finger 3 (joints 12-14). Contact couples them,
which is why the three run in one process by default.

Per tick: each controller turns its set-points into (q_cmd, qdot_cmd) (`Controller.tick`,
compiled); the joint processors' servo laws (`plant.pd_torque`: PD, friction and gravity
feed-forward, an integrator at rest) give the motor torques;
the plant integrates in `substeps` sub-steps with the contact torques J^T F of the world
re-evaluated at each one (a stiff surface needs it); the sensors sample the contact forces.
Without a fault the PD laws, the plant, the world and the sensors are one compiled call
(`tick_kernel`); with one, the same kernels run one call at a time with the faults' hooks
between them: the same numbers, bit for bit, either way.

Faults (hardware_faults.py): `inject` a sensor or controller FaultSpec, `clear`, `frozen` (publish
nothing for a frozen controller), `active_faults`. Without a fault the tick only checks a flag.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numba import njit

from handarm.kinematics import models
from handarm.kinematics.contact import Plane
from handarm.protocol import messages as msg
from handarm.protocol.fault_spec import FaultSpec, FaultSpecError

from . import plant
from .controller import (
    INTEGRAL,
    INTEGRATE,
    Q_CMD,
    QD_CMD,
    Controller,
    ControllerConfig,
    servo_data,
)
from .emulator_params import EmulatorParams
from .hardware_faults import Faults
from .sensors import ForceSensors, Reading, saturate_kernel, sense_kernel
from .world import World, step_kernel, torque_kernel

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
        slices = [msg.CONTROLLER_SLICES[name] for name in JOINTS]
        data = servo_data(slices)
        self.controllers = {name: Controller(controller_config(params, name), d)
                            for name, d in zip(JOINTS, data, strict=True)}
        # each controller with its encoder reads (a view) and its joints
        self._servos = [(name, self.controllers[name], self.state.x[plant.Q_MEAS, s], s)
                        for name, s in zip(JOINTS, slices, strict=True)]
        self.world = World(self.model, plane if params.plane_contact else None,
                           params.object if params.held_object else None)
        self.world.check_plant(self.plant_params)
        self.sensors = ForceSensors(params.sensors, params.tick_s)
        self.tick_count = 0
        # the PD laws' commands: each controller's of its last tick (a hung one's stay)
        self._q_cmd = q0.copy()
        self._qd_cmd = np.zeros(15)
        self._tau = np.zeros(15)
        self._commands = data[0].cmd  # the three controllers' ServoData rows, side by side
        self._faults = Faults(params.tick_s, params.sensors,
                              {name: int(idx[0]) for name, idx in JOINTS.items()})
        self._faulty = False  # any fault active (or a glitched encoder read to restore)
        pp, sp = self.plant_params, params.sensors
        dh, parent, pre = plant.PUMA_CHAIN
        # tick_kernel's arguments but the sample's (all fixed arrays, updated in place)
        self._kernel_args = (
            self._commands, self._q_cmd, self._qd_cmd, pp.table, pp.arm, dh, parent, pre,
            pp.link_mass, pp.link_com, bool(params.gravity_compensation),
            plant.no_spring(pp.n), self.state.x, self._tau, float(params.tick_s),
            int(params.substeps), *self.world.scene, self.sensors.bias, self.sensors.noise,
            float(sp.saturation_N), float(sp.palm_saturation_N))
        self._no_sample = (np.empty((3, 3)), np.empty(3), np.zeros(4, dtype=np.int64))

    @property
    def integrators(self) -> np.ndarray:
        """The joint processors' integrators (N m, 15 joints; a view, read-only)."""
        view = self._commands[INTEGRAL].view()
        view.flags.writeable = False
        return view

    def q_meas(self, controller: str) -> np.ndarray:
        """The controller's encoder positions (a new array: fancy indexing copies)."""
        return self.state.q_meas[JOINTS[controller]]

    def setpoint(self, controller: str, message: dict, rx_ns: int) -> str:
        if self._faulty and controller in self._faults.hung:
            return "rejected_frozen"
        return self.controllers[controller].accept_setpoint(message, rx_ns)

    def command(self, controller: str, name: str, sender: str = "", epoch: int = 0) -> bool:
        """A ControllerCommand from (sender, epoch) (Controller.command); False if refused."""
        if self._faulty and controller in self._faults.hung:
            return False
        return self.controllers[controller].command(name, self.q_meas(controller), sender,
                                                    epoch)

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
        if self._faulty:
            return self._tick_with_faults()
        for _, c, q_meas, _ in self._servos:
            c.tick(q_meas)
        k, sensors = self.tick_count, self.sensors
        if sensors.due(k):
            row = sensors.noise_row()
            sample = np.empty((3, 3)), np.empty(3), np.zeros(4, dtype=np.int64)
        else:
            row, sample = -1, self._no_sample
        if not tick_kernel(*self._kernel_args, row, *sample):
            raise ValueError("tau_cmd must be finite")
        reading = sensors.record(*sample) if row >= 0 else None
        self.tick_count = k + 1
        return TickResult(k, reading, *self.world.forces())

    def _tick_with_faults(self) -> TickResult:
        """`tick` one kernel at a time, the faults' hooks between them."""
        p, s, f = self.params, self.state, self._faults
        f.begin_tick(self.tick_count)
        for name, c, q_meas, joints in self._servos:
            if name in f.hung:
                continue  # hung: its joints keep servoing its last command
            q_cmd, qd_cmd = c.tick(q_meas)
            self._q_cmd[joints] = q_cmd
            self._qd_cmd[joints] = qd_cmd
        cmd = self._commands
        plant.pd_torque(self.plant_params, s, self._q_cmd, self._qd_cmd,
                        p.gravity_compensation, out=self._tau, integral=cmd[INTEGRAL],
                        enable=cmd[INTEGRATE], dt=p.tick_s)
        f.before_step(s.q_meas)
        self.world.step(self.plant_params, s, self._tau, p.tick_s, p.substeps)
        f.after_step(self.tick_count, s.q_meas)
        contacts = self.world.contacts(s.q, s.qd)
        reading = None
        if self.sensors.due(self.tick_count):
            reading = self.sensors.read(contacts.tips, contacts.palm,
                                        self.world.data.tips[:, :3, :3],
                                        self.world.palm_rotation(), f.sensors)
        result = TickResult(self.tick_count, reading, contacts.tips, contacts.palm)
        f.end_tick(self.tick_count)
        self._faulty = f.busy()
        self.tick_count += 1
        return result


@njit(cache=True)
def tick_kernel(commands: np.ndarray, q_cmd: np.ndarray, qd_cmd: np.ndarray,
                table: np.ndarray, arm: np.ndarray, dh6: np.ndarray, parent6: np.ndarray,
                pre6: np.ndarray, mass: np.ndarray, com: np.ndarray, gcomp: bool,
                spring: np.ndarray, x: np.ndarray, tau_cmd: np.ndarray, dt: float,
                substeps: int, dh: np.ndarray, parent: np.ndarray, pre: np.ndarray,
                tip_parent: np.ndarray, tip_tool: np.ndarray, ancestor: np.ndarray,
                palm_ancestor: np.ndarray, palm_offset: np.ndarray, flange: int,
                has_plane: bool, point: np.ndarray, normal: np.ndarray, k_plane: float,
                c_plane: float, k_object: float, thickness: float, axes: np.ndarray,
                frames: np.ndarray, tips: np.ndarray, F_tips: np.ndarray, F_palm: np.ndarray,
                tau: np.ndarray, at: np.ndarray, work: np.ndarray, bias: np.ndarray,
                noise: np.ndarray, saturation: float, palm_saturation: float, noise_row: int,
                sample_tips: np.ndarray, sample_palm: np.ndarray,
                saturated: np.ndarray) -> bool:
    """The tick after the controllers': their commands (commands' Q_CMD, QD_CMD rows) and
    integrators (INTEGRAL, INTEGRATE) to the servo laws, the plant's sub-steps with the
    contacts, the contacts at the tick's end, and a sensor sample with noise row `noise_row`
    (none if < 0). False (the plant untouched) for a non-finite motor torque."""
    q_cmd[:] = commands[Q_CMD]
    qd_cmd[:] = commands[QD_CMD]
    plant.pd_kernel(table, arm, dh6, parent6, pre6, mass, com, x, q_cmd, qd_cmd, gcomp,
                    commands[INTEGRAL], commands[INTEGRATE], dt, tau_cmd)
    if not step_kernel(table, arm, mass, com, spring, x, tau_cmd, dt, substeps, dh, parent,
                       pre, tip_parent, tip_tool, ancestor, palm_ancestor, palm_offset, flange,
                       has_plane, point, normal, k_plane, c_plane, k_object, thickness, axes,
                       frames, tips, F_tips, F_palm, tau, at, work):
        return False
    torque_kernel(x[plant.Q], x[plant.QD], dh, parent, pre, tip_parent, tip_tool, ancestor,
                  palm_ancestor, palm_offset, flange, has_plane, point, normal, k_plane,
                  c_plane, k_object, thickness, axes, frames, tips, F_tips, F_palm, tau, at,
                  work)
    if noise_row >= 0:
        sense_kernel(F_tips, F_palm, tips[:, :3, :3], frames[flange][:3, :3], bias,
                     noise[noise_row], sample_tips, sample_palm)
        saturate_kernel(sample_tips, sample_palm, saturation, palm_saturation, saturated)
    return True
