"""The force loop of sec. 4.5 (Fig. 4), with the integral action that settles on F_d.

Sign convention, used everywhere in this project: F is the contact force SENSED on the robot
(exerted by the environment on the fingertip / end effector), in the task frame. Pressing on
the report's surface at x = 1.05 gives F along -x.

K_F is a compliance (m/N): a model of the environment F = -k (x - x_s) gives the position
x = x_s - F / k, so the force error e_F = F_d - F displaces the motion reference by
-K_F e_F. With a proportional K_F alone (the report's Fig. 4) the steady force is
F_d + (x_d - x) / K_F, not F_d, so along the force-controlled rows the reference is driven by
the force error itself, proportional plus integral:

    z_{n+1} = z_n + T k_i e_F,n            x_ref = x_anchor - K_F (e_F + z)

Before contact (F = 0) the reference moves at K_F k_i |F_d| towards the surface; in contact the
loop gain is K_F k_env, so the discrete loop needs roughly K_F k_env (lambda T sigma^2) < 2 and
settles with time constant ~ 1 / (k_i K_F k_env). Anti-windup: the reference never leads the
measured task position by more than `lead_m` along a force row (the integral is clamped to it).
"""

from __future__ import annotations

import numpy as np


def force_reference(anchor: np.ndarray, x: np.ndarray, integral: np.ndarray, F_d: np.ndarray,
                    F: np.ndarray, axes: np.ndarray, K_F: float, ki: float, dt: float,
                    lead_m: float) -> tuple[np.ndarray, np.ndarray]:
    """(x_ref on the force rows, new integral z); rows outside `axes` are untouched zeros."""
    e_F = np.where(axes, F_d - F, 0.0)
    z = integral + dt * ki * e_F
    ref = anchor - K_F * (e_F + z)
    lo, hi = x - lead_m, x + lead_m
    clamped = np.clip(ref, lo, hi)
    # Back-calculate the integral so that it stops winding up while the reference is clamped.
    z = np.where(axes & (clamped != ref), (anchor - clamped) / K_F - e_F, z)
    return np.where(axes, clamped, anchor), np.where(axes, z, 0.0)
