"""Models built from the Salisbury hand: one finger, the hand, and the hand on the Puma."""

from __future__ import annotations

import numpy as np

from . import salisbury
from .base import Model, TaskKind, TaskLayout
from .builder import TreeBuilder
from .puma560 import PUMA560, WRIST

GRASP_TASK = ("ox", "oy", "oz", "orx", "ory", "orz", "d12", "d23", "d31")
GRASP_LAYOUT = TaskLayout(position=(0, 1, 2), orientation=(3, 4, 5), distance=(6, 7, 8))


def _fingers(b: TreeBuilder, count: int, parent: int, palm: np.ndarray) -> list[np.ndarray]:
    fingers = []
    for k in range(count):
        idx = b.chain(salisbury.FINGER, parent=parent, mount=palm @ salisbury.FINGER_MOUNTS[k],
                      prefix=f"f{k + 1}_")
        b.tip(int(idx[-1]))
        fingers.append(idx)
    return fingers


def build_finger() -> Model:
    b = TreeBuilder()
    (f,) = _fingers(b, 1, -1, np.eye(4))
    return Model(
        name="salisbury-finger",
        description="one Salisbury finger on a fixed palm; task = fingertip position (palm frame)",
        **b.arrays(), arm=f[:0], finger=f, fingers=(f,), kind=TaskKind.POINT,
        layout=TaskLayout(position=(0, 1, 2)), task_names=("x", "y", "z"))


def build_hand() -> Model:
    b = TreeBuilder()
    fingers = _fingers(b, 3, -1, np.eye(4))
    hand = np.concatenate(fingers)
    return Model(
        name="salisbury-hand",
        description="the three-finger hand on a fixed palm holding an object; task = object "
                    "pose and fingertip distances (palm frame)",
        **b.arrays(), arm=hand[:0], finger=hand, fingers=tuple(fingers), kind=TaskKind.GRASP,
        layout=GRASP_LAYOUT, task_names=GRASP_TASK)


def build_puma_finger() -> Model:
    b = TreeBuilder()
    arm = b.chain(PUMA560)
    (f,) = _fingers(b, 1, int(arm[-1]), salisbury.PALM_OFFSET)
    return Model(
        name="puma-finger",
        description="Puma 560 + one Salisbury finger (sec. 6); task = fingertip position",
        **b.arrays(), arm=arm, finger=f, fingers=(f,), wrist=arm[WRIST], kind=TaskKind.POINT,
        layout=TaskLayout(position=(0, 1, 2)), task_names=("x", "y", "z"))


def build_hand_arm() -> Model:
    b = TreeBuilder()
    arm = b.chain(PUMA560)
    fingers = _fingers(b, 3, int(arm[-1]), salisbury.PALM_OFFSET)
    hand = np.concatenate(fingers)
    return Model(
        name="hand-arm",
        description="Puma 560 + the whole hand holding an object (sec. 4.6); task = object "
                    "position, orientation, fingertip distances d12, d23, d31",
        **b.arrays(), arm=arm, finger=hand, fingers=tuple(fingers), wrist=arm[WRIST],
        kind=TaskKind.GRASP, layout=GRASP_LAYOUT, task_names=GRASP_TASK)
