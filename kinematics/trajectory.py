"""Time laws and task-space references: straight segments with a quintic rest-to-rest law."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


def quintic(t: float, duration: float) -> tuple[float, float]:
    """s(t) in [0, 1] and ds/dt of the rest-to-rest quintic 10 u^3 - 15 u^4 + 6 u^5."""
    if t <= 0.0:
        return 0.0, 0.0
    if t >= duration:
        return 1.0, 0.0
    u = t / duration
    s = u**3 * (10.0 - 15.0 * u + 6.0 * u * u)
    ds = 30.0 * u * u * (1.0 - u) ** 2 / duration
    return s, ds


@dataclass(frozen=True)
class Segment:
    """x_d(t) = start + s(t) (goal - start) over `duration`, then held at the goal."""

    start: np.ndarray
    goal: np.ndarray
    duration: float

    def at(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        s, ds = quintic(t, self.duration)
        delta = self.goal - self.start
        return self.start + s * delta, ds * delta


def line(start: np.ndarray, direction: np.ndarray, length: float, duration: float,
         rows: tuple[int, ...] | None = None) -> Segment:
    """A straight segment of `length` along the unit `direction` (restricted to `rows`)."""
    start = np.asarray(start, dtype=float)
    d = np.zeros_like(start)
    idx = list(range(len(start))) if rows is None else list(rows)
    direction = np.asarray(direction, dtype=float)
    norm = float(np.linalg.norm(direction))
    if norm == 0.0 or len(direction) != len(idx):
        raise ValueError(f"direction must be a non-zero vector of {len(idx)} components")
    d[idx] = direction / norm
    return Segment(start=start, goal=start + length * d, duration=duration)
