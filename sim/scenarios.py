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
from handarm.kinematics.models import Model
from handarm.kinematics.rotations import matrix_from_rotvec, rotvec_from_matrix
from handarm.kinematics.solver import Reference
from handarm.kinematics.solver_params import LAMBDA_MATRICES, PARTITIONS
from handarm.kinematics.trajectory import Segment, line, quintic

from .runner import RunSpec


@dataclass(frozen=True)
class Scenario:
    name: str
    figure: str  # the report's figures it reproduces
    kind: str  # line | force | object | capability | partition | convergence
    build: Callable[[Config], list[RunSpec]]


REPORT_SCHEMES = (("basic", "basic"), ("modified", "finger-first"))


def _follow(seg: Segment) -> Callable[[float], Reference]:
    def reference(t: float) -> Reference:
        x, xdot = seg.at(t)
        return Reference(x=x, xdot=xdot)

    return reference


def _line_runs(cfg: Config, model_name: str, length: float, duration: float, hold: float,
               direction: tuple[float, ...],
               schemes: tuple[tuple[str, str], ...] = REPORT_SCHEMES) -> list[RunSpec]:
    """One run per (name, behaviour) along the same line."""
    model = models.get(model_name)
    x0 = model.task(model.q0)
    reference = _follow(line(x0, np.asarray(direction), length, duration))
    return [RunSpec(name=name, model=model, params=replace(cfg.solver, behaviour=behaviour),
                    q0=model.q0, reference=reference, duration=duration + hold)
            for name, behaviour in schemes]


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
    return [RunSpec(name=name, model=model, params=replace(cfg.solver, behaviour=behaviour),
                    q0=model.q0, reference=_follow(Segment(x0, x0 + delta, s.duration_s)),
                    duration=s.duration_s + s.hold_s, notes=notes)
            for name, behaviour, delta, notes in cases]


def dynamic_alpha(cfg: Config) -> list[RunSpec]:
    """Sec. 7's dynamic alpha rule against eq. 20-22 on the same fast Puma-finger line."""
    s = cfg.scenarios.dynamic_alpha
    return _line_runs(cfg, "puma-finger", s.length_m, s.duration_s, s.hold_s, s.direction,
                      (("report", "finger-first"), ("dynamic", "finger-first-dynamic")))


def _turned(model: Model, x: np.ndarray, rotation: np.ndarray) -> np.ndarray:
    """x with its orientation rows turned by the world rotation vector `rotation`."""
    rows = list(model.layout.orientation)
    R = matrix_from_rotvec(rotation) @ matrix_from_rotvec(x[rows])
    out = x.copy()
    w = np.empty(3)
    rotvec_from_matrix(np.ascontiguousarray(R), w)
    out[rows] = w
    return out


def pose_motion(model: Model, x0: np.ndarray, delta: np.ndarray, rotation: np.ndarray,
          duration: float) -> Callable[[float], Reference]:
    """x0 moved by `delta` on the rows other than orientation and turned by the world rotation
    vector `rotation` about a fixed axis, both along the quintic time law: x(t) = x0 +
    s(t) delta, R(t) = Rot(s(t) rotation) R0 (the orientation rows' rotation vectors are
    not interpolated: near |w| = pi, as the grasped object's at q0, they wrap)."""
    ori = list(model.layout.orientation)
    delta = np.array(delta, dtype=float)
    delta[ori] = 0.0

    def reference(t: float) -> Reference:
        s, ds = quintic(t, duration)
        x = _turned(model, x0 + s * delta, s * rotation)
        xdot = ds * delta
        xdot[ori] = ds * rotation  # the geometric rows' angular velocity
        return Reference(x=x, xdot=xdot)

    return reference


def wrist_in_hand(cfg: Config) -> list[RunSpec]:
    """Sec. 7's wrist in the hand: the object moved by growing translations and rotations,
    finger-first, under each partition; a run per (partition, motion), named
    PARTITION.MOTION."""
    s = cfg.scenarios.wrist_in_hand
    model = models.get("hand-arm")
    x0 = model.task(model.q0)
    direction = np.asarray(s.direction) / np.linalg.norm(s.direction)
    axis = np.asarray(s.axis) / np.linalg.norm(s.axis)
    zero = np.zeros(model.m)
    moves = [(f"t{1e3 * d:g}mm", np.r_[d * direction, np.zeros(model.m - 3)], np.zeros(3))
             for d in s.translations_m]
    moves += [(f"r{a:g}deg", zero, np.radians(a) * axis) for a in s.rotations_deg]
    return [RunSpec(name=f"{partition}.{motion}", model=model,
                    params=replace(cfg.solver, behaviour="finger-first", partition=partition),
                    q0=model.q0, reference=pose_motion(model, x0, delta, rotation, s.duration_s),
                    duration=s.duration_s + s.hold_s, notes=motion)
            for partition in PARTITIONS for motion, delta, rotation in moves]


def lambda_matrix(cfg: Config) -> list[RunSpec]:
    """Sec. 7's lambda as a matrix against the scalar gain: Puma pose steps (position,
    orientation, both), a pose line, and hand_object's case2 (the object moved by the arm);
    a run per (case, lambda_matrix), named CASE.LAMBDA_MATRIX."""
    s, h = cfg.scenarios.lambda_matrix, cfg.scenarios.hand_object
    puma, hand_arm = models.get("puma560"), models.get("hand-arm")
    x0, y0 = puma.task(puma.q0), hand_arm.task(hand_arm.q0)
    position, rotation = np.asarray(s.position_step_m), np.asarray(s.orientation_step_rad)
    zero = np.zeros(3)

    def step(dp: np.ndarray, dw: np.ndarray) -> Callable[[float], Reference]:
        goal = _turned(puma, x0 + np.r_[dp, zero], dw)
        return lambda t: Reference(x=goal)

    cases = [
        ("position-step", puma, "basic", step(position, zero), s.step_duration_s),
        ("orientation-step", puma, "basic", step(zero, rotation), s.step_duration_s),
        ("pose-step", puma, "basic", step(position, rotation), s.step_duration_s),
        ("pose-line", puma, "basic",
         pose_motion(puma, x0, np.r_[s.line_position_m, zero], np.asarray(s.line_rotation_rad),
               s.line_duration_s), s.line_duration_s + s.hold_s),
        ("hand-object", hand_arm, "arm-only",
         pose_motion(hand_arm, y0, np.r_[h.arm_displacement_m, np.zeros(6)], zero, h.duration_s),
         h.duration_s + h.hold_s),
    ]
    return [RunSpec(name=f"{case}.{matrix}", model=model,
                    params=replace(cfg.solver, behaviour=behaviour, lambda_matrix=matrix),
                    q0=model.q0, reference=reference, duration=duration, notes=case)
            for case, model, behaviour, reference, duration in cases
            for matrix in LAMBDA_MATRICES]


SCENARIOS: dict[str, Scenario] = {
    s.name: s for s in (
        Scenario("planar-line", "Figs. 6-8", "line", planar_line),
        Scenario("planar-force", "Figs. 9-10", "force", planar_force),
        Scenario("puma-finger-line", "Figs. 11-13", "line", puma_finger_line),
        Scenario("hand-object", "sec. 4.6", "object", hand_object),
        Scenario("dynamic-alpha", "sec. 7, dynamic alpha rules", "capability", dynamic_alpha),
        Scenario("wrist-in-hand", "sec. 7, the wrist in the hand", "partition", wrist_in_hand),
        Scenario("lambda-matrix", "sec. 7, lambda as a matrix", "convergence", lambda_matrix),
    )
}
