"""The robot in 3D for Foxglove: frame transforms and scene entities from the bus's messages.

`Scene` reads what the recorder (or `handarm view`) receives: the measured joint positions of
every SystemState (`sys/state`), the filtered fingertip forces (`sys/forces`), the solver's
desired task vector (`sys/diag`) and the operator's tasks (`ops/command`), and at the viewing
rate (`rate_hz`, decimated by the states' own send times) it makes the messages of four
channels, each compact JSON of one of Foxglove's published schemas (deploy/record/foxglove/,
from the foxglove-sdk repository; MIT licence):

- `TRANSFORMS` (foxglove.FrameTransforms): every link frame of the Puma and the three
  fingers in its parent's frame (the root joint's in `world`), the palm, each fingertip, and
  the held object's frame (the grasp triangle's, kinematics/grasp.py) in `world`;
- `ROBOT` (foxglove.SceneUpdate): the links as cylinders, the joints' axes, the palm, the
  fingertips as spheres (each in its link's frame, frame-locked) and the contact surface; sent
  at the first state and once a second after, so that a viewer that joins or seeks late has it;
- `CONTACT` (SceneUpdate): the measured fingertip forces as arrows (the force on the
  fingertip, its head at the fingertip) and the held object as a box between the fingertips;
- `TASK` (SceneUpdate): the desired path as a line, the desired point, and a force task's
  desired force as an arrow.

Each message's log time is the receive time of the state it was made from and its sequence
that state's seq: a reader finds the joint positions each transform was computed from.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from functools import cache
from pathlib import Path
from typing import Any

import msgspec
import numpy as np

from handarm import config
from handarm.kinematics.contact import Plane
from handarm.protocol import keys
from handarm.supervisor.task import Task, TaskError, parse

from . import geometry
from .geometry import Geometry, compose, forward, local_transforms

SCHEMAS = Path(__file__).with_name("foxglove")
FRAME_TRANSFORMS, SCENE_UPDATE = "foxglove.FrameTransforms", "foxglove.SceneUpdate"
TRANSFORMS, ROBOT, CONTACT, TASK = "transforms", "robot", "contact", "task"
CHANNELS = {TRANSFORMS: FRAME_TRANSFORMS, ROBOT: SCENE_UPDATE, CONTACT: SCENE_UPDATE,
            TASK: SCENE_UPDATE}
WORLD, PALM, OBJECT = "world", "palm", "object"
RATE_HZ = 30.0  # the viewing rate's default: the Foxglove 3D panel's smooth playback
ROBOT_EVERY_NS = 1_000_000_000  # the static entities again after this long
FORCE_M_PER_N = 0.01  # an arrow's length per newton (5 N: 5 cm)
MIN_FORCE_N = 0.1  # a smaller force draws no arrow (the filtered sensors' noise)
# sizes (m): the Puma's links and joints, the fingers', the fingertips, the palm plate
ARM_RADIUS, FINGER_RADIUS, TIP_RADIUS = 0.035, 0.006, 0.009
PALM_SIZE = (0.08, 0.17, 0.02)
OBJECT_DEPTH, OBJECT_MARGIN = 0.04, 0.02  # the box across the grasp triangle, beyond its tips
SURFACE_SIZE, SURFACE_THICKNESS = 0.5, 0.01
ARM_COLOR = (0.55, 0.6, 0.7, 1.0)
JOINT_COLOR = (0.3, 0.33, 0.4, 1.0)
FINGER_COLOR = (0.95, 0.6, 0.2, 1.0)
TIP_COLOR = (0.85, 0.15, 0.1, 1.0)
OBJECT_COLOR = (0.2, 0.7, 0.3, 0.6)
SURFACE_COLOR = (0.6, 0.6, 0.6, 0.5)
MEASURED_COLOR = (0.85, 0.1, 0.1, 1.0)
DESIRED_COLOR = (0.1, 0.3, 0.95, 1.0)
PATH_COLOR = (0.1, 0.6, 0.2, 1.0)
_json = msgspec.json.Encoder().encode  # compact JSON, 5-10 times json's speed on these dicts
_ZERO = {"sec": 0, "nsec": 0}


@cache
def json_schema(name: str) -> bytes:
    """The published JSON Schema text of foxglove.NAME (what the MCAP schema record holds)."""
    return (SCHEMAS / f"{name.removeprefix('foxglove.')}.json").read_bytes()


@dataclass(frozen=True)
class SceneMessage:
    channel: str  # one of CHANNELS
    log_ns: int
    seq: int
    data: bytes


# --- the schemas' small types -----------------------------------------------------------


def _time(ns: int) -> dict[str, int]:
    return {"sec": ns // 1_000_000_000, "nsec": ns % 1_000_000_000}


def _vec(p: Sequence[float]) -> dict[str, float]:
    return {"x": float(p[0]), "y": float(p[1]), "z": float(p[2])}


def _color(c: tuple[float, float, float, float]) -> dict[str, float]:
    return {"r": c[0], "g": c[1], "b": c[2], "a": c[3]}


def quaternion(R: np.ndarray) -> tuple[float, float, float, float]:
    """(x, y, z, w) of a rotation matrix, w >= 0 (Shepperd's method: the largest of the four
    diagonal combinations as the divisor, accurate near every angle)."""
    m00, m11, m22 = float(R[0, 0]), float(R[1, 1]), float(R[2, 2])
    trace = m00 + m11 + m22
    if trace >= max(m00, m11, m22):
        s = 2.0 * math.sqrt(1.0 + trace)
        x, y, z, w = ((R[2, 1] - R[1, 2]) / s, (R[0, 2] - R[2, 0]) / s,
                      (R[1, 0] - R[0, 1]) / s, 0.25 * s)
    elif m00 >= m11 and m00 >= m22:
        s = 2.0 * math.sqrt(1.0 + m00 - m11 - m22)
        x, y, z, w = (0.25 * s, (R[0, 1] + R[1, 0]) / s, (R[0, 2] + R[2, 0]) / s,
                      (R[2, 1] - R[1, 2]) / s)
    elif m11 >= m22:
        s = 2.0 * math.sqrt(1.0 + m11 - m00 - m22)
        x, y, z, w = ((R[0, 1] + R[1, 0]) / s, 0.25 * s, (R[1, 2] + R[2, 1]) / s,
                      (R[0, 2] - R[2, 0]) / s)
    else:
        s = 2.0 * math.sqrt(1.0 + m22 - m00 - m11)
        x, y, z, w = ((R[0, 2] + R[2, 0]) / s, (R[1, 2] + R[2, 1]) / s, 0.25 * s,
                      (R[1, 0] - R[0, 1]) / s)
    sign = -1.0 if w < 0 else 1.0
    return float(sign * x), float(sign * y), float(sign * z), float(sign * w)


def _orientation(q: tuple[float, float, float, float]) -> dict[str, float]:
    return {"x": q[0], "y": q[1], "z": q[2], "w": q[3]}


def _cross(a: Sequence[float], b: Sequence[float]) -> tuple[float, float, float]:
    """a x b of two 3-vectors (np.cross costs ~20 times as much on one pair)."""
    return (a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0])


def _aligning(axis: np.ndarray, u: np.ndarray) -> tuple[float, float, float, float]:
    """The shortest rotation taking the unit vector `axis` to the unit vector `u`."""
    c = float(axis @ u)
    if c < -1.0 + 1e-12:  # opposite: half a turn about any axis normal to `axis`
        n = _cross(axis, [1.0, 0.0, 0.0] if abs(axis[0]) < 0.9 else [0.0, 1.0, 0.0])
        norm = math.sqrt(n[0] ** 2 + n[1] ** 2 + n[2] ** 2)
        return float(n[0] / norm), float(n[1] / norm), float(n[2] / norm), 0.0
    v = _cross(axis, u)
    w = 1.0 + c
    norm = math.sqrt(w * w + v[0] ** 2 + v[1] ** 2 + v[2] ** 2)
    return float(v[0] / norm), float(v[1] / norm), float(v[2] / norm), w / norm


_X, _Z = np.array([1.0, 0.0, 0.0]), np.array([0.0, 0.0, 1.0])


def _pose(position: Sequence[float], orientation: tuple[float, float, float, float] = (
        0.0, 0.0, 0.0, 1.0)) -> dict[str, Any]:
    return {"position": _vec(position), "orientation": _orientation(orientation)}


def entity(id: str, frame_id: str, t_ns: int, *, frame_locked: bool = True,
           **primitives: list[dict[str, Any]]) -> dict[str, Any]:
    """A foxglove.SceneEntity (every field the schema requires; no lifetime: it stays until
    replaced)."""
    e: dict[str, Any] = {"timestamp": _time(t_ns), "frame_id": frame_id, "id": id,
                         "lifetime": _ZERO, "frame_locked": frame_locked, "metadata": []}
    for kind in ("arrows", "cubes", "spheres", "cylinders", "lines", "triangles", "texts",
                 "models"):
        e[kind] = primitives.pop(kind, [])
    if primitives:
        raise TypeError(f"not a primitive of foxglove.SceneEntity: {', '.join(primitives)}")
    return e


def cylinder(a: np.ndarray, b: np.ndarray, radius: float,
             color: tuple[float, float, float, float]) -> dict[str, Any] | None:
    """A foxglove.CylinderPrimitive from point a to point b (None if they coincide)."""
    axis = b - a
    length = float(np.linalg.norm(axis))
    if length < 1e-9:
        return None
    return {"pose": _pose(0.5 * (a + b), _aligning(_Z, axis / length)),
            "size": {"x": 2 * radius, "y": 2 * radius, "z": length},
            "bottom_scale": 1.0, "top_scale": 1.0, "color": _color(color)}


def arrow(head: np.ndarray, vector: np.ndarray, color: tuple[float, float, float, float],
          diameter: float) -> dict[str, Any]:
    """A foxglove.ArrowPrimitive of `vector` whose head ends at `head`."""
    length = float(np.linalg.norm(vector))
    head_length = min(0.3 * length, 3 * diameter)
    return {"pose": _pose(head - vector, _aligning(_X, vector / length)),
            "shaft_length": length - head_length, "shaft_diameter": diameter,
            "head_length": head_length, "head_diameter": 2.2 * diameter,
            "color": _color(color)}


def sphere(p: Sequence[float], radius: float,
           color: tuple[float, float, float, float]) -> dict[str, Any]:
    return {"pose": _pose(p), "size": {"x": 2 * radius, "y": 2 * radius, "z": 2 * radius},
            "color": _color(color)}


def cube(pose: dict[str, Any], size: Sequence[float],
         color: tuple[float, float, float, float]) -> dict[str, Any]:
    return {"pose": pose, "size": _vec(size), "color": _color(color)}


def line(points: Sequence[Sequence[float]], thickness: float,
         color: tuple[float, float, float, float]) -> dict[str, Any]:
    """A foxglove.LinePrimitive, a strip through `points` (world-size thickness, m)."""
    return {"type": 0, "pose": _pose((0.0, 0.0, 0.0)), "thickness": thickness,
            "scale_invariant": False, "points": [_vec(p) for p in points],
            "color": _color(color), "colors": [], "indices": []}


def object_frame(tips: np.ndarray) -> np.ndarray:
    """The held object's frame from the three fingertip positions (3, 3): kinematics/grasp.py's
    (origin the centroid, x along p2 - p1, z along (p2 - p1) x (p3 - p1), y = z x x)."""
    u, w = tips[1] - tips[0], tips[2] - tips[0]
    ex = u / np.linalg.norm(u)
    ez = np.array(_cross(u, w))
    ez = ez / np.linalg.norm(ez)
    T = np.eye(4)
    T[:3, 0], T[:3, 1], T[:3, 2], T[:3, 3] = ex, _cross(ez, ex), ez, tips.mean(axis=0)
    return T


# --- the scene ---------------------------------------------------------------------------


def tip_names(g: Geometry) -> list[str]:
    return [f"tip{k + 1}" for k in range(len(g.tip_parent))]


def topic(deployment: str, channel: str) -> str:
    """A scene channel's MCAP topic: handarm/<deployment>/scene/<channel>."""
    return f"{keys.prefix(deployment)}/scene/{channel}"


def from_config(cfg: config.Config) -> Scene | None:
    """The scene of a system run with `cfg` (the hand-arm, its surface, whether it holds the
    object); None when `record.scene_hz` is 0."""
    if not cfg.record.scene_hz:
        return None
    return Scene(geometry.hand_arm(), cfg.world.plane if cfg.emulator.plane_contact else None,
                 cfg.emulator.held_object, cfg.record.scene_hz)


class Scene:
    """The scene of one deployment's messages; `state` returns what to write, if anything."""

    def __init__(self, g: Geometry, surface: Plane | None, held_object: bool,
                 rate_hz: float = RATE_HZ) -> None:
        if not rate_hz > 0:
            raise ValueError(f"the scene's rate must be > 0 Hz, got {rate_hz}")
        self.g = g
        self.surface = surface
        self.held_object = held_object
        self.rate_hz = rate_hz
        self.period_ns = round(1e9 / rate_hz)
        self._names = list(g.joint_names)  # frame j: link j, named by its joint
        self._parents = [WORLD if p < 0 else self._names[p] for p in g.parent]
        self._tips = tip_names(g)
        self._next_ns: int | None = None  # the send time from which the next state is drawn
        self._robot_at: int | None = None  # the log time the static entities were sent at
        self._forces = np.zeros((len(g.tip_parent), 3))
        self._tasks: dict[str, Task] = {}  # by name, from the operator's commands
        self._task: Task | None = None  # the task the solver runs, if its text was seen
        self._task_name = ""
        self._start: np.ndarray | None = None  # the running task's first desired point
        self._x_d: np.ndarray | None = None
        self._robot = self._static_entities()

    # -- inputs (the messages' decoded fields) --

    def forces(self, tips: Sequence[float]) -> None:
        self._forces = np.asarray(tips, dtype=float).reshape(-1, 3)

    def command(self, command: str, argument: str) -> None:
        if command != "task":
            return
        try:
            task = parse(argument)
        except TaskError:
            return  # the boards refuse it too
        self._tasks[task.name] = task

    def diag(self, task: str, x_d: Sequence[float]) -> None:
        if len(x_d) < 3:
            return
        x = np.asarray(x_d[:3], dtype=float)  # both bus models' first rows: a position
        if task != self._task_name:
            self._task_name, self._task, self._start = task, self._tasks.get(task), x
        self._x_d = x

    def state(self, q: Sequence[float], sent_ns: int, log_ns: int,
              seq: int) -> list[SceneMessage]:
        """The scene at a SystemState's q, if it is the first state of a viewing period (on a
        grid of the states' send times, `sent_ns`, so that the rate is `rate_hz` on average
        whatever the states' period); [] otherwise."""
        if self._next_ns is not None and sent_ns < self._next_ns:
            return []
        self._next_ns = (sent_ns if self._next_ns is None else self._next_ns) + self.period_ns
        if self._next_ns <= sent_ns:  # after a pause in the states: a new grid from here
            self._next_ns = sent_ns + self.period_ns
        locals_ = local_transforms(self.g, np.asarray(q, dtype=float))
        tips = compose(self.g, locals_)[1]
        obj = object_frame(tips[:, :3, 3]) if self.held_object and len(tips) == 3 else None
        out = [SceneMessage(TRANSFORMS, log_ns, seq, self._transforms(locals_, obj, log_ns))]
        if self._robot_at is None or log_ns - self._robot_at >= ROBOT_EVERY_NS:
            self._robot_at = log_ns
            out.append(SceneMessage(ROBOT, log_ns, seq, self.robot(log_ns)))
        out.append(SceneMessage(CONTACT, log_ns, seq, self._contact(tips, obj, log_ns)))
        out.append(SceneMessage(TASK, log_ns, seq, self._task_entities(tips, log_ns)))
        return out

    # -- the channels' messages --

    def _transforms(self, locals_: np.ndarray, obj: np.ndarray | None, t_ns: int) -> bytes:
        t = _time(t_ns)
        transforms = [_transform(t, parent, child, T) for parent, child, T in zip(
            self._parents, self._names, locals_, strict=True)]
        transforms.append(_transform(t, self._names[self.g.flange], PALM, self.g.palm))
        transforms += [_transform(t, self._names[j], name, tool) for j, name, tool in zip(
            self.g.tip_parent, self._tips, self.g.tip_tool, strict=True)]
        if obj is not None:
            transforms.append(_transform(t, WORLD, OBJECT, obj))
        return _json({"transforms": transforms})

    def robot(self, t_ns: int) -> bytes:
        """The static entities (`_static_entities`) stamped `t_ns`."""
        t = _time(t_ns)
        for e in self._robot:
            e["timestamp"] = t
        return _json({"deletions": [], "entities": self._robot})

    def _static_entities(self) -> list[dict[str, Any]]:
        """Links, joints, palm, fingertips (each in its link's frame, following it), the
        surface."""
        g, t_ns = self.g, 0
        finger_joints = {j for f in g.fingers for j in f}
        entities = []
        for j in range(g.n):
            finger = j in finger_joints
            radius, color = (FINGER_RADIUS, FINGER_COLOR) if finger else (ARM_RADIUS, ARM_COLOR)
            d, a, alpha, _ = g.dh[j]
            # the link: from joint j's axis origin (constant in frame j: Rz turns about it)
            # to frame j's origin, then to each child's axis origin (the palm's for the flange)
            pieces = [cylinder(np.array([-a, -d * math.sin(alpha), -d * math.cos(alpha)]),
                               np.zeros(3), radius, color)]
            children = np.flatnonzero(g.parent == j)
            ends = [g.palm[:3, 3]] if j == g.flange else [g.pre[c][:3, 3] for c in children]
            pieces += [cylinder(np.zeros(3), e, radius, color) for e in ends]
            # the joints it carries: a short, wider cylinder along each child's axis
            for c in children:
                axis = g.pre[c]
                r = FINGER_RADIUS if c in finger_joints else ARM_RADIUS
                pieces.append(cylinder(axis[:3, 3] - 1.6 * r * axis[:3, 2],
                                       axis[:3, 3] + 1.6 * r * axis[:3, 2], 1.3 * r,
                                       JOINT_COLOR))
            entities.append(entity(f"link/{self._names[j]}", self._names[j], t_ns,
                                   cylinders=[p for p in pieces if p is not None]))
        roots = np.flatnonzero(g.parent < 0)
        entities.append(entity("base", WORLD, t_ns, cylinders=[
            c for r in roots if (c := cylinder(g.pre[r][:3, 3] - 0.1 * g.pre[r][:3, 2],
                                               g.pre[r][:3, 3], 2.5 * ARM_RADIUS,
                                               JOINT_COLOR)) is not None]))
        entities.append(entity("palm", PALM, t_ns, cubes=[cube(
            _pose((0.0, 0.0, -0.5 * PALM_SIZE[2])), PALM_SIZE, ARM_COLOR)]))
        entities += [entity(f"fingertip/{name}", name, t_ns,
                            spheres=[sphere((0.0, 0.0, 0.0), TIP_RADIUS, TIP_COLOR)])
                     for name in self._tips]
        if self.surface is not None:
            entities.append(self._surface(t_ns))
        return entities

    def _surface(self, t_ns: int) -> dict[str, Any]:
        """A thin plate on the plane's solid side, centred where the start posture's first
        fingertip projects onto it."""
        assert self.surface is not None
        n = np.asarray(self.surface.normal, dtype=float)
        p0 = np.asarray(self.surface.point, dtype=float)
        tip = forward(self.g, self.g.q0)[1][0, :3, 3]
        centre = tip - float(n @ (tip - p0)) * n - 0.5 * SURFACE_THICKNESS * n
        return entity("surface", WORLD, t_ns, frame_locked=False, cubes=[cube(
            _pose(centre, _aligning(_X, n)),
            (SURFACE_THICKNESS, SURFACE_SIZE, SURFACE_SIZE), SURFACE_COLOR)])

    def _contact(self, tips: np.ndarray, obj: np.ndarray | None, t_ns: int) -> bytes:
        arrows = [arrow(tips[k, :3, 3], FORCE_M_PER_N * f, MEASURED_COLOR, 0.006)
                  for k, f in enumerate(self._forces) if np.linalg.norm(f) >= MIN_FORCE_N]
        entities = [entity("force/measured", WORLD, t_ns, frame_locked=False, arrows=arrows)]
        cubes = []
        if obj is not None:  # the box's faces at the fingertips (fingers 1, 2 on +y, thumb -y)
            inside = (tips[:, :3, 3] - obj[:3, 3]) @ obj[:3, :3]
            top, bottom = 0.5 * (inside[0, 1] + inside[1, 1]), inside[2, 1]
            width = abs(inside[1, 0] - inside[0, 0]) + 2 * OBJECT_MARGIN
            thick = max(top - bottom - 2 * TIP_RADIUS, 1e-3)
            cubes.append(cube(_pose((0.0, 0.5 * (top + bottom), 0.0)),
                              (width, thick, OBJECT_DEPTH), OBJECT_COLOR))
        entities.append(entity("object", OBJECT, t_ns, cubes=cubes))
        return _json({"deletions": [], "entities": entities})

    def _task_entities(self, tips: np.ndarray, t_ns: int) -> bytes:
        lines, spheres, arrows = [], [], []
        task = self._task
        if task is not None and self._start is not None and task.kind == "line":
            u = np.asarray(task.direction, dtype=float)
            end = self._start + task.length_m * u / np.linalg.norm(u)
            lines.append(line([self._start, end], 0.004, PATH_COLOR))
        if self._x_d is not None:
            spheres.append(sphere(self._x_d, 0.006, PATH_COLOR))
        if task is not None and task.kind == "force" and len(task.normal) == 3:
            n = np.asarray(task.normal, dtype=float)
            arrows.append(arrow(tips[0, :3, 3], FORCE_M_PER_N * task.force_N * n / np.linalg.norm(
                n), DESIRED_COLOR, 0.004))
        return _json({"deletions": [], "entities": [entity(
            "desired", WORLD, t_ns, frame_locked=False, lines=lines, spheres=spheres,
            arrows=arrows)]})


def _transform(t: dict[str, int], parent: str, child: str, T: np.ndarray) -> dict[str, Any]:
    return {"timestamp": t, "parent_frame_id": parent, "child_frame_id": child,
            "translation": _vec(T[:3, 3]), "rotation": _orientation(quaternion(T[:3, :3]))}
