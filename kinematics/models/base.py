"""The model (constant description, data) and its per-call work buffers.

Like Pinocchio's Model/Data split: a `Model` is immutable and built from parameter tables;
`ModelData` holds the buffers one caller reuses at every step so the hot loop allocates little.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from enum import IntEnum

import numpy as np
from numba import njit

from .. import tree
from ..grasp import grasp_map
from ..rotations import orientation_error, rotvec_from_matrix


class TaskKind(IntEnum):
    """What the task vector x = f(q) is."""

    POINT = 0  # position of one task point (optionally only some axes: planar4 keeps x, y)
    POSE = 1  # position (3) then orientation (3, rotation vector; geometric Jacobian rows)
    GRASP = 2  # object position (3), object orientation (3), fingertip distances (3), sec. 4.6


@dataclass(frozen=True)
class TaskLayout:
    """Which rows of x are positions (m), orientations (rad) and fingertip distances (m)."""

    position: tuple[int, ...]
    orientation: tuple[int, ...] = ()
    distance: tuple[int, ...] = ()

    @property
    def dim(self) -> int:
        return len(self.position) + len(self.orientation) + len(self.distance)


@dataclass
class ModelData:
    """Work buffers for one model; one instance per caller (thread, process)."""

    axes: np.ndarray
    frames: np.ndarray
    tips: np.ndarray
    x: np.ndarray
    J: np.ndarray


def _frozen(a: np.ndarray, dtype: type = float) -> np.ndarray:
    a = np.array(a, dtype=dtype)
    a.setflags(write=False)
    return a


@dataclass(frozen=True, eq=False)
class Model:
    """A hand-arm robot as data: a tree of revolute DH joints plus what the task is.

    Joint order everywhere: arm joints, then finger 1, 2, 3, each proximal to distal.
    `arm` and `finger` are index arrays into q (`finger` holds every hand joint of a hand
    model); `fingers` splits them per finger. `threshold` holds eq. 20's per-joint
    [low, high] thresholds (rows 0 and 1), inside `qlim`.
    """

    name: str
    description: str
    joint_names: tuple[str, ...]
    dh: np.ndarray  # (n, 4): d (m), a (m), alpha (rad), offset (rad)
    parent: np.ndarray  # (n,) joint each joint hangs from, -1 = base
    pre: np.ndarray  # (n, 4, 4) constant transform before each joint's DH transform
    tip_parent: np.ndarray  # (K,) joint each task point hangs from
    tip_tool: np.ndarray  # (K, 4, 4)
    qlim: np.ndarray  # (2, n) rad
    qdot_max: np.ndarray  # (n,) rad/s
    qddot_max: np.ndarray  # (n,) rad/s^2, the drives' acceleration capability
    q0: np.ndarray  # (n,) start posture
    threshold: np.ndarray  # (2, n) eq. 20 thresholds
    arm: np.ndarray
    finger: np.ndarray
    fingers: tuple[np.ndarray, ...]
    kind: TaskKind
    layout: TaskLayout
    task_names: tuple[str, ...]
    # The arm's wrist joints (Puma joints 4-6), which the wrist-in-hand partition counts with
    # the hand (solver_params.PARTITIONS); empty where the arm has no wrist of its own.
    wrist: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))
    ancestor: np.ndarray = field(init=False)
    alpha_trig: np.ndarray = field(init=False)  # (2, n) cos, sin of the DH alphas

    def __post_init__(self) -> None:
        n = len(self.joint_names)
        checks = {
            "dh": (self.dh.shape, (n, 4)),
            "parent": (self.parent.shape, (n,)),
            "pre": (self.pre.shape, (n, 4, 4)),
            "qlim": (self.qlim.shape, (2, n)),
            "qdot_max": (self.qdot_max.shape, (n,)),
            "qddot_max": (self.qddot_max.shape, (n,)),
            "q0": (self.q0.shape, (n,)),
            "threshold": (self.threshold.shape, (2, n)),
        }
        for what, (got, want) in checks.items():
            if got != want:
                raise ValueError(f"model {self.name}: {what} has shape {got}, expected {want}")
        if np.any(self.parent >= np.arange(n)):
            raise ValueError(f"model {self.name}: a joint must come after its parent")
        if not (np.all(self.qlim[0] < self.qlim[1])
                and np.all(self.qlim[0] <= self.threshold[0])
                and np.all(self.threshold[0] < self.threshold[1])
                and np.all(self.threshold[1] <= self.qlim[1])):
            raise ValueError(f"model {self.name}: need qlim low <= threshold low < high "
                             "<= qlim high")
        if not (np.all(self.qdot_max > 0) and np.all(self.qddot_max > 0)):
            raise ValueError(f"model {self.name}: velocity and acceleration limits must be > 0")
        if not set(np.asarray(self.wrist).tolist()) <= set(np.asarray(self.arm).tolist()):
            raise ValueError(f"model {self.name}: the wrist joints must be arm joints")
        if np.any(self.q0 < self.qlim[0]) or np.any(self.q0 > self.qlim[1]):
            raise ValueError(f"model {self.name}: start posture q0 outside the joint limits")
        if len(self.task_names) != self.layout.dim:
            raise ValueError(f"model {self.name}: {len(self.task_names)} task names for "
                             f"{self.layout.dim} task rows")
        object.__setattr__(self, "ancestor", tree.ancestors(self.parent, self.tip_parent))
        for name in ("dh", "pre", "tip_tool", "qlim", "qdot_max", "qddot_max", "q0",
                     "threshold"):
            object.__setattr__(self, name, _frozen(getattr(self, name)))
        object.__setattr__(self, "alpha_trig", _frozen(tree.alpha_trig(self.dh)))
        for name in ("parent", "tip_parent", "arm", "finger", "wrist"):
            object.__setattr__(self, name, _frozen(getattr(self, name), np.int64))
        object.__setattr__(self, "fingers", tuple(_frozen(f, np.int64) for f in self.fingers))
        self.ancestor.setflags(write=False)

    @property
    def n(self) -> int:
        return len(self.joint_names)

    @property
    def m(self) -> int:
        return self.layout.dim

    @property
    def is_serial(self) -> bool:
        """One chain, one end effector: fkine and jacob0 are defined."""
        return len(self.tip_parent) == 1 and bool(np.all(self.ancestor[0]))

    def make_data(self) -> ModelData:
        n, k = self.n, len(self.tip_parent)
        return ModelData(axes=np.zeros((n, 4, 4)), frames=np.zeros((n, 4, 4)),
                         tips=np.zeros((k, 4, 4)), x=np.zeros(self.m), J=np.zeros((self.m, n)))

    def check_q(self, q: np.ndarray) -> np.ndarray:
        q = np.asarray(q, dtype=float)
        if q.shape != (self.n,):
            raise ValueError(f"model {self.name}: q has shape {q.shape}, expected ({self.n},)")
        return q

    def kinematics(self, q: np.ndarray, data: ModelData) -> tuple[np.ndarray, np.ndarray]:
        """x = f(q) and J = df/dq (analytic) into data.x, data.J; returns both (the buffers)."""
        evaluate(int(self.kind), self.dh, self.alpha_trig, self.parent, self.pre,
                 self.tip_parent, self.tip_tool, self.ancestor,
                 np.asarray(self.layout.position, dtype=np.int64), q, data.axes, data.frames,
                 data.tips, data.x, data.J)
        return data.x, data.J

    def task(self, q: np.ndarray) -> np.ndarray:
        """The task vector x = f(q) (eq. 1), rows in `layout` order."""
        x, _ = self.kinematics(self.check_q(q), self.make_data())
        return x.copy()

    def task_jacobian(self, q: np.ndarray) -> np.ndarray:
        """The analytic task Jacobian J(q) (m x n); orientation rows are geometric."""
        _, J = self.kinematics(self.check_q(q), self.make_data())
        return J.copy()

    def task_error(self, x_desired: np.ndarray, x: np.ndarray, out: np.ndarray | None = None,
                   ) -> np.ndarray:
        """e = x_d - x (eq. 5); orientation rows as the world-frame error log(R_d R^T)."""
        e = np.subtract(x_desired, x, out=out)
        if self.layout.orientation:
            rows = slice(self.layout.orientation[0], self.layout.orientation[-1] + 1)
            orientation_error(np.ascontiguousarray(x_desired[rows]),
                              np.ascontiguousarray(x[rows]), e[rows])
        return e

    def fkine(self, q: np.ndarray) -> np.ndarray:
        """End-effector pose (4 x 4) of a serial chain, base frame."""
        data = self._serial_data(q)
        return data.tips[0].copy()

    def jacob0(self, q: np.ndarray) -> np.ndarray:
        """Geometric Jacobian (6 x n) of a serial chain in the base frame: [v; omega]."""
        data = self._serial_data(q)
        J = np.zeros((6, self.n))
        tree.point_jacobian(data.axes, self.ancestor, np.ascontiguousarray(data.tips[0, :3, 3]),
                            0, J[:3])
        tree.angular_jacobian(data.axes, self.ancestor, 0, J[3:])
        return J

    def tip_positions(self, q: np.ndarray) -> np.ndarray:
        """Positions (K x 3) of every task point (fingertips), base frame."""
        data = self.make_data()
        self.kinematics(self.check_q(q), data)
        return data.tips[:, :3, 3].copy()

    def _serial_data(self, q: np.ndarray) -> ModelData:
        if not self.is_serial:
            raise TypeError(f"model {self.name} is not a serial chain: no fkine/jacob0")
        data = self.make_data()
        self.kinematics(self.check_q(q), data)
        return data


@njit(cache=True)
def evaluate(kind: int, dh: np.ndarray, alpha_trig: np.ndarray, parent: np.ndarray,
             pre: np.ndarray, tip_parent: np.ndarray, tip_tool: np.ndarray,
             ancestor: np.ndarray, point_axes: np.ndarray, q: np.ndarray, axes: np.ndarray,
             frames: np.ndarray, tips: np.ndarray, x: np.ndarray, J: np.ndarray) -> None:
    """x = f(q) and J into x, J, the frames into axes, frames, tips (`Model.kinematics`; the
    solver's compiled step calls it too)."""
    tree.forward(dh, parent, pre, tip_parent, tip_tool, q, axes, frames, tips, alpha_trig)
    n = dh.shape[0]
    if kind == 0:  # POINT
        Jp = np.empty((3, n))
        p = np.ascontiguousarray(tips[0, :3, 3])
        tree.point_jacobian(axes, ancestor, p, 0, Jp)
        for r in range(point_axes.shape[0]):
            x[r] = p[point_axes[r]]
            J[r, :] = Jp[point_axes[r], :]
    elif kind == 1:  # POSE
        p = np.ascontiguousarray(tips[0, :3, 3])
        x[0:3] = p
        rot = np.empty(3)
        rotvec_from_matrix(np.ascontiguousarray(tips[0, :3, :3]), rot)
        x[3:6] = rot
        tree.point_jacobian(axes, ancestor, p, 0, J[0:3])
        tree.angular_jacobian(axes, ancestor, 0, J[3:6])
    else:  # GRASP: three fingertips through the grasp map
        P = np.empty((3, 3))  # the fingertips' positions, one contiguous row each
        for k in range(3):
            for i in range(3):
                P[k, i] = tips[k, i, 3]
        Jt = np.empty((9, n))
        for k in range(3):
            tree.point_jacobian(axes, ancestor, P[k], k, Jt[3 * k:3 * k + 3])
        G = np.empty((9, 9))
        grasp_map(P[0], P[1], P[2], x, G)
        # J = G Jt, each entry summed over i in order from 0.0; a zero of G (the grasp map's
        # position and distance rows are sparse) is skipped: it would add a zero to a sum
        # that is never -0.0, the same bits.
        for r in range(9):
            J[r, :] = 0.0
            for i in range(9):
                w = G[r, i]
                if w != 0.0:
                    for c in range(n):
                        J[r, c] += w * Jt[i, c]
