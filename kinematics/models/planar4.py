"""The planar 4-DOF manipulator of Fig. 5: a 2-link arm carrying a 2-link finger.

Link lengths, limits and start posture are this project's choice (the report gives none),
picked so that, as in the report's force task, the surface at x = 1.05 m is out of the
finger's reach from the start posture: with the arm still, no finger posture inside the
limits puts the end effector beyond x = 0.9 m; it starts at x = 0.85 m
(tests/unit/test_models.py checks it). Acceleration limits are a choice too, in the Puma's
proportions: the arm reaches its velocity limit in 0.1 s (10 rad/s^2), the finger in 20 ms
(200 rad/s^2).
"""

from __future__ import annotations

from .base import Model, TaskKind, TaskLayout
from .builder import JointTable, TreeBuilder

ARM = JointTable(
    names=("j1", "j2"),
    dh=((0.0, 0.5, 0.0, 0.0), (0.0, 0.4, 0.0, 0.0)),
    qlim=((-2.8, 2.8), (-2.6, 2.6)),
    qdot_max=(1.0, 1.0),
    q0=(0.6, -1.6),
    qddot_max=(10.0, 10.0),
)

FINGER = JointTable(
    names=("j3", "j4"),
    dh=((0.0, 0.15, 0.0, 0.0), (0.0, 0.1, 0.0, 0.0)),
    qlim=((-1.6, 1.6), (0.15, 2.4)),
    qdot_max=(4.0, 4.0),
    q0=(0.4, 0.9),
    qddot_max=(200.0, 200.0),
    threshold=((-1.0, 1.0), (0.4, 2.0)),
)


def build() -> Model:
    b = TreeBuilder()
    arm = b.chain(ARM)
    finger = b.chain(FINGER, parent=int(arm[-1]))
    b.tip(int(finger[-1]))
    return Model(
        name="planar4",
        description="Fig. 5: planar 2-link arm carrying a 2-link finger; task = (x, y)",
        **b.arrays(), arm=arm, finger=finger, fingers=(finger,), kind=TaskKind.POINT,
        layout=TaskLayout(position=(0, 1)), task_names=("x", "y"))
