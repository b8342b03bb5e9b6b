"""The solver's gains (the [solver] section of the configuration): data, no numba.

`handarm.config` builds a Config from it without compiling anything: a command that only reads
or sends a configuration (`handarm ctl`) starts without numba.
"""

from __future__ import annotations

from dataclasses import dataclass

from . import gains

LAMBDA_MODES = ("fixed", "feedforward", "adaptive")
# Which joints are "the arm" and which "the hand" for P_F, P_P, P_H and the alpha gains
# (`solver.partitioned`): the model's own split, or the Puma's wrist (joints 4-6) with the hand
# (sec. 7: "the arm would have only the responsibility to position the hand").
PARTITIONS = ("standard", "wrist-in-hand")
# The adaptive gain as a joint-space matrix, qdot_A = lambda_n Lambda_n J^T K_E e (sec. 7,
# `solver._adaptive_gain_matrix`): scalar (eq. 10-11, Lambda = S), diagonal (Lambda_n the
# inverse diagonal of J^T K_E J), full (Lambda_n = (J^T K_E J + delta^2 I)^-1).
LAMBDA_MATRICES = ("scalar", "diagonal", "full")


@dataclass(frozen=True)
class SolverParams:
    """Every gain of the algorithm. Units: SI, rad; rates in 1/s."""

    dt: float = 1e-3  # T, the step period (s)
    lambda_mode: str = "adaptive"  # fixed (eq. 9) | feedforward (eq. 8) | adaptive (eq. 11)
    lam: float = 50.0  # lambda for fixed / feedforward (1/s, with K_E = 1)
    ff_eps: float = 1e-8  # regulariser of eq. 8's denominator
    K_E: float = 1.0  # task stiffness K_E on position and distance rows
    orientation_length_m: float = 0.1  # orientation rows weigh K_E l^2: 1 rad ~ l metres
    S: tuple[float, ...] | None = None  # eq. 11's diagonal S_n (None = identity)
    lambda_matrix: str = "scalar"  # scalar | diagonal | full (LAMBDA_MATRICES), adaptive only
    lambda_damping: float = 0.01  # delta of the full matrix (K_E^1/2 J's units, m/rad)
    # basic | finger-first | finger-first-dynamic | arm-only | finger-only
    behaviour: str = "finger-first"
    partition: str = "standard"  # standard | wrist-in-hand (PARTITIONS)
    e_max: float = 2e-3  # eq. 20 |e|_max (m, motion rows)
    mu: float = 1.0  # eq. 20 weight of dq
    nu: float = 500.0  # eq. 20 weight of de (1/m)
    beta: float = 1.0  # eq. 21
    gamma: float = 1.0  # eq. 22
    posture_gain: float = 3.0  # K of eq. 19 (1/s)
    handover_time_s: float = 0.15  # latch rule, gains.py
    velocity_margin: float = 0.8  # rho of finger-first-dynamic: the finger's velocity share
    sigma_threshold: float = 5e-3  # damp J^+ only below this singular value
    damping_max: float = 1e-2  # damping at sigma = 0
    velocity_limits: bool = True  # scale the whole step to respect qdot_max
    stuck_ratio: float = 1e-3
    stuck_error_m: float = 1e-4
    escape_speed: float = 0.2  # rad/s
    K_F: float = 2e-5  # force compliance (m/N)
    force_ki: float = 250.0  # integral rate of the force loop (1/s)
    force_lead_m: float = 5e-3  # anti-windup: max lead of the force reference (m)
    step_cap: float = 1.0  # cap of the adaptive gain, x 1 / (T sigma_max^2); 0 = off

    def __post_init__(self) -> None:
        if self.lambda_mode not in LAMBDA_MODES:
            raise ValueError(f"lambda_mode must be one of {LAMBDA_MODES}, got "
                             f"{self.lambda_mode!r}")
        if self.lambda_matrix not in LAMBDA_MATRICES:
            raise ValueError(f"lambda_matrix must be one of {LAMBDA_MATRICES}, got "
                             f"{self.lambda_matrix!r}")
        if self.lambda_matrix != "scalar" and self.lambda_mode != "adaptive":
            raise ValueError(f"lambda_matrix {self.lambda_matrix} needs lambda_mode adaptive "
                             f"(the matrix is shaped within its step bound), got "
                             f"{self.lambda_mode!r}")
        if self.lambda_matrix != "scalar" and self.S is not None:
            raise ValueError(f"lambda_matrix {self.lambda_matrix} sets the joint weighting "
                             "itself: leave S unset")
        if self.partition not in PARTITIONS:
            raise ValueError(f"partition must be one of {PARTITIONS}, got {self.partition!r}")
        for name in ("dt", "handover_time_s", "sigma_threshold", "e_max", "K_F", "K_E",
                     "orientation_length_m", "lambda_damping"):
            if not getattr(self, name) > 0:
                raise ValueError(f"{name} must be > 0, got {getattr(self, name)}")
        for name in ("lam", "ff_eps", "mu", "nu", "beta", "gamma", "posture_gain",
                     "damping_max", "stuck_ratio", "stuck_error_m", "escape_speed",
                     "force_ki", "force_lead_m"):
            if not getattr(self, name) >= 0:
                raise ValueError(f"{name} must be >= 0, got {getattr(self, name)}")
        if not 0.0 < self.velocity_margin <= 1.0:
            raise ValueError(f"velocity_margin must be in (0, 1], got {self.velocity_margin}")
        gains.policy(self.behaviour)
