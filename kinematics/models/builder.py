"""Assemble a kinematic tree from per-chain parameter tables."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


def translation(x: float = 0.0, y: float = 0.0, z: float = 0.0) -> np.ndarray:
    T = np.eye(4)
    T[:3, 3] = (x, y, z)
    return T


def frame(origin: tuple[float, float, float], x_axis: tuple[float, float, float],
          y_axis: tuple[float, float, float]) -> np.ndarray:
    """A transform from its origin and x, y axes (z = x cross y), in the parent's coordinates."""
    x = np.asarray(x_axis, dtype=float)
    y = np.asarray(y_axis, dtype=float)
    if abs(float(x @ y)) > 1e-12 or abs(np.linalg.norm(x) - 1) > 1e-12 or abs(
            np.linalg.norm(y) - 1) > 1e-12:
        raise ValueError("frame axes must be orthonormal")
    T = np.eye(4)
    T[:3, 0], T[:3, 1], T[:3, 2], T[:3, 3] = x, y, np.cross(x, y), origin
    return T


@dataclass(frozen=True)
class JointTable:
    """One chain's parameters, one row per joint, proximal to distal."""

    names: tuple[str, ...]
    dh: tuple[tuple[float, float, float, float], ...]  # d, a, alpha, offset
    qlim: tuple[tuple[float, float], ...]  # rad
    qdot_max: tuple[float, ...]  # rad/s
    q0: tuple[float, ...]
    # rad/s^2: the acceleration each joint's drive can give (torque limit over inertia, less
    # the worst gravity torque where the data holds one); what the dynamic alpha rule
    # (gains.capability_first) spreads the handover over
    qddot_max: tuple[float, ...]
    threshold: tuple[tuple[float, float], ...] | None = None  # eq. 20; None = the limits


@dataclass
class TreeBuilder:
    """Collects chains hung on each other and task points on the chains."""

    names: list[str] = field(default_factory=list)
    dh: list[tuple[float, ...]] = field(default_factory=list)
    parent: list[int] = field(default_factory=list)
    pre: list[np.ndarray] = field(default_factory=list)
    qlim: list[tuple[float, float]] = field(default_factory=list)
    qdot_max: list[float] = field(default_factory=list)
    qddot_max: list[float] = field(default_factory=list)
    q0: list[float] = field(default_factory=list)
    threshold: list[tuple[float, float]] = field(default_factory=list)
    tip_parent: list[int] = field(default_factory=list)
    tip_tool: list[np.ndarray] = field(default_factory=list)

    def chain(self, table: JointTable, parent: int = -1, mount: np.ndarray | None = None,
              prefix: str = "") -> np.ndarray:
        """Append a chain hanging from joint `parent` through `mount`; returns its joint indices."""
        start = len(self.names)
        thresholds = table.threshold or table.qlim
        for i, row in enumerate(table.dh):
            self.names.append(prefix + table.names[i])
            self.dh.append(tuple(row))
            self.parent.append(parent if i == 0 else len(self.names) - 2)
            self.pre.append(np.eye(4) if i > 0 or mount is None else np.asarray(mount, float))
            self.qlim.append(table.qlim[i])
            self.qdot_max.append(table.qdot_max[i])
            self.qddot_max.append(table.qddot_max[i])
            self.q0.append(table.q0[i])
            self.threshold.append(thresholds[i])
        return np.arange(start, len(self.names))

    def tip(self, parent: int, tool: np.ndarray | None = None) -> None:
        self.tip_parent.append(parent)
        self.tip_tool.append(np.eye(4) if tool is None else np.asarray(tool, float))

    def arrays(self) -> dict[str, object]:
        return {
            "joint_names": tuple(self.names),
            "dh": np.array(self.dh, dtype=float).reshape(-1, 4),
            "parent": np.array(self.parent, dtype=np.int64),
            "pre": np.array(self.pre, dtype=float).reshape(-1, 4, 4),
            "tip_parent": np.array(self.tip_parent, dtype=np.int64),
            "tip_tool": np.array(self.tip_tool, dtype=float).reshape(-1, 4, 4),
            "qlim": np.array(self.qlim, dtype=float).T.reshape(2, -1),
            "qdot_max": np.array(self.qdot_max, dtype=float),
            "qddot_max": np.array(self.qddot_max, dtype=float),
            "q0": np.array(self.q0, dtype=float),
            "threshold": np.array(self.threshold, dtype=float).T.reshape(2, -1),
        }
