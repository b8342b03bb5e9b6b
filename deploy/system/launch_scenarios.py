"""The scenarios `handarm launch` runs on the bus: configuration changes and the task.

- `puma-finger-line` (Figs. 11-13 on the real bus): the Puma + finger 1 move the fingertip
  along a straight line, finger first; the held object is left out (finger 1 moves freely).
- `puma-finger-force` (Figs. 9-10's experiment on the Puma + finger): a surface is placed
  `gap_m` in front of the fingertip (+x) and the fingertip pushes on it with `force_N`.
- `hold`: hold the start posture until Ctrl-C (or `--duration` s), a system to steer with
  `handarm ctl`: a safe hold does not end it (`handarm ctl reset` does).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

from handarm import config
from handarm.kinematics import models
from handarm.supervisor.task import Task


@dataclass(frozen=True)
class BusScenario:
    name: str
    figure: str
    overrides: tuple[str, ...]  # --set options every process gets
    task: Task
    duration_s: float | None  # how long the launch runs the task (None: until a signal)
    tare: bool = False  # tare the force sensors before the task
    interactive: bool = False  # steered with `handarm ctl`: a safe hold does not end the run


def _line(cfg: config.Config) -> BusScenario:
    s = cfg.scenarios.puma_finger_line
    task = Task(name="puma-finger-line", kind="line", model="puma-finger",
                behaviour=cfg.solver.behaviour, direction=s.direction, length_m=s.length_m,
                duration_s=s.duration_s, hold_s=s.hold_s)
    return BusScenario("puma-finger-line", "Figs. 11-13", ("emulator.held_object=false",),
                       task, task.length_s)


def _force(cfg: config.Config) -> BusScenario:
    s = cfg.scenarios.puma_finger_force
    model = models.get("puma-finger")
    q0 = model.q0 if not cfg.emulator.start else cfg.emulator.start[:9]
    tip_x = float(model.task(q0)[0])
    overrides = ("emulator.held_object=false",
                 f"world.plane.point=[{tip_x + s.gap_m!r}, 0.0, 0.0]",
                 "world.plane.normal=[-1.0, 0.0, 0.0]")
    task = Task(name="puma-finger-force", kind="force", model="puma-finger",
                behaviour=cfg.solver.behaviour, force_N=s.force_N, normal=(-1.0, 0.0, 0.0))
    return BusScenario("puma-finger-force", "Figs. 9-10", overrides, task, s.duration_s,
                       tare=True)


def _hold(cfg: config.Config) -> BusScenario:
    return BusScenario("hold", "-", (), Task(name="hold", behaviour=cfg.solver.behaviour),
                       None, interactive=True)


SCENARIOS: dict[str, Callable[[config.Config], BusScenario]] = {
    "puma-finger-line": _line, "puma-finger-force": _force, "hold": _hold}


def build(name: str, cfg: config.Config) -> BusScenario:
    try:
        return SCENARIOS[name](cfg)
    except KeyError:
        raise ValueError(f"unknown scenario {name!r}; known: {', '.join(SCENARIOS)}") from None
