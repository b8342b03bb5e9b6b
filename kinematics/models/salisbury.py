"""The Salisbury (Stanford/JPL) hand: three identical 3R fingers on a palm.

Geometry is THIS PROJECT'S CHOICE (no reachable source gives the link lengths or joint ranges;
the kinematic structure follows the literature's description of the hand):

- finger joint 1 (abduction) is perpendicular to joints 2 and 3 (flexion), which are parallel;
  DH rows (d, a, alpha): (0, 25.4 mm, +pi/2), (0, 50.8 mm, 0), (0, 38.1 mm, 0); the fingertip
  is the end of the third link;
- limits: abduction +-0.8 rad, flexion 1 in [-0.6, 1.8], flexion 2 in [0.15, 2.2] rad (never
  fully straight: a straight finger is a singularity); eq. 20 thresholds sit inside them;
  velocity limit 6 rad/s per joint (the quick, small part of the system); acceleration limits
  tau_max / I from the emulated plant's finger data (servo_emulator/plant.py: 0.6, 0.8, 0.5 N m
  over 8e-5, 6e-5, 2.5e-5 kg m^2): 7,500, 13,300, 20,000 rad/s^2, a velocity limit reached in
  under a millisecond (the finger is bound by its velocity and range, the arm by its
  acceleration);
- palm frame H: 60 mm beyond the Puma flange along its z axis, z_H = approach direction;
  fingers 1 and 2 side by side at (+-25 mm, +65 mm, 0) in H, curling towards -y_H; finger 3
  (the thumb) opposed at (0, -65 mm, 0), curling towards +y_H. Each finger points out of the
  palm (its link 1 along z_H at zero angles). The start posture (0, 0.3, 1.4) rad puts the
  fingertips 77 mm out of the palm, fingers at y = +12 mm and the thumb at y = -12 mm: an
  object about 24 mm thick, held away from finger singularities (sigma_min of the 9x9 hand
  Jacobian 0.016 at the start).
"""

from __future__ import annotations

import numpy as np

from .builder import JointTable, frame, translation

FINGER = JointTable(
    names=("abd", "flex1", "flex2"),
    dh=((0.0, 0.0254, np.pi / 2, 0.0),
        (0.0, 0.0508, 0.0, 0.0),
        (0.0, 0.0381, 0.0, 0.0)),
    qlim=((-0.8, 0.8), (-0.6, 1.8), (0.15, 2.2)),
    qdot_max=(6.0, 6.0, 6.0),
    q0=(0.0, 0.3, 1.4),
    qddot_max=(7500.0, 13300.0, 20000.0),
    threshold=((-0.5, 0.5), (-0.3, 1.5), (0.35, 1.9)),
)

PALM_OFFSET = translation(z=0.06)  # flange -> palm frame H

# Finger base frames in H: x0 = out of the palm (z_H), z0 = abduction axis.
FINGER_MOUNTS = (
    frame((0.025, 0.065, 0.0), x_axis=(0, 0, 1), y_axis=(-1, 0, 0)),
    frame((-0.025, 0.065, 0.0), x_axis=(0, 0, 1), y_axis=(-1, 0, 0)),
    frame((0.0, -0.065, 0.0), x_axis=(0, 0, 1), y_axis=(1, 0, 0)),
)
