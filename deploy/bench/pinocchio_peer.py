"""The optional Pinocchio-backed peer of the benchmark (the `pin` extra).

`pinocchio_model(name)` returns the named model with the same data (joints, limits, task) but
whose `kinematics(q, data)` is computed by Pinocchio, so `solver.step` runs on it unchanged and
`handarm bench solver` can time the same step on both. Pinocchio is imported lazily: without
it `pinocchio_model` returns None and `describe` says how to install it.

The Pinocchio model is built from our DH tree (`to_pinocchio`). Standard DH: joint j turns
about z of its axis frame A_j = F_parent @ pre[j] (F = the frame after a joint's DH transform)
and F_j = A_j Rz(q_j + offset_j) Tz(d_j) Tx(a_j) Rx(alpha_j). Each DH joint becomes one
revolute-Z Pinocchio joint whose placement in its parent joint's frame is

    L_parent @ pre[j] @ Rz(offset_j),    L = Tz(d) Tx(a) Rx(alpha) of the parent (I at the base)

(Rz(offset) commutes with the joint's own Rz(q), so the offset folds into the placement and
the Pinocchio configuration is our q as it is). Task point k is an operational frame on joint
tip_parent[k] with placement L_tip_parent @ tip_tool[k].

The task is then assembled as a user would: POINT takes rows of the tip frame's position and
LOCAL_WORLD_ALIGNED linear Jacobian; POSE adds pinocchio.log3 of its rotation and the angular
rows; GRASP feeds the three fingertip positions to handarm's own grasp map and J = G @ J_tips.
"""

from __future__ import annotations

import dataclasses
import math
from functools import cache
from types import ModuleType
from typing import Any

import numpy as np

from handarm.kinematics import models
from handarm.kinematics.grasp import grasp_map
from handarm.kinematics.models import Model, ModelData, TaskKind

INSTALL_HINT = "pip install '.[pin]'"


@cache
def _pinocchio() -> ModuleType | None:
    """The pinocchio module, or None when the `pin` extra is not installed."""
    try:
        import pinocchio
    except ImportError:
        return None
    return pinocchio


def _require() -> ModuleType:
    pin = _pinocchio()
    if pin is None:
        raise ModuleNotFoundError(f"pinocchio is not installed ({INSTALL_HINT})")
    return pin


def describe() -> str:
    pin = _pinocchio()
    if pin is None:
        return f"pinocchio not installed ({INSTALL_HINT})"
    return (f"pinocchio {pin.__version__}: computeJointJacobians + updateFramePlacements + "
            "getFrameJacobian (LOCAL_WORLD_ALIGNED); log3 for poses, handarm's grasp map "
            "for grasps")


def available() -> bool:
    return _pinocchio() is not None


# ---------------------------------------------------------------- building the Pinocchio model


def _link(d: float, a: float, alpha: float) -> np.ndarray:
    """Tz(d) Tx(a) Rx(alpha): the constant part of a DH transform, after Rz(theta)."""
    c, s = math.cos(alpha), math.sin(alpha)
    return np.array([[1.0, 0.0, 0.0, a],
                     [0.0, c, -s, 0.0],
                     [0.0, s, c, d],
                     [0.0, 0.0, 0.0, 1.0]])


def _rot_z(theta: float) -> np.ndarray:
    c, s = math.cos(theta), math.sin(theta)
    T = np.eye(4)
    T[:2, :2] = ((c, -s), (s, c))
    return T


def _after(model: Model, joint: int) -> np.ndarray:
    """Joint `joint`'s frame after its DH transform, in its own (rotating) joint frame."""
    if joint < 0:
        return np.eye(4)
    d, a, alpha, _offset = (float(v) for v in model.dh[joint])
    return _link(d, a, alpha)


def _se3(pin: ModuleType, T: np.ndarray) -> Any:
    return pin.SE3(np.ascontiguousarray(T[:3, :3]), np.ascontiguousarray(T[:3, 3]))


def to_pinocchio(model: Model) -> tuple[Any, tuple[int, ...]]:
    """(pinocchio.Model, frame id of each task point) with our joint order and our q."""
    pin = _require()
    pm = pin.Model()
    pm.name = model.name
    joint_ids: list[int] = []
    for j in range(model.n):
        p = int(model.parent[j])
        placement = _after(model, p) @ model.pre[j] @ _rot_z(float(model.dh[j, 3]))
        parent_id = 0 if p < 0 else joint_ids[p]
        jid = pm.addJoint(parent_id, pin.JointModelRZ(), _se3(pin, placement),
                          model.joint_names[j])
        pm.addJointFrame(jid)
        joint_ids.append(jid)
    frame_ids: list[int] = []
    for k, p in enumerate(int(v) for v in model.tip_parent):
        placement = _after(model, p) @ model.tip_tool[k]
        joint = 0 if p < 0 else joint_ids[p]
        frame_ids.append(pm.addFrame(pin.Frame(f"tip{k}", joint, _se3(pin, placement),
                                               pin.FrameType.OP_FRAME)))
    if pm.nq != model.n or pm.nv != model.n:
        raise AssertionError(f"model {model.name}: pinocchio nq={pm.nq}, expected {model.n}")
    return pm, tuple(frame_ids)


# ---------------------------------------------------------------- the peer model


@dataclasses.dataclass
class PeerData(ModelData):
    """Work buffers of the Pinocchio peer: Pinocchio's Data plus the grasp scratch.

    `axes`, `frames` and `tips` are empty (0-length): Pinocchio keeps the frames in `pin`
    (`pin.oMi`, `pin.oMf`), and an attempt to read ours fails loudly instead of reading zeros.
    """

    pin: Any = None
    tip_p: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros((0, 3)))
    J_tips: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros((0, 0)))
    G: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros((9, 9)))


class PinocchioModel(Model):
    """One of our models, same fields, whose kinematics is computed by Pinocchio."""

    pin_model: Any
    tip_frames: tuple[int, ...]
    _point_rows: np.ndarray
    _pin: ModuleType
    _world: Any

    def __init__(self, model: Model) -> None:
        values = {f.name: getattr(model, f.name) for f in dataclasses.fields(Model) if f.init}
        values["description"] = f"{model.description} [Pinocchio kinematics]"
        super().__init__(**values)
        pin = _require()
        pm, frames = to_pinocchio(model)
        if self.kind == TaskKind.GRASP and len(frames) != 3:
            raise ValueError(f"model {self.name}: a grasp needs 3 task points, got {len(frames)}")
        object.__setattr__(self, "pin_model", pm)
        object.__setattr__(self, "tip_frames", frames)
        object.__setattr__(self, "_point_rows", np.array(self.layout.position, dtype=np.int64))
        object.__setattr__(self, "_pin", pin)
        object.__setattr__(self, "_world", pin.ReferenceFrame.LOCAL_WORLD_ALIGNED)

    def make_data(self) -> PeerData:
        k = len(self.tip_frames)
        empty = np.zeros((0, 4, 4))
        return PeerData(axes=empty, frames=empty, tips=empty, x=np.zeros(self.m),
                        J=np.zeros((self.m, self.n)), pin=self.pin_model.createData(),
                        tip_p=np.zeros((k, 3)), J_tips=np.zeros((3 * k, self.n)))

    def _forward(self, q: np.ndarray, data: PeerData) -> Any:
        """Pinocchio's Data after FK, every joint's Jacobian and every frame's placement."""
        pin = self._pin
        pin.computeJointJacobians(self.pin_model, data.pin, q)  # includes forwardKinematics
        pin.updateFramePlacements(self.pin_model, data.pin)
        return data.pin

    def kinematics(self, q: np.ndarray, data: ModelData) -> tuple[np.ndarray, np.ndarray]:
        """x = f(q) and J = df/dq from Pinocchio into data.x, data.J; returns both."""
        if not isinstance(data, PeerData):
            raise TypeError(f"model {self.name} (Pinocchio peer) needs the PeerData of its "
                            "own make_data()")
        pd = self._forward(q, data)
        pin, pm, frames, world = self._pin, self.pin_model, self.tip_frames, self._world
        frame_jacobian, oMf = pin.getFrameJacobian, pd.oMf
        if self.kind == TaskKind.GRASP:
            P, Jt = data.tip_p, data.J_tips
            for k in range(3):
                P[k] = oMf[frames[k]].translation
                Jt[3 * k:3 * k + 3] = frame_jacobian(pm, pd, frames[k], world)[:3]
            grasp_map(P[0], P[1], P[2], data.x, data.G)
            np.matmul(data.G, Jt, out=data.J)
        elif self.kind == TaskKind.POSE:
            M = oMf[frames[0]]
            data.x[:3] = M.translation
            data.x[3:6] = pin.log3(M.rotation)
            data.J[:] = frame_jacobian(pm, pd, frames[0], world)
        else:  # POINT: the selected axes of the tip position
            rows = self._point_rows
            data.x[:] = oMf[frames[0]].translation[rows]
            data.J[:] = frame_jacobian(pm, pd, frames[0], world)[rows]
        return data.x, data.J

    # Helpers of Model that read our frame buffers, redone on Pinocchio's frames.

    def fkine(self, q: np.ndarray) -> np.ndarray:
        if not self.is_serial:
            raise TypeError(f"model {self.name} is not a serial chain: no fkine/jacob0")
        data = self.make_data()
        return np.array(self._forward(self.check_q(q), data).oMf[self.tip_frames[0]]
                        .homogeneous)

    def jacob0(self, q: np.ndarray) -> np.ndarray:
        if not self.is_serial:
            raise TypeError(f"model {self.name} is not a serial chain: no fkine/jacob0")
        data = self.make_data()
        pd = self._forward(self.check_q(q), data)
        return np.array(self._pin.getFrameJacobian(self.pin_model, pd, self.tip_frames[0],
                                                   self._world))

    def tip_positions(self, q: np.ndarray) -> np.ndarray:
        pd = self._forward(self.check_q(q), self.make_data())
        return np.array([pd.oMf[f].translation for f in self.tip_frames])


@cache
def _peer(name: str) -> PinocchioModel:
    return PinocchioModel(models.get(name))


def pinocchio_model(name: str) -> Model | None:
    """The named model with Pinocchio's kinematics, or None when Pinocchio is absent."""
    if _pinocchio() is None:
        return None
    return _peer(name)
