"""The environment the hand feels: a rigid plane and an object held in the grasp.

Contact forces are computed on the 15-joint hand-arm model's fingertips and on the palm, in
the base frame, SENSED convention (the force the environment exerts on the robot, as in
kinematics/force.py), and act back on the joints as tau_ext = J^T F.

- The plane (`kinematics.contact.Plane`: the report's surface at x = 1.05 by default) pushes
  on any fingertip or on the palm centre that penetrates it, stiffness k (and damping).
- The held object (a documented simplification, no source gives one): a massless elastic
  slab of thickness w and stiffness k_obj between fingers 1, 2 (on its +n face) and the thumb
  (on its -n face), n the palm's y axis (the direction the hand squeezes in; the slab turns
  with the palm). A fingertip that penetrates a face by delta is pushed out along the face
  normal by k_obj delta (no friction). Being massless, the slab sits where the forces along n
  balance: its mid-plane s solves f(s) = 0 with f monotonic, found by bisection. w is chosen
  so that the start posture squeezes each finger with `grip_N` (the thumb with twice that).

The kernels write into the World's own buffers (`data`: frames; forces, J^T F) and keep the
(q, qdot) they were evaluated at: an evaluation at the same state finds them there (the
contacts at the end of a tick are the next tick's first sub-step's). The plant's gravity in a
sub-step reads the Puma's frames from the same forward kinematics (the hand-arm's first six
joints are the `puma560` chain, checked here), not from a second one.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numba import njit

from handarm.kinematics import models, tree
from handarm.kinematics.contact import Plane
from handarm.kinematics.models import Model
from handarm.kinematics.models.salisbury import PALM_OFFSET

from . import plant
from .emulator_params import HeldObject

# Rows of the contact kernels' scratch (World's `_work`): the fingertips' positions, the
# palm's, the palm's y axis, a point's velocity, the fingertips' positions along that axis.
_TIPS, _PALM, _AXIS, _VELOCITY, _ALONG = 0, 3, 4, 5, 6
_WORK_ROWS = 7


@dataclass
class Contacts:
    """Contact forces of one evaluation, base frame, sensed on the robot."""

    tips: np.ndarray  # (3, 3)
    palm: np.ndarray  # (3,)
    tau: np.ndarray  # (15,) J^T F


class World:
    """Evaluates contact forces and their joint torques for the hand-arm model."""

    def __init__(self, model: Model, plane: Plane | None, held: HeldObject | None) -> None:
        if model.name != "hand-arm":
            raise ValueError("the world needs the 15-joint hand-arm model")
        puma = models.get("puma560")
        if not (np.array_equal(model.arm, np.arange(6)) and np.array_equal(
                model.parent[:6], puma.parent) and np.array_equal(model.dh[:6], puma.dh)
                and np.array_equal(model.pre[:6], puma.pre)):
            raise ValueError("the hand-arm's first six joints must be the puma560 chain (the "
                             "plant's gravity reads their frames)")
        self.model = model
        self.data = model.make_data()
        self.has_plane = plane is not None
        plane = plane or Plane()
        self.plane_point = np.asarray(plane.point, dtype=float)
        self.plane_normal = np.asarray(plane.normal, dtype=float)
        self.plane_k, self.plane_c = plane.stiffness, plane.damping
        self.object_k = held.stiffness if held is not None else 0.0
        self.palm_ancestor = np.zeros((1, model.n), dtype=np.bool_)
        self.palm_ancestor[0, model.arm] = True  # the palm hangs from the Puma's last joint
        self.palm_offset = np.ascontiguousarray(PALM_OFFSET)
        self._flange = int(model.arm[-1])
        self._tips_F, self._palm_F = np.zeros((3, 3)), np.zeros(3)
        self._tau = np.zeros(model.n)
        self._at = np.full((2, model.n), np.nan)  # the (q, qdot) the buffers hold; none yet
        self._work = np.zeros((_WORK_ROWS, 3))
        self._checked: plant.JointPlantParams | None = None  # the plant params checked last
        self.thickness = 0.0
        if held is not None:
            model.kinematics(model.q0, self.data)
            n = (self.data.frames[int(model.arm[-1])] @ PALM_OFFSET)[:3, 1]
            y = self.data.tips[:, :3, 3] @ n
            gap = 0.5 * (y[0] + y[1]) - y[2]
            self.thickness = held.thickness if held.thickness is not None else \
                gap + 3.0 * held.grip_N / held.stiffness
        # the kernels' view of the world, fixed from here on (torque_kernel's and
        # step_kernel's trailing arguments): model arrays, contact parameters, buffers
        m, d = model, self.data
        self.scene = (m.dh, m.parent, m.pre, m.tip_parent, m.tip_tool, m.ancestor,
                       self.palm_ancestor, self.palm_offset, self._flange, self.has_plane,
                       self.plane_point, self.plane_normal, self.plane_k, self.plane_c,
                       self.object_k, self.thickness, d.axes, d.frames, d.tips, self._tips_F,
                       self._palm_F, self._tau, self._at, self._work)

    def palm_rotation(self) -> np.ndarray:
        """The palm frame's rotation (base frame) at the last evaluation."""
        return self.data.frames[int(self.model.arm[-1])][:3, :3]

    def forces(self) -> tuple[np.ndarray, np.ndarray]:
        """The fingertips' (3, 3) and the palm's contact forces of the last evaluation (new
        arrays)."""
        return self._tips_F.copy(), self._palm_F.copy()

    def contacts(self, q: np.ndarray, qdot: np.ndarray) -> Contacts:
        """Forces and J^T F at (q, qdot), in new arrays."""
        self.torque(q, qdot)
        return Contacts(tips=self._tips_F.copy(), palm=self._palm_F.copy(),
                        tau=self._tau.copy())

    def torque(self, q: np.ndarray, qdot: np.ndarray) -> np.ndarray:
        """J^T F at (q, qdot) into a reused buffer (a sub-step hook for plant.step)."""
        torque_kernel(q, qdot, *self.scene)
        return self._tau

    def step(self, params: plant.JointPlantParams, state: plant.PlantState,
             tau_cmd: np.ndarray, dt: float, substeps: int) -> None:
        """plant.step(params, state, tau_cmd, self.torque, dt, substeps, out=state) in one
        compiled call: the contact torques re-evaluated at every sub-step without returning
        to Python (a Python callable per sub-step costs the 1 kHz loop more than the step).
        A non-finite tau_cmd raises ValueError, the state unchanged."""
        self.check_plant(params)
        if not step_kernel(params.table, params.arm, params.link_mass, params.link_com,
                           plant.no_spring(params.n), state.x,
                           np.ascontiguousarray(tau_cmd, dtype=float), float(dt),
                           int(substeps), *self.scene):
            raise ValueError("tau_cmd must be finite")

    def check_plant(self, params: plant.JointPlantParams) -> None:
        """ValueError unless `params` are a plant of this world's model: its joints, and the
        Puma's (for gravity) the model's first six."""
        if params is self._checked:
            return
        if params.names != self.model.joint_names or not np.array_equal(params.arm,
                                                                         self.model.arm):
            raise ValueError("the plant's joints must be the hand-arm model's")
        self._checked = params


@njit(cache=True)
def _plane_force(axes: np.ndarray, ancestor: np.ndarray, k_point: int, p: np.ndarray,
                 qdot: np.ndarray, point: np.ndarray, normal: np.ndarray, k: float, c: float,
                 v: np.ndarray, out: np.ndarray) -> None:
    """The plane's push on point p of task point k_point's branch, added to out (its velocity,
    into v, only for a point inside the plane)."""
    depth = -(normal[0] * (p[0] - point[0]) + normal[1] * (p[1] - point[1])
              + normal[2] * (p[2] - point[2]))
    if not depth > 0.0:
        return
    _point_velocity(axes, ancestor, k_point, p, qdot, v)
    magnitude = k * depth - c * (normal[0] * v[0] + normal[1] * v[1] + normal[2] * v[2])
    if magnitude > 0.0:
        for i in range(3):
            out[i] += magnitude * normal[i]


@njit(cache=True)
def _slab_push(y: np.ndarray, s: float, half: float) -> float:
    """Net push along n on the slab at mid-plane s: fingers 1, 2 push -n, the thumb +n."""
    return (max(0.0, s + half - y[0]) + max(0.0, s + half - y[1])
            - max(0.0, y[2] - (s - half)))


@njit(cache=True)
def _object_forces(tips: np.ndarray, n: np.ndarray, k: float, w: float, out: np.ndarray,
                   y: np.ndarray) -> None:
    """The massless slab's contact forces on the fingertips (added to out; y: work (3,))."""
    for i in range(3):
        y[i] = tips[i, 0] * n[0] + tips[i, 1] * n[1] + tips[i, 2] * n[2]
    half = 0.5 * w
    lo, hi = min(y[0], y[1], y[2]) - w, max(y[0], y[1], y[2]) + w
    if _slab_push(y, lo, half) >= 0.0 or _slab_push(y, hi, half) <= 0.0:
        return  # no squeeze: the fingers and the thumb do not both touch it
    for _ in range(60):  # bisection: f is non-decreasing in s
        mid = 0.5 * (lo + hi)
        if _slab_push(y, mid, half) > 0.0:
            hi = mid
        else:
            lo = mid
    s = 0.5 * (lo + hi)
    for i in range(2):
        depth = s + half - y[i]
        if depth > 0.0:
            for a in range(3):
                out[i, a] += k * depth * n[a]
    depth = y[2] - (s - half)
    if depth > 0.0:
        for a in range(3):
            out[2, a] -= k * depth * n[a]


@njit(cache=True)
def _add_jt_f(axes: np.ndarray, ancestor: np.ndarray, k: int, p: np.ndarray, F: np.ndarray,
              tau: np.ndarray) -> None:
    """tau += J_p^T F for a point p on task point k's branch: (z_j x (p - o_j)) . F (nothing
    for F = 0: each term would add a zero to a sum that started at +0.0 and so is never -0.0,
    leaving every bit as it was)."""
    if F[0] == 0.0 and F[1] == 0.0 and F[2] == 0.0:
        return
    for j in range(axes.shape[0]):
        if ancestor[k, j]:
            zx, zy, zz = axes[j, 0, 2], axes[j, 1, 2], axes[j, 2, 2]
            rx, ry, rz = p[0] - axes[j, 0, 3], p[1] - axes[j, 1, 3], p[2] - axes[j, 2, 3]
            tau[j] += ((zy * rz - zz * ry) * F[0] + (zz * rx - zx * rz) * F[1]
                       + (zx * ry - zy * rx) * F[2])


@njit(cache=True)
def _point_velocity(axes: np.ndarray, ancestor: np.ndarray, k: int, p: np.ndarray,
                    qdot: np.ndarray, v: np.ndarray) -> None:
    """v = J_p qdot for a point p on task point k's branch."""
    v[0] = 0.0
    v[1] = 0.0
    v[2] = 0.0
    for j in range(axes.shape[0]):
        if ancestor[k, j]:
            zx, zy, zz = axes[j, 0, 2], axes[j, 1, 2], axes[j, 2, 2]
            rx, ry, rz = p[0] - axes[j, 0, 3], p[1] - axes[j, 1, 3], p[2] - axes[j, 2, 3]
            v[0] += (zy * rz - zz * ry) * qdot[j]
            v[1] += (zz * rx - zx * rz) * qdot[j]
            v[2] += (zx * ry - zy * rx) * qdot[j]


@njit(cache=True)
def _contacts(axes: np.ndarray, frames: np.ndarray, tips4: np.ndarray, ancestor: np.ndarray,
              palm_ancestor: np.ndarray, palm_offset: np.ndarray, flange: int,
              qdot: np.ndarray, has_plane: bool, point: np.ndarray, normal: np.ndarray,
              k_plane: float, c_plane: float, k_object: float, thickness: float,
              F_tips: np.ndarray, F_palm: np.ndarray, tau: np.ndarray,
              work: np.ndarray) -> None:
    tips, palm, v = work[_TIPS:_TIPS + 3], work[_PALM], work[_VELOCITY]
    for i in range(3):
        for a in range(3):
            tips[i, a] = tips4[i, a, 3]
    F = frames[flange]
    for a in range(3):
        palm[a] = (F[a, 0] * palm_offset[0, 3] + F[a, 1] * palm_offset[1, 3]
                   + F[a, 2] * palm_offset[2, 3] + F[a, 3])
    if has_plane:
        for i in range(3):
            _plane_force(axes, ancestor, i, tips[i], qdot, point, normal, k_plane, c_plane, v,
                         F_tips[i])
        _plane_force(axes, palm_ancestor, 0, palm, qdot, point, normal, k_plane, c_plane, v,
                     F_palm)
    if k_object > 0.0:
        n = work[_AXIS]
        for a in range(3):
            n[a] = F[a, 1]  # the palm's y axis (palm_offset is a pure translation)
        _object_forces(tips, n, k_object, thickness, F_tips, work[_ALONG])
    for i in range(3):
        _add_jt_f(axes, ancestor, i, tips[i], F_tips[i], tau)
    _add_jt_f(axes, palm_ancestor, 0, palm, F_palm, tau)


@njit(cache=True)
def _holds(at: np.ndarray, q: np.ndarray, qdot: np.ndarray) -> bool:
    """at == (q, qdot) bit for bit (the signs of zeros too; a NaN never holds)."""
    for j in range(q.shape[0]):
        for a, b in ((at[0, j], q[j]), (at[1, j], qdot[j])):
            if a != b or (a == 0.0 and math.copysign(1.0, a) != math.copysign(1.0, b)):
                return False
    return True


@njit(cache=True)
def torque_kernel(q: np.ndarray, qdot: np.ndarray, dh: np.ndarray, parent: np.ndarray,
                  pre: np.ndarray, tip_parent: np.ndarray, tip_tool: np.ndarray,
                  ancestor: np.ndarray, palm_ancestor: np.ndarray, palm_offset: np.ndarray,
                  flange: int, has_plane: bool, point: np.ndarray, normal: np.ndarray,
                  k_plane: float, c_plane: float, k_object: float, thickness: float,
                  axes: np.ndarray, frames: np.ndarray, tips: np.ndarray, F_tips: np.ndarray,
                  F_palm: np.ndarray, tau: np.ndarray, at: np.ndarray, work: np.ndarray) -> None:
    """The frames at q, the contact forces, and tau = J^T F, into the buffers (left as they
    are if they hold (q, qdot) already: `at`)."""
    if _holds(at, q, qdot):
        return
    tree.forward(dh, parent, pre, tip_parent, tip_tool, q, axes, frames, tips)
    F_tips[:] = 0.0
    F_palm[:] = 0.0
    tau[:] = 0.0
    _contacts(axes, frames, tips, ancestor, palm_ancestor, palm_offset, flange, qdot,
              has_plane, point, normal, k_plane, c_plane, k_object, thickness, F_tips, F_palm,
              tau, work)
    at[0, :] = q
    at[1, :] = qdot


@njit(cache=True)
def step_kernel(table: np.ndarray, arm: np.ndarray, mass: np.ndarray, com: np.ndarray,
                spring: np.ndarray, x: np.ndarray, tau_cmd: np.ndarray, dt: float, substeps: int,
                dh: np.ndarray, parent: np.ndarray, pre: np.ndarray, tip_parent: np.ndarray,
                tip_tool: np.ndarray, ancestor: np.ndarray, palm_ancestor: np.ndarray,
                palm_offset: np.ndarray, flange: int, has_plane: bool, point: np.ndarray,
                normal: np.ndarray, k_plane: float, c_plane: float, k_object: float,
                thickness: float, axes: np.ndarray, frames: np.ndarray, tips: np.ndarray,
                F_tips: np.ndarray, F_palm: np.ndarray, tau: np.ndarray, at: np.ndarray,
                work: np.ndarray) -> bool:
    """The plant's tick (plant.step) with the world's J^T F as tau_ext at every sub-step and
    the arm's gravity from the world's frames."""
    if not plant.apply_command_kernel(table, x, tau_cmd):
        return False
    g6 = np.empty(6)
    h = dt / substeps
    for _ in range(substeps):
        torque_kernel(x[plant.Q], x[plant.QD], dh, parent, pre, tip_parent, tip_tool,
                      ancestor, palm_ancestor, palm_offset, flange, has_plane, point, normal,
                      k_plane, c_plane, k_object, thickness, axes, frames, tips, F_tips,
                      F_palm, tau, at, work)
        if arm.shape[0] == 6:
            plant.frames_gravity(mass, com, plant.GRAVITY, axes, frames, g6)
        plant.joint_substep(table, arm, spring, x, tau, g6, h)
    plant.measure_kernel(table, x, dt)
    return True
