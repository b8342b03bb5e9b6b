"""A task in time: the solver's Reference at each step of a started Task (task.py)."""

from __future__ import annotations

import numpy as np

from handarm.kinematics.models import Model, TaskKind
from handarm.kinematics.solver import Reference
from handarm.kinematics.trajectory import Segment, line

from .task import Task, TaskError


class TaskLaw:
    """A task started at task vector x0: `at(t)` is the Reference of time t along it."""

    def __init__(self, task: Task, model: Model, x0: np.ndarray, segment: int) -> None:
        self.task, self.segment = task, segment
        rows = model.layout.position
        self.x0 = x0.copy()
        self._segment: Segment | None = None
        self._force: np.ndarray | None = None
        self._axes: np.ndarray | None = None
        if task.kind == "line":
            if len(task.direction) != len(rows):
                raise TaskError(f"direction needs {len(rows)} components for {model.name}")
            self._segment = line(self.x0, np.asarray(task.direction), task.length_m,
                                 task.duration_s, rows)
        elif task.kind == "force":
            if model.kind is not TaskKind.POINT:
                raise TaskError(f"a force task needs a point task model, not {model.name}")
            n = np.asarray(task.normal, dtype=float)
            if len(n) != len(rows):
                raise TaskError(f"normal needs {len(rows)} components for {model.name}")
            n = n / np.linalg.norm(n)
            self._force = np.zeros(model.m)
            self._force[list(rows)] = task.force_N * n
            self._axes = np.zeros(model.m, dtype=bool)
            self._axes[list(rows)] = np.abs(n) > 0.0
        self._hold = Reference(x=self.x0, force=self._force, force_axes=self._axes,
                               segment=segment)

    def at(self, t: float) -> Reference:
        if self._segment is None:
            return self._hold
        x, xdot = self._segment.at(t)
        return Reference(x=x, xdot=xdot, segment=self.segment)

    def done(self, t: float) -> bool:
        return self.task.length_s > 0 and t >= self.task.length_s
