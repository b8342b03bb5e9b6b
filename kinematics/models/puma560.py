"""Puma 560, standard DH (Corke's Robotics Toolbox for Python 1.5, models/DH/Puma560.py).

d1 = 0.6718 m includes the pedestal (the MATLAB toolbox uses d1 = 0). Velocity limits from
Corke 1996 (Table 2.21); the dynamics used by the emulated plant live with the emulator.

Acceleration limits [derived] from the same data as the emulated plant
(servo_emulator/plant.py): (tau_max - the worst gravity torque over the joint ranges) / I, with
tau_max from Armstrong, Khatib & Burdick 1986 (97.6, 186.4, 89.4, 24.2, 20.1, 21.3 N m), I the
joint-space inertia diagonal at qn, armature included (3.66, 4.41, 0.938, 0.193, 0.171, 0.194
kg m^2), gravity 46.0 N m on joint 2 and 8.8 N m on joint 3 (the wrist's is below 1 % of its
tau_max): 26.7, 31.8, 85.9, 125, 118, 110 rad/s^2. Joint 1 takes 72 ms to reach its velocity
limit, the wrist 43-52 ms.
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
    qddot_max=(26.7, 31.8, 85.9, 125.0, 118.0, 110.0),
)
WRIST = slice(3, 6)  # joints 4-6, the spherical wrist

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
        **b.arrays(), arm=arm, finger=arm[:0], fingers=(), wrist=arm[WRIST], kind=TaskKind.POSE,
        layout=TaskLayout(position=(0, 1, 2), orientation=(3, 4, 5)),
        task_names=("x", "y", "z", "rx", "ry", "rz"))
