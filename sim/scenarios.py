"""The report's simulations as scenario definitions: which model, task, behaviours and world.

Each scenario turns the configuration into run specs (one per scheme or case), run by
`runner.run`; metric and plot choices follow from the scenario kind.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, replace

import numpy as np

from handarm.config import Config
from handarm.kinematics import models
from handarm.kinematics.solver import Reference
from handarm.kinematics.trajectory import Segment, line

from .runner import RunSpec


@dataclass(frozen=True)
class Scenario:
    name: str
    figure: str  # the report's figures it reproduces
    kind: str  # line | force | object
    build: Callable[[Config], list[RunSpec]]


def _line_runs(cfg: Config, model_name: str, length: float, duration: float, hold: float,
               direction: tuple[float, ...]) -> list[RunSpec]:
    model = models.get(model_name)
    x0 = model.task(model.q0)
    seg = line(x0, np.asarray(direction), length, duration)

    def reference(t: float, seg: Segment = seg) -> Reference:
        x, xdot = seg.at(t)
        return Reference(x=x, xdot=xdot)

    return [RunSpec(name=name, model=model, params=replace(cfg.solver, behaviour=behaviour),
                    q0=model.q0, reference=reference, duration=duration + hold)
            for name, behaviour in (("basic", "basic"), ("modified", "finger-first"))]


def planar_line(cfg: Config) -> list[RunSpec]:
    s = cfg.scenarios.planar_line
    return _line_runs(cfg, "planar4", s.length_m, s.duration_s, s.hold_s, s.direction)


def puma_finger_line(cfg: Config) -> list[RunSpec]:
    s = cfg.scenarios.puma_finger_line
    return _line_runs(cfg, "puma-finger", s.length_m, s.duration_s, s.hold_s, s.direction)


def planar_force(cfg: Config) -> list[RunSpec]:
    s = cfg.scenarios.planar_force
    model = models.get("planar4")
    x0 = model.task(model.q0)
    plane = cfg.world.plane
    normal = np.asarray(plane.normal)[: model.m]
    force = s.force_N * normal  # sensed on the robot: along -x for the report's surface
    axes = np.abs(normal) > 0.0
    if model.m != 2 or not np.any(axes):
        raise ValueError("planar-force needs a plane whose normal lies in the x-y plane")

    def reference(t: float) -> Reference:
        return Reference(x=x0, force=force, force_axes=axes)

    return [RunSpec(name=name, model=model, params=replace(cfg.solver, behaviour=behaviour),
                    q0=model.q0, reference=reference, duration=s.duration_s, plane=plane)
            for name, behaviour in (("basic", "basic"), ("modified", "finger-first"))]


def hand_object(cfg: Config) -> list[RunSpec]:
    s = cfg.scenarios.hand_object
    model = models.get("hand-arm")
    x0 = model.task(model.q0)
    cases = (
        ("case1", "finger-only", np.r_[s.hand_displacement_m, 0, 0, 0, 0, 0, 0],
         "object moved with the hand only (P_H)"),
        ("case2", "arm-only", np.r_[s.arm_displacement_m, 0, 0, 0, 0, 0, 0],
         "object moved with the arm only (P_P)"),
        ("case3", "arm-only", np.r_[0, 0, 0, 0, 0, 0, s.distance_change_m],
         "grasp triangle change requested under P_P"),
        ("case3-hand", "finger-only", np.r_[0, 0, 0, 0, 0, 0, s.distance_change_m],
         "grasp triangle change requested under P_H"),
    )
    runs = []
    for name, behaviour, delta, notes in cases:
        seg = Segment(start=x0, goal=x0 + delta, duration=s.duration_s)

        def reference(t: float, seg: Segment = seg) -> Reference:
            x, xdot = seg.at(t)
            return Reference(x=x, xdot=xdot)

        runs.append(RunSpec(name=name, model=model,
                            params=replace(cfg.solver, behaviour=behaviour), q0=model.q0,
                            reference=reference, duration=s.duration_s + s.hold_s, notes=notes))
    return runs


SCENARIOS: dict[str, Scenario] = {
    s.name: s for s in (
        Scenario("planar-line", "Figs. 6-8", "line", planar_line),
        Scenario("planar-force", "Figs. 9-10", "force", planar_force),
        Scenario("puma-finger-line", "Figs. 11-13", "line", puma_finger_line),
        Scenario("hand-object", "sec. 4.6", "object", hand_object),
    )
}
