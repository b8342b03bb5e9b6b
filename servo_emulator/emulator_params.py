"""The [emulator] section of the configuration: data, no numba.

`handarm.config` builds a Config from it without compiling the plant; `hardware.py` turns it
into the controllers, the plant, the world and the sensors.
"""

from __future__ import annotations

from dataclasses import dataclass, field

WATCHDOG_MIN_S, WATCHDOG_MAX_S = 0.002, 0.2


def check_timing(owner: str, tick_s: float, setpoint_period_s: float, watchdog_s: float,
                 max_age_s: float) -> None:
    """ValueError naming `owner` unless the timing can work: a whole number of ticks per
    set-point period, a watchdog of 2-200 ms (never off) and of at least two periods."""
    if not tick_s > 0:
        raise ValueError(f"{owner}: tick_s must be > 0")
    period_ticks = round(setpoint_period_s / tick_s)
    if period_ticks < 1 or abs(period_ticks * tick_s - setpoint_period_s) > 1e-9:
        raise ValueError(f"{owner}: setpoint_period_s must be a whole number of servo ticks "
                         f"({tick_s * 1e3:g} ms)")
    if not WATCHDOG_MIN_S - 1e-12 <= watchdog_s <= WATCHDOG_MAX_S + 1e-12:
        raise ValueError(f"{owner}: watchdog_s must be within 2-200 ms (it can never be off), "
                         f"got {watchdog_s * 1e3:g} ms")
    if round(watchdog_s / tick_s) < 2 * period_ticks:
        raise ValueError(f"{owner}: the watchdog must be at least two set-point periods "
                         f"({2 * setpoint_period_s * 1e3:g} ms)")
    if max_age_s < 0:
        raise ValueError(f"{owner}: max_age_s must be >= 0")


@dataclass(frozen=True)
class HeldObject:
    stiffness: float = 2000.0  # N/m
    thickness: float | None = None  # m; None: from the start posture and grip_N
    grip_N: float = 2.0  # squeeze per finger at the start posture

    def __post_init__(self) -> None:
        if not self.stiffness > 0:
            raise ValueError(f"object stiffness must be > 0, got {self.stiffness}")
        if self.thickness is not None and not self.thickness > 0:
            raise ValueError(f"object thickness must be > 0, got {self.thickness}")
        if not self.grip_N >= 0:
            raise ValueError(f"object grip_N must be >= 0, got {self.grip_N}")


@dataclass(frozen=True)
class SensorParams:
    rate_hz: float = 1000.0
    noise_N: float = 0.02  # standard deviation per axis
    bias_N: tuple[float, float, float] = (0.0, 0.0, 0.0)
    saturation_N: float = 20.0
    palm_saturation_N: float = 50.0
    seed: int = 0

    def __post_init__(self) -> None:
        if not self.rate_hz > 0:
            raise ValueError(f"sensor rate_hz must be > 0, got {self.rate_hz}")
        if not self.noise_N >= 0:
            raise ValueError(f"sensor noise_N must be >= 0, got {self.noise_N}")
        if not (self.saturation_N > 0 and self.palm_saturation_N > 0):
            raise ValueError("sensor saturation must be > 0")


@dataclass(frozen=True)
class EmulatorParams:
    """The [emulator] section of the configuration."""

    tick_s: float = 1e-3  # servo period (1 kHz, the Unimation joint processors)
    setpoint_period_s: float = 1e-3  # 0.028 reproduces the original LSI-11 period
    watchdog_s: float = 0.02  # command timeout, 2-200 ms, never off
    setpoint_max_age_s: float = 0.02  # an older set-point is stale (real time); 0: no check
    arm_decel_rad_s2: float = 4.0  # SAFE_HOLD deceleration limit, Puma joints
    hand_decel_rad_s2: float = 40.0  # SAFE_HOLD deceleration limit, hand joints
    substeps: int = 10
    gravity_compensation: bool = True
    plane_contact: bool = True  # the [world.plane] surface
    held_object: bool = True
    object: HeldObject = field(default_factory=HeldObject)
    sensors: SensorParams = field(default_factory=SensorParams)
    start: tuple[float, ...] = ()  # 15 joint positions; empty: the hand-arm model's q0
    status_hz: float = 10.0

    def __post_init__(self) -> None:
        if self.substeps < 1:
            raise ValueError(f"substeps must be >= 1, got {self.substeps}")
        if self.start and len(self.start) != 15:
            raise ValueError(f"start must list 15 joint positions, got {len(self.start)}")
        if not self.status_hz > 0:
            raise ValueError(f"status_hz must be > 0, got {self.status_hz}")
        for name in ("arm_decel_rad_s2", "hand_decel_rad_s2"):
            if not getattr(self, name) > 0:
                raise ValueError(f"{name} must be > 0, got {getattr(self, name)}")
        check_timing("emulator", self.tick_s, self.setpoint_period_s, self.watchdog_s,
                     self.setpoint_max_age_s)
