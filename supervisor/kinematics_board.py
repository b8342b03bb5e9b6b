"""Board 3, kinematics: the report's solver at a fixed rate on the bus.

One loop, driven by the system state (the hardware's clock sets the rate; `rate_hz` takes
one state per k servo ticks: the first at or after each k-th tick): read the newest
SystemState, the newest FilteredForces and any operator command; update with
`Kinematics.step` (pure: solver.step on the set-point's own joint vector q_s, then
q_s += T qdot); write the JointSetpoint (origin_ns of the state, so that latency is measured
from the controllers' sample) and the SolverDiagnostics.

Until the first task arrives (`handarm ctl task`, or the launch's scenario) the board sends
nothing: the controllers stay READY, holding, with no watchdog to trip while the other
processes are still starting. While the system is READY it sends the held position (a READY
controller takes nothing else, then RUNS); the task steps once the system RUNS.

Bumpless: q_s is seeded from the controllers' held position
(SystemState.q_cmd in READY: the measured position at start and after every reset) whenever
the system leaves STARTING or SAFE_HOLD; no set-point is sent outside READY and RUNNING.
The task's clock runs only while the system runs: after a reset a task under way resumes
where it stopped; a new task starts from the current set-point, a new behaviour acts from
the next cycle. Every operator command the board handles (task, behaviour) is answered on
ops/reply/kinematics.

A cycle is late when it starts more than one period after the state of its due tick was
sampled (a cycle that served a later state, or none, was late by those ticks too).

Age of the inputs: the state drives the loop (the newest only); the newest filtered forces
may be at most `forces_max_age` cycles older than the state ("no new sample for more than 5
cycles") while the system runs, else the board reports "forces stale" on
sys/fault/kinematics (force_acq or the sensors stopped, or fell that far behind) and
servo_comm holds the system. A task starts (the READY hold set-point that makes the
controllers run) only on forces that young: a force_acq still starting is waited for, not a
fault.
"""

from __future__ import annotations

import logging
import math
import time
from dataclasses import dataclass, replace
from typing import Any

import numpy as np
import zenoh

from handarm.config import Config
from handarm.kinematics import gains, models, solver
from handarm.kinematics.models import Model, TaskKind
from handarm.kinematics.solver import Diagnostics, Reference
from handarm.kinematics.solver_params import SolverParams
from handarm.protocol import keys, session
from handarm.protocol import messages as msg
from handarm.protocol.codec import DecodeStats, Encoder
from handarm.runtime.signals import StopFlag

from . import board
from .rate import RateGate, decimation
from .task import MODEL_JOINTS, Task, TaskError, parse
from .task_law import TaskLaw

ROLE = "kinematics"


@dataclass
class StepResult:
    q: np.ndarray  # 15-joint set-point
    qdot: np.ndarray
    diag: Diagnostics
    x_d: np.ndarray


class Kinematics:
    """The board's pure core: task, solver state and set-point integration (no I/O)."""

    def __init__(self, params: SolverParams, task: Task | None, resume_s: float = 0.5
                 ) -> None:
        self.base_params = params
        self.params = params
        self.resume_s = resume_s
        self._offset: np.ndarray | None = None  # f(q_held) - x_d at a resume, fading out
        self._offset_t0 = 0.0
        self.q = np.zeros(msg.SYSTEM_JOINTS)
        self.qdot = np.zeros(msg.SYSTEM_JOINTS)
        self.seeded = False
        self.task_t = 0.0
        self._segment = 0
        self.task: Task | None = None
        self.law: TaskLaw | None = None
        if task is not None:
            self.set_task(task)

    def set_task(self, task: Task) -> None:
        """Take a task (it starts from the current set-point at the next step); TaskError
        if it does not fit its model (then nothing changes)."""
        model = models.get(task.model)
        TaskLaw(task, model, np.zeros(model.m), 0)  # refuses what the model cannot do
        self.task = task
        self.model: Model = model
        self.joints = MODEL_JOINTS[task.model]
        self.params = replace(self.base_params, behaviour=task.behaviour or
                              self.base_params.behaviour)
        self.ws = solver.make_workspace(self.model)
        self.meas_data = self.model.make_data()
        self.state = solver.initial_state(self.model)
        self.law: TaskLaw | None = None  # started at the next step, from the set-point
        self._offset = None
        self.task_t = 0.0

    def set_behaviour(self, name: str) -> None:
        gains.policy(name)  # ValueError for an unknown one
        self.params = replace(self.params, behaviour=name)
        self._segment += 1  # releases the alpha latch (gains.py)
        if self.law is not None:
            self.law.segment = self._segment

    def seed(self, q_held: np.ndarray) -> None:
        """Bumpless (re)start from the controllers' held position: the set-point starts
        there, with zero velocity. A task not yet started starts from there. A task under
        way resumes where its clock stopped, with its solver state and alpha latch; the
        held position lags x_d(t) (servo lag, braking), so x_d starts at f(q_held) and the
        offset fades out with the time constant `resume_s`: no jump, no lurch at full
        speed, and the task still ends where it was going."""
        self.q[:] = q_held
        self.qdot[:] = 0.0
        self.seeded = True
        if self.law is not None:
            x_held = self.model.kinematics(q_held[self.joints], self.ws.data)[0]
            self._offset = x_held - self.law.at(self.task_t).x
            self._offset_t0 = self.task_t

    def reference(self, t: float) -> Reference:
        """The task's reference at time t, with a resume offset fading out."""
        assert self.law is not None
        ref = self.law.at(t)
        if self._offset is None:
            return ref
        w = math.exp(-(t - self._offset_t0) / self.resume_s)
        if w < 1e-9:
            self._offset = None
            return ref
        xdot = -(w / self.resume_s) * self._offset
        return replace(ref, x=ref.x + w * self._offset,
                       xdot=xdot if ref.xdot is None else ref.xdot + xdot)

    def step(self, force: np.ndarray) -> StepResult:
        """One cycle: solve at q_s, integrate; `force` = the model's sensed task force."""
        assert self.task is not None, "no task yet"
        j, model = self.joints, self.model
        q_s = self.q[j]
        if self.law is None:
            self._segment += 1
            x0 = model.kinematics(q_s, self.ws.data)[0]
            self.law = TaskLaw(self.task, model, x0, self._segment)
        dt = self.params.dt
        x_d = self.reference(self.task_t).x  # what f(q_s) should be now (the sims' x_d)
        qdot, self.state, diag = solver.step(model, self.state, q_s,
                                             self.reference(self.task_t + dt), force,
                                             self.params, self.ws)
        self.q[j] = solver.integrate(q_s, qdot, dt)
        self.qdot[j] = qdot
        self.task_t += dt
        return StepResult(q=self.q, qdot=self.qdot, diag=diag, x_d=x_d)

    def measured(self, q_meas: np.ndarray) -> np.ndarray:
        """f(q_measured) of the task's model (a copy)."""
        return self.model.kinematics(q_meas[self.joints], self.meas_data)[0].copy()

    def task_force(self, tips: np.ndarray) -> np.ndarray:
        """The sensed force in the model's task coordinates (point tasks: fingertip 1)."""
        F = np.zeros(self.model.m)
        if self.model.kind is TaskKind.POINT:
            F[list(self.model.layout.position)] = tips[:3]
        return F


def warm_up(params: SolverParams) -> int:
    """Run every path of the solver once per model before going live: numba compiles (or
    loads from its cache) each kernel at its first call, and a first call in the loop (e.g.
    at the latch handover of Figs. 11-13's line, or at a stuck or damped step, which the
    tasks below may not reach: `solver.warm_up`) would stall it past the watchdog.
    Returns the steps run."""
    steps = 0
    for name in MODEL_JOINTS:
        model = models.get(name)
        solver.warm_up(model, params)
        q0 = np.zeros(msg.SYSTEM_JOINTS)
        q0[MODEL_JOINTS[name]] = model.q0
        tasks = [Task(name="warm-up", kind="line", model=name, length_m=0.15, duration_s=5.0,
                      direction=(0.0, 1.0, 0.0) if model.kind is TaskKind.POINT else
                      (0.0, 0.0, 1.0))]
        if model.kind is TaskKind.POINT:
            tasks.append(Task(name="warm-up", kind="force", model=name, force_N=1.0))
        for task in tasks:
            for behaviour in gains.BEHAVIOURS:  # each may reach projectors the others do not
                core = Kinematics(replace(params, behaviour=behaviour), task)
                core.seed(q0)
                for _ in range(round((1.6 if task.kind == "line" else 0.3) / params.dt)):
                    core.step(core.task_force(np.full(9, 0.5)))
                    steps += 1
    return steps


class KinematicsBoard:
    role = ROLE

    def __init__(self, cfg: Config, bus: session.Bus, log: logging.Logger) -> None:
        self.inputs = board.Inputs()
        self.log = log
        rate = cfg.supervisor.kinematics.rate_hz
        self.every = decimation(rate, cfg.emulator.tick_s)
        self.period_ns = round(1e9 / rate)
        params = replace(cfg.solver, dt=1.0 / rate)
        started = time.monotonic()
        log.info("warmed up: %d solver steps in %.1f s", warm_up(params),
                 time.monotonic() - started)
        self.core = Kinematics(params, None, cfg.supervisor.kinematics.resume_s)
        self.stats = {name: DecodeStats() for name in ("state", "forces", "ops")}
        self.tips = np.zeros(9)
        self.forces_tick: int | None = None  # the newest filtered forces' tick
        self.forces_max_ticks = cfg.supervisor.kinematics.forces_max_age * self.every
        self.stale_reported = False
        self.waiting_forces = False  # READY with a task, until the forces flow
        self.tick_ns = round(cfg.emulator.tick_s * 1e9)
        self.gate = RateGate(self.every)  # the servo ticks the cycles are due at
        self.last_state_tick = 0
        self.late = self.n_cycles = 0
        self.mode = "STARTING"
        self.sub_state = self.inputs.subscribe(bus, keys.SYS_STATE)
        self.sub_forces = self.inputs.subscribe(bus, keys.SYS_FORCES)
        self.ops = board.OperatorCommands(bus, ROLE, self.inputs, ("task", "behaviour"),
                                          self.stats["ops"])
        self.pub_setpoint = bus.publisher(keys.SYS_SETPOINT)
        self.pub_diag = bus.publisher(keys.SYS_DIAG)
        self.pub_fault = bus.publisher(keys.SYS_FAULT, role=ROLE)
        self.enc_fault = Encoder(msg.FAULT_REPORT, ROLE)
        self.enc_setpoint = Encoder(msg.JOINT_SETPOINT, ROLE)
        self.enc_diag = Encoder(msg.SOLVER_DIAGNOSTICS, ROLE)
        self._zero = np.zeros(msg.SYSTEM_JOINTS)

    def cycles(self) -> list[board.Cycle]:
        return [self.cycle]

    def shutdown(self) -> None:
        """Nothing to say: the set-points stop, servo_comm sees the token go."""

    # ---------------------------------------------------------------- read

    def cycle(self) -> None:
        sample = self.sub_state.recv()
        started = time.monotonic_ns()
        m = self.stats["state"].decode(msg.SYSTEM_STATE, sample.payload.to_bytes())
        self._drain_ops()
        if m is None:
            return
        if m["tick"] + self.every < self.last_state_tick:  # the hardware restarted
            self.log.warning("state tick %d after %d: the hardware restarted", m["tick"],
                             self.last_state_tick)
            self.gate, self.forces_tick = RateGate(self.every), None
        self.last_state_tick = m["tick"]
        due = self.gate.next_tick
        if not self.gate.due(m["tick"]):
            return
        self._count_late(m, started, due)
        self._drain_forces()  # once per cycle: the ring holds the newest
        previous, self.mode = self.mode, m["mode"]
        self._check_forces_age(m["tick"])
        if self.mode not in ("READY", "RUNNING") or self.core.task is None:
            self.core.seeded = False
            return
        if not self.core.seeded or previous not in ("READY", "RUNNING"):
            self.core.seed(m["q_cmd"])
            self.log.info("seeded at tick %d (system %s)", m["tick"], self.mode)
        if self.mode == "READY":
            if not self._forces_fresh(m["tick"]):
                # the task starts on flowing forces: a force_acq whose first cycles came late
                # (a start-up, a restart) would otherwise be a 'forces stale' fault at once
                if not self.waiting_forces:
                    self.waiting_forces = True
                    self.log.info("tick %d: the task waits for fresh forces (newest: %s)",
                                  m["tick"], self.forces_tick)
                return
            self.waiting_forces = False
            # A READY controller takes only a set-point at its held position (bumpless) and
            # then RUNS: send that until every controller runs, then the task goes on.
            self.pub_setpoint.put(self.enc_setpoint.encode(
                {"tick": m["tick"], "q": self.core.q, "qdot": self._zero},
                origin_ns=m["origin_ns"]))
            return
        self._write(m, self.core.step(self.core.task_force(self.tips)))

    def _count_late(self, m: dict[str, Any], started: int, due: int) -> None:
        """Late: started more than one period after the due tick's state was sampled (its
        time estimated from the state taken: origin - the ticks it came after the due one)."""
        self.n_cycles += 1
        due = due if self.n_cycles > 1 else m["tick"]
        if (m["tick"] - due) * self.tick_ns + started - m["origin_ns"] > self.period_ns:
            self.late += 1

    def _drain_forces(self) -> None:
        sample = self.sub_forces.try_recv()  # a ring of depth 1: the newest
        if sample is not None:
            f = self.stats["forces"].decode(msg.FILTERED_FORCES, sample.payload.to_bytes())
            if f is not None:
                self.tips = f["tips"]
                self.forces_tick = f["tick"]

    def _forces_fresh(self, tick: int) -> bool:
        return self.forces_tick is not None and tick - self.forces_tick <= self.forces_max_ticks

    def _check_forces_age(self, tick: int) -> None:
        """Once per cycle: report stale forces once per episode, while the system runs (the
        loop uses them only then; holding, READY, a start-up's stalls do not matter)."""
        if self.forces_tick is None or self.mode != "RUNNING":
            self.stale_reported = False
            return
        if self._forces_fresh(tick):
            self.stale_reported = False
        elif not self.stale_reported:
            self.stale_reported = True
            fault = f"forces stale: the newest are of tick {self.forces_tick}, " \
                    f"{tick - self.forces_tick} ticks old (at most {self.forces_max_ticks})"
            self.pub_fault.put(self.enc_fault.encode({"tick": tick, "fault": fault}))
            self.log.error("%s", fault)

    def _drain_ops(self) -> None:
        for m in self.ops.take():
            try:
                if m["command"] == "task":
                    task = parse(m["argument"])
                    self.core.set_task(task)
                    detail = f"task {task.name} ({task.kind}, {task.model})"
                else:
                    self.core.set_behaviour(m["argument"])
                    detail = f"behaviour {m['argument']}"
            except (TaskError, ValueError) as e:
                self.log.error("operator %s refused: %s", m["command"], e)
                self.ops.replies.send(m, False, str(e))
                continue
            self.log.info("%s", detail)
            self.ops.replies.send(m, True, detail)

    # ---------------------------------------------------------------- write

    def _write(self, m: dict[str, Any], r: StepResult) -> None:
        core, d = self.core, r.diag
        assert core.task is not None
        self.pub_setpoint.put(self.enc_setpoint.encode(
            {"tick": m["tick"], "q": r.q, "qdot": r.qdot}, origin_ns=m["origin_ns"]))
        self.pub_diag.put(self.enc_diag.encode({
            "tick": m["tick"], "task": core.task.name, "behaviour": core.params.behaviour,
            "task_t": core.task_t, "done": core.law is not None and core.law.done(core.task_t),
            "x_d": r.x_d, "x": d.x, "x_meas": core.measured(m["q"]), "e": d.e,
            "e_norm": d.e_norm, "alpha": d.alpha, "lam": d.lam, "latched": d.latched,
            "stuck": d.stuck, "damped": d.damped, "velocity_scale": d.velocity_scale,
            "late": self.late, "cycles": self.n_cycles}, origin_ns=m["origin_ns"]))


def run(cfg: Config, zconfig: zenoh.Config, stop: StopFlag, log: logging.Logger) -> int:
    return board.serve(ROLE, zconfig, lambda bus: KinematicsBoard(cfg, bus, log),
                       cfg, stop, log)
