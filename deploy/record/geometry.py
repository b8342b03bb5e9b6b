"""The hand-arm's geometry as plain data and its forward kinematics in numpy, for the processes
that draw the robot but load no numba (the recorder, `handarm view`: tests/unit/test_layout.py).

The data is kinematics/models' 15-joint hand-arm model (the Puma 560 carrying the Salisbury
hand) written into hand_arm.json by

    python -m handarm.deploy.record.geometry > deploy/record/hand_arm.json

(tests/unit/test_scene.py fails when the file differs from the model). The kinematic
conventions are kinematics/tree.py's: standard DH, joint j turns about the z axis of its axis
frame (its parent's frame times its constant `pre` transform); frame j is the axis frame
times Rz(q_j + offset_j) Tz(d_j) Tx(a_j) Rx(alpha_j); a task point is its joint's frame times
its tool transform.
"""

from __future__ import annotations

import json
import sys
from dataclasses import dataclass
from functools import cache
from pathlib import Path
from typing import Any

import numpy as np

PATH = Path(__file__).with_name("hand_arm.json")
MODEL = "hand-arm"


@dataclass(frozen=True, eq=False)
class Geometry:
    """One model's tree: what `forward` needs, and what the scene draws (arm, fingers, palm)."""

    name: str
    joint_names: tuple[str, ...]
    dh: np.ndarray  # (n, 4): d, a, alpha, offset
    parent: np.ndarray  # (n,) -1: the base
    pre: np.ndarray  # (n, 4, 4)
    tip_parent: np.ndarray  # (K,)
    tip_tool: np.ndarray  # (K, 4, 4)
    q0: np.ndarray  # (n,)
    arm: tuple[int, ...]
    fingers: tuple[tuple[int, ...], ...]
    palm: np.ndarray  # (4, 4) the palm frame in the arm's last joint frame (the flange)

    @property
    def n(self) -> int:
        return len(self.joint_names)

    @property
    def flange(self) -> int:
        return self.arm[-1]


def describe(model: Any, palm: np.ndarray) -> dict[str, Any]:
    """A kinematics Model's tree (and its palm frame) as JSON-ready data."""
    return {"name": model.name, "joint_names": list(model.joint_names),
            "dh": model.dh.tolist(), "parent": model.parent.tolist(), "pre": model.pre.tolist(),
            "tip_parent": model.tip_parent.tolist(), "tip_tool": model.tip_tool.tolist(),
            "q0": model.q0.tolist(), "arm": model.arm.tolist(),
            "fingers": [f.tolist() for f in model.fingers], "palm": np.asarray(palm).tolist()}


def from_data(data: dict[str, Any]) -> Geometry:
    n = len(data["joint_names"])
    g = Geometry(name=data["name"], joint_names=tuple(data["joint_names"]),
                 dh=np.array(data["dh"], dtype=float).reshape(n, 4),
                 parent=np.array(data["parent"], dtype=np.int64),
                 pre=np.array(data["pre"], dtype=float).reshape(n, 4, 4),
                 tip_parent=np.array(data["tip_parent"], dtype=np.int64),
                 tip_tool=np.array(data["tip_tool"], dtype=float).reshape(-1, 4, 4),
                 q0=np.array(data["q0"], dtype=float), arm=tuple(data["arm"]),
                 fingers=tuple(tuple(f) for f in data["fingers"]),
                 palm=np.array(data["palm"], dtype=float).reshape(4, 4))
    if np.any(g.parent >= np.arange(n)):
        raise ValueError(f"geometry {g.name}: a joint must come after its parent")
    return g


@cache
def hand_arm() -> Geometry:
    """The hand-arm model's geometry (hand_arm.json)."""
    return from_data(json.loads(PATH.read_text(encoding="utf-8")))


def local_transforms(g: Geometry, q: np.ndarray) -> np.ndarray:
    """(n, 4, 4): each joint's frame in its parent's frame (the base's for a root joint):
    pre_j Rz(q_j + offset_j) Tz(d_j) Tx(a_j) Rx(alpha_j), every joint in one batch."""
    q = np.asarray(q, dtype=float)
    if q.shape != (g.n,):
        raise ValueError(f"geometry {g.name}: q has shape {q.shape}, expected ({g.n},)")
    d, a, alpha = g.dh[:, 0], g.dh[:, 1], g.dh[:, 2]
    theta = q + g.dh[:, 3]
    ct, st, ca, sa = np.cos(theta), np.sin(theta), np.cos(alpha), np.sin(alpha)
    D = np.zeros((g.n, 4, 4))
    D[:, 0, 0], D[:, 0, 1], D[:, 0, 2], D[:, 0, 3] = ct, -st * ca, st * sa, a * ct
    D[:, 1, 0], D[:, 1, 1], D[:, 1, 2], D[:, 1, 3] = st, ct * ca, -ct * sa, a * st
    D[:, 2, 1], D[:, 2, 2], D[:, 2, 3] = sa, ca, d
    D[:, 3, 3] = 1.0
    return g.pre @ D


def forward(g: Geometry, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(frames (n, 4, 4), tips (K, 4, 4)) in the base frame at q."""
    return compose(g, local_transforms(g, q))


def compose(g: Geometry, local: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """`forward` from the local transforms (`local_transforms`)."""
    frames = local.copy()
    for j in range(g.n):
        if g.parent[j] >= 0:
            frames[j] = frames[g.parent[j]] @ frames[j]
    return frames, frames[g.tip_parent] @ g.tip_tool


def main() -> int:
    """hand_arm.json from the kinematics model (this command loads numba; its readers don't)."""
    from handarm.kinematics import models
    from handarm.kinematics.models.salisbury import PALM_OFFSET

    json.dump(describe(models.get(MODEL), PALM_OFFSET), sys.stdout)
    sys.stdout.write("\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
