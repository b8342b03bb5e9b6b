"""Puma 560, standard DH (Corke's Robotics Toolbox for Python 1.5, models/DH/Puma560.py).

d1 = 0.6718 m includes the pedestal (the MATLAB toolbox uses d1 = 0). Velocity limits from
Corke 1996 (Table 2.21); the dynamics used by the emulated plant live with the emulator.
"""

from __future__ import annotations

import math

from .base import Model, TaskKind, TaskLayout
from .builder import JointTable, TreeBuilder

pi = math.pi
deg = pi / 180.0

PUMA560 = JointTable(
    names=("puma1", "puma2", "puma3", "puma4", "puma5", "puma6"),
    #    d        a       alpha  offset
    dh=((0.6718, 0.0, pi / 2, 0.0),
        (0.0, 0.4318, 0.0, 0.0),
        (0.15005, 0.0203, -pi / 2, 0.0),
        (0.4318, 0.0, pi / 2, 0.0),
        (0.0, 0.0, -pi / 2, 0.0),
        (0.0, 0.0, 0.0, 0.0)),
    qlim=((-160 * deg, 160 * deg), (-45 * deg, 225 * deg), (-225 * deg, 45 * deg),
          (-110 * deg, 170 * deg), (-100 * deg, 100 * deg), (-266 * deg, 266 * deg)),
    qdot_max=(1.92, 1.51, 2.40, 5.34, 5.09, 5.74),
    q0=(0.0, pi / 4, -pi, 0.0, pi / 4, 0.0),  # qn, well conditioned
)

# Named poses of the Robotics Toolbox model.
QZ = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
QR = (0.0, pi / 2, -pi / 2, 0.0, 0.0, 0.0)
QS = (0.0, 0.0, -pi / 2, 0.0, 0.0, 0.0)
QN = (0.0, pi / 4, -pi, 0.0, pi / 4, 0.0)


def build() -> Model:
    b = TreeBuilder()
    arm = b.chain(PUMA560)
    b.tip(int(arm[-1]))
    return Model(
        name="puma560",
        description="Puma 560 arm alone; task = flange position then orientation",
        **b.arrays(), arm=arm, finger=arm[:0], fingers=(), kind=TaskKind.POSE,
        layout=TaskLayout(position=(0, 1, 2), orientation=(3, 4, 5)),
        task_names=("x", "y", "z", "rx", "ry", "rz"))
