"""The kinematics board's task: what x_d(t) and F_d are, given as a small TOML text.

    name = "puma-finger-line"
    kind = "line"            # hold | line | force
    model = "puma-finger"    # puma-finger (joints 0-8) | hand-arm (all 15)
    behaviour = "finger-first"
    direction = [0.0, 1.0, 0.0]
    length_m = 0.15
    duration_s = 5.0
    hold_s = 1.0

A `line` moves the task point along `direction` by `length_m` with the quintic time law of
the simulations, then holds; `force` keeps the position and asks for `force_N` along
`normal` (the sensed force, kinematics/force.py: pressing on a surface whose outward normal
is n is F_d = force_N n); `hold` keeps the position. Every task starts from the task vector
of the current set-point (so a new task never jumps), and its clock runs only while the
system runs. `TaskLaw` (task_law.py) turns a Task into the solver's references; this module
needs no numba, so a command that only sends a task (`handarm ctl task`) compiles nothing.
"""

from __future__ import annotations

import tomllib
from dataclasses import dataclass

import numpy as np

from handarm.kinematics import gains

KINDS = ("hold", "line", "force")
# The system joints (15-joint order) each model drives; the others are held.
MODEL_JOINTS = {"puma-finger": np.arange(0, 9), "hand-arm": np.arange(0, 15)}


class TaskError(ValueError):
    """A task text that cannot be used; the message names the key."""


@dataclass(frozen=True)
class Task:
    name: str = "hold"
    kind: str = "hold"
    model: str = "puma-finger"
    behaviour: str = ""  # "": the configuration's solver.behaviour
    direction: tuple[float, ...] = (0.0, 1.0, 0.0)
    length_m: float = 0.0
    duration_s: float = 0.0
    hold_s: float = 0.0
    force_N: float = 0.0
    normal: tuple[float, ...] = (-1.0, 0.0, 0.0)

    def __post_init__(self) -> None:
        if self.kind not in KINDS:
            raise TaskError(f"kind {self.kind!r}: one of {', '.join(KINDS)}")
        if self.model not in MODEL_JOINTS:
            raise TaskError(f"model {self.model!r}: one of {', '.join(MODEL_JOINTS)}")
        if self.behaviour:
            try:
                gains.policy(self.behaviour)
            except ValueError as e:
                raise TaskError(f"behaviour: {e}") from None
        for name in ("length_m", "duration_s", "hold_s", "force_N"):
            if not getattr(self, name) >= 0:
                raise TaskError(f"{name} must be >= 0, got {getattr(self, name)}")
        if self.kind == "line" and not (self.length_m > 0 and self.duration_s > 0):
            raise TaskError("a line needs length_m > 0 and duration_s > 0")
        if self.kind == "force" and not self.force_N > 0:
            raise TaskError("a force task needs force_N > 0")
        for name in ("direction", "normal"):
            v = np.asarray(getattr(self, name), dtype=float)
            if not np.all(np.isfinite(v)) or not np.linalg.norm(v) > 0:
                raise TaskError(f"{name} must be a finite non-zero vector")
        if len(self.name) > 64:
            raise TaskError("name: at most 64 characters")

    @property
    def length_s(self) -> float:
        """How long the time law runs (0 for hold and force: they never end)."""
        return self.duration_s + self.hold_s if self.kind == "line" else 0.0


def parse(text: str) -> Task:
    """A Task from its TOML text (unknown keys and wrong types are errors)."""
    try:
        table = tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise TaskError(f"not TOML: {e}") from None
    fields = Task.__dataclass_fields__
    for key, value in table.items():
        if key not in fields:
            raise TaskError(f"unknown key {key!r} (known: {', '.join(fields)})")
        expected = type(getattr(Task(), key))
        if expected is tuple:
            if not isinstance(value, list) or not all(
                    isinstance(v, int | float) and not isinstance(v, bool) for v in value):
                raise TaskError(f"{key}: expected a list of numbers, got {value!r}")
            table[key] = tuple(float(v) for v in value)
        elif expected is float:
            if isinstance(value, bool) or not isinstance(value, int | float):
                raise TaskError(f"{key}: expected a number, got {value!r}")
            table[key] = float(value)
        elif not isinstance(value, expected):
            raise TaskError(f"{key}: expected {expected.__name__}, got {value!r}")
    return Task(**table)


def to_toml(task: Task) -> str:
    """The TOML text of a task (what `handarm ctl task` sends)."""
    lines = []
    for key in Task.__dataclass_fields__:
        v = getattr(task, key)
        if isinstance(v, tuple):
            lines.append(f"{key} = [{', '.join(repr(float(x)) for x in v)}]")
        elif isinstance(v, str):
            lines.append(f'{key} = "{v}"')
        else:
            lines.append(f"{key} = {float(v)!r}")
    return "\n".join(lines) + "\n"
