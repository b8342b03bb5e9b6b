"""Contact with a rigid plane, modelled as a stiff spring (and optional damper).

The plane is given by a point p0 and its outward normal n (pointing towards the robot): the
solid is where n . (p - p0) < 0. A point
that penetrates by delta = -n . (p - p0) > 0 feels the force k delta n (sensed on the robot,
force.py's convention): for the report's surface at x = 1.05 facing the robot, n = -x.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Plane:
    point: tuple[float, float, float] = (1.05, 0.0, 0.0)
    normal: tuple[float, float, float] = (-1.0, 0.0, 0.0)  # outward, towards the robot
    stiffness: float = 1e4  # N/m
    damping: float = 0.0  # N s/m

    def __post_init__(self) -> None:
        if not self.stiffness > 0:
            raise ValueError(f"plane stiffness must be > 0, got {self.stiffness}")
        if not self.damping >= 0:
            raise ValueError(f"plane damping must be >= 0, got {self.damping}")
        if not abs(float(np.linalg.norm(self.normal)) - 1.0) < 1e-9:
            raise ValueError(f"plane normal must be a unit vector, got {self.normal}")

    def penetration(self, p: np.ndarray) -> float:
        return float(-np.dot(self.normal, np.asarray(p) - np.asarray(self.point)))

    def force(self, p: np.ndarray, v: np.ndarray | None = None) -> np.ndarray:
        """Contact force on a point at p (velocity v), 3-vector, sensed convention."""
        delta = self.penetration(p)
        n = np.asarray(self.normal)
        if delta <= 0.0:
            return np.zeros(3)
        magnitude = self.stiffness * delta
        if v is not None and self.damping > 0.0:
            magnitude -= self.damping * float(np.dot(n, v))
        return max(magnitude, 0.0) * n
