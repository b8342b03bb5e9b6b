"""The [supervisor] section of the configuration: one table per board."""

from __future__ import annotations

from dataclasses import dataclass, field


def _positive(owner: str, **values: float) -> None:
    for name, value in values.items():
        if not value > 0:
            raise ValueError(f"{owner}.{name} must be > 0, got {value}")


@dataclass(frozen=True)
class ServoCommParams:
    """servo_comm: supervision of the controllers and the other boards."""

    state_timeout_s: float = 0.25  # a controller whose state is older than this is lost
    supervise_hz: float = 100.0  # the supervision loop (statuses, liveliness, commands)
    status_hz: float = 10.0  # sys/status, also on every change
    required: tuple[str, ...] = ("force_acq", "kinematics")  # boards the system needs
    reset_timeout_s: float = 5.0  # a reset not completed within this is given up (logged)
    jump_margin: float = 1.05  # allowance over qdot_max * dt for a set-point's jump
    startup_timeout_s: float = 120.0  # a required process not up within this: a fault

    def __post_init__(self) -> None:
        _positive("servo_comm", state_timeout_s=self.state_timeout_s,
                  supervise_hz=self.supervise_hz, status_hz=self.status_hz,
                  reset_timeout_s=self.reset_timeout_s, startup_timeout_s=self.startup_timeout_s)
        if self.jump_margin < 1.0:
            raise ValueError(f"servo_comm.jump_margin must be >= 1, got {self.jump_margin}")
        for role in self.required:
            if role not in ("force_acq", "kinematics"):
                raise ValueError(f"servo_comm.required: {role!r} is not a board "
                                 "(force_acq, kinematics)")


@dataclass(frozen=True)
class ForceAcqParams:
    """force_acq: tare, low-pass filter, contact detection, sensor faults."""

    cutoff_hz: float = 30.0  # first-order low-pass of the tared readings
    contact_N: float = 0.5  # contact when |F| rises above this (leaves below half of it)
    tare_samples: int = 100  # samples averaged by a tare
    # bit-identical readings in a row: frozen (0: never). A live sensor flickers by its noise
    # (2e-2 N, quantised far finer): 6 equal readings (a frozen stream: "no new sample for
    # more than 5 cycles") never happen by chance; a noise-free sensor needs 0 here
    frozen_samples: int = 6
    reflex_N: float = 18.0  # |F| of one sensor (tared, unfiltered) above this: safe hold

    def __post_init__(self) -> None:
        _positive("force_acq", cutoff_hz=self.cutoff_hz, contact_N=self.contact_N,
                  tare_samples=self.tare_samples, reflex_N=self.reflex_N)
        if self.frozen_samples < 0:
            raise ValueError(f"force_acq.frozen_samples must be >= 0, got "
                             f"{self.frozen_samples}")


@dataclass(frozen=True)
class KinematicsParams:
    """kinematics: the solver's loop."""

    # must divide the servo rate (1 / emulator.tick_s). 250 Hz: at 1 kHz the whole system
    # saturates a 2-core machine (docs/decisions.md); the report's LSI-11 ran at 36 Hz (28 ms)
    rate_hz: float = 250.0
    resume_s: float = 0.5  # after a reset, x_d's offset to the held position fades with this
    forces_max_age: int = 5  # cycles: filtered forces older than this are a fault (stale)

    def __post_init__(self) -> None:
        _positive("kinematics", rate_hz=self.rate_hz, resume_s=self.resume_s,
                  forces_max_age=self.forces_max_age)


@dataclass(frozen=True)
class SupervisorParams:
    servo_comm: ServoCommParams = field(default_factory=ServoCommParams)
    force_acq: ForceAcqParams = field(default_factory=ForceAcqParams)
    kinematics: KinematicsParams = field(default_factory=KinematicsParams)
