"""One Unimation controller: its state machine, set-point handling, interpolation, watchdog.

Pure and tick-driven (no I/O, no clock): the emulator calls `accept_setpoint` for each
decoded set-point and `command` for each command as they arrive, then `tick` once per servo
tick; `tick` returns the position and velocity commands the joints' PD laws track. The rules
are protocol/SPEC.md's "Controller state machine" and "Reset handshake":

- INIT -> READY after the first tick, holding the measured position hold_q;
- READY -> RUNNING on the first accepted set-point, which must equal hold_q within
  `resume_counts` encoder counts per joint (bumpless start, also after a reset);
- set-points are applied in strictly increasing seq per sender epoch (a newer epoch restarts
  the sequence; an older epoch is stale); a set-point older than `max_age_s` (its origin_ns
  is the time this hardware sampled the state it was computed from: the controller's own
  clock, so the check holds across hosts) is stale too (real time only: in lockstep a tick
  takes what wall time the test takes); stale and duplicate ones are never applied, NaN/Inf
  never reach here (the decoder refuses them) and limits are checked again: positions inside
  the joint limits, velocity feed-forward and the jump from the previous set-point within the
  velocity limits (a `jump_margin` covers interpolation rounding);
- the newest set-point is reached by linear interpolation over one set-point period; after
  it, until the next one, the command extrapolates the last set-point's velocity;
- watchdog: `watchdog_ticks` ticks after the last accepted set-point without a new one, the
  controller latches fault "watchdog" and enters SAFE_HOLD; "estop" does the same at once;
- SAFE_HOLD: the command velocity decelerates at no more than `decel_limit` per joint to zero,
  then, once the measured speed is below 0.01 rad/s on every joint (standstill, measured over
  20 ticks so that encoder quantisation does not mask it), the
  measured position is held, powered; set-points are refused until a reset, which is accepted
  only at standstill and moves to READY with hold_q = the measured position.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

MODES = ("INIT", "READY", "RUNNING", "SAFE_HOLD")
STANDSTILL_RAD_S = 0.01
STANDSTILL_WINDOW = 20  # ticks: the speed check spans them (one encoder count per tick would
# read 0.02 rad/s on the Puma; over 20 ticks two counts read 2e-3 rad/s)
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
class ControllerConfig:
    name: str
    qlim: np.ndarray  # (2, n) rad
    qdot_max: np.ndarray  # (n,) rad/s
    resolution: np.ndarray  # (n,) rad per encoder count
    decel_limit: np.ndarray  # (n,) rad/s^2 in SAFE_HOLD
    tick_s: float = 1e-3
    setpoint_period_s: float = 1e-3
    watchdog_s: float = 0.02
    resume_counts: float = 2.0
    jump_margin: float = 1.05
    max_age_s: float = 0.02  # a set-point computed from an older state is stale; 0: no check

    def __post_init__(self) -> None:
        n = len(self.qdot_max)
        for name, shape in (("qlim", (2, n)), ("resolution", (n,)), ("decel_limit", (n,))):
            if np.shape(getattr(self, name)) != shape:
                raise ValueError(f"controller {self.name}: {name} must have shape {shape}")
        check_timing(f"controller {self.name}", self.tick_s, self.setpoint_period_s,
                     self.watchdog_s, self.max_age_s)
        if np.any(np.asarray(self.decel_limit) <= 0):
            raise ValueError(f"controller {self.name}: decel_limit must be > 0")

    @property
    def n(self) -> int:
        return len(self.qdot_max)

    @property
    def period_ticks(self) -> int:
        return round(self.setpoint_period_s / self.tick_s)

    @property
    def watchdog_ticks(self) -> int:
        return round(self.watchdog_s / self.tick_s)


@dataclass
class Counters:
    received: int = 0
    applied: int = 0
    rejected_stale: int = 0
    rejected_invalid: int = 0
    rejected_limits: int = 0
    rejected_mode: int = 0
    missed_periods: int = 0


@dataclass
class _Segment:
    """The interpolation towards the newest set-point."""

    start: np.ndarray
    goal: np.ndarray
    velocity_ff: np.ndarray
    start_tick: int


@dataclass
class Controller:
    config: ControllerConfig
    mode: str = "INIT"
    fault: str = "none"
    tick_count: int = 0
    counters: Counters = field(default_factory=Counters)
    hold_q: np.ndarray = field(init=False)
    q_cmd: np.ndarray = field(init=False)
    qdot_cmd: np.ndarray = field(init=False)
    standstill: bool = False
    last_seq: int = 0
    last_epoch: int = -1
    last_setpoint_tick: int = 0
    last_setpoint_q: np.ndarray | None = None
    last_origin_ns: int = 0
    last_rx_ns: int = 0
    fault_tick: int = 0  # the tick the fault latched at (0: none)
    changed: bool = True  # the status changed since the last `take_changed`
    _segment: _Segment | None = None

    def __post_init__(self) -> None:
        n = self.config.n
        self.hold_q = np.zeros(n)
        self.q_cmd = np.zeros(n)
        self.qdot_cmd = np.zeros(n)
        self._history = np.zeros((STANDSTILL_WINDOW, n))
        self._max_age_ns = round(self.config.max_age_s * 1e9)

    # ---------------------------------------------------------------- inputs

    def accept_setpoint(self, sp: dict, rx_ns: int) -> str:
        """Take one decoded set-point; returns 'applied' or the counter it was counted in."""
        c = self.counters
        c.received += 1
        epoch, seq = int(sp["epoch"]), int(sp["seq"])
        if epoch < self.last_epoch or (epoch == self.last_epoch and seq <= self.last_seq) or (
                self._max_age_ns and rx_ns - int(sp["origin_ns"]) > self._max_age_ns):
            c.rejected_stale += 1
            return "rejected_stale"
        q, qdot = np.asarray(sp["q"], dtype=float), np.asarray(sp["qdot"], dtype=float)
        if q.shape != (self.config.n,) or qdot.shape != (self.config.n,) or not (
                np.all(np.isfinite(q)) and np.all(np.isfinite(qdot))):
            c.rejected_invalid += 1
            return "rejected_invalid"
        if self.mode not in ("READY", "RUNNING"):
            c.rejected_mode += 1
            return "rejected_mode"
        if self.mode == "READY" and np.any(
                np.abs(q - self.hold_q) > self.config.resume_counts * self.config.resolution):
            c.rejected_mode += 1
            return "rejected_mode"
        if not self._within_limits(q, qdot):
            c.rejected_limits += 1
            return "rejected_limits"
        self.last_epoch, self.last_seq = epoch, seq
        self.last_setpoint_tick = self.tick_count
        self.last_setpoint_q = q
        self.last_origin_ns, self.last_rx_ns = int(sp["origin_ns"]), rx_ns
        self._segment = _Segment(start=self.q_cmd.copy(), goal=q, velocity_ff=qdot,
                                 start_tick=self.tick_count)
        if self.mode == "READY":
            self._set_mode("RUNNING")
        c.applied += 1
        return "applied"

    def _within_limits(self, q: np.ndarray, qdot: np.ndarray) -> bool:
        cfg = self.config
        if np.any(q < cfg.qlim[0]) or np.any(q > cfg.qlim[1]):
            return False
        if np.any(np.abs(qdot) > cfg.qdot_max):
            return False
        previous = self.hold_q if self.last_setpoint_q is None or self.mode == "READY" \
            else self.last_setpoint_q
        ticks = max(self.tick_count - self.last_setpoint_tick, cfg.period_ticks) \
            if self.mode == "RUNNING" else cfg.period_ticks
        step_max = cfg.qdot_max * ticks * cfg.tick_s * cfg.jump_margin
        return bool(np.all(np.abs(q - previous) <= step_max))

    def command(self, name: str, q_meas: np.ndarray) -> bool:
        """An explicit command; returns whether it was accepted."""
        if name == "estop":
            self._trip("estop")
            return True
        if name == "reset" and self.mode == "SAFE_HOLD" and self.standstill:
            self.hold_q = self._inside(q_meas)
            self.q_cmd = self.hold_q.copy()
            self.qdot_cmd[:] = 0.0
            self.fault = "none"
            self.fault_tick = 0
            self.last_setpoint_q = None
            self._segment = None
            self._set_mode("READY")
            return True
        return False

    # ---------------------------------------------------------------- the servo tick

    def tick(self, q_meas: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Advance one servo tick; returns (q_cmd, qdot_cmd) for the PD laws."""
        cfg = self.config
        self._history[self.tick_count % STANDSTILL_WINDOW] = q_meas
        if self.mode == "INIT":
            self.hold_q = self._inside(q_meas)
            self.q_cmd = self.hold_q.copy()
            self._set_mode("READY")
        elif self.mode == "READY":
            self.q_cmd = self.hold_q.copy()
            self.qdot_cmd[:] = 0.0
        elif self.mode == "RUNNING":
            since = self.tick_count - self.last_setpoint_tick
            if since >= cfg.watchdog_ticks:
                self._trip("watchdog")
            else:
                if since >= cfg.period_ticks and since % cfg.period_ticks == 0:
                    self.counters.missed_periods += 1
                self._follow()
        if self.mode == "SAFE_HOLD":
            self._decelerate(q_meas)
        self.tick_count += 1
        return self.q_cmd, self.qdot_cmd

    def _follow(self) -> None:
        seg, cfg = self._segment, self.config
        assert seg is not None
        i = self.tick_count - seg.start_tick + 1  # this tick's command is i ticks along
        if i <= cfg.period_ticks:
            rate = (seg.goal - seg.start) / (cfg.period_ticks * cfg.tick_s)
            self.q_cmd = seg.start + rate * (i * cfg.tick_s)
            self.qdot_cmd = rate
        else:  # missed set-point: extrapolate the last set-point's velocity
            self.qdot_cmd = seg.velocity_ff.copy()
            self.q_cmd = self.q_cmd + seg.velocity_ff * cfg.tick_s

    def _trip(self, fault: str) -> None:
        if self.mode == "SAFE_HOLD":
            return
        self.fault = fault
        self.fault_tick = self.tick_count
        self.standstill = False
        self._segment = None
        self._set_mode("SAFE_HOLD")

    def measured_speed(self) -> np.ndarray:
        """|q_meas| rate over the last STANDSTILL_WINDOW ticks (quantisation-robust)."""
        w = min(self.tick_count + 1, STANDSTILL_WINDOW) - 1
        if w < 1:
            return np.full(self.config.n, np.inf)
        now = self._history[self.tick_count % STANDSTILL_WINDOW]
        then = self._history[(self.tick_count - w) % STANDSTILL_WINDOW]
        return np.abs(now - then) / (w * self.config.tick_s)

    def _decelerate(self, q_meas: np.ndarray) -> None:
        cfg = self.config
        if not self.standstill:
            dv = cfg.decel_limit * cfg.tick_s
            v = self.qdot_cmd
            self.qdot_cmd = np.sign(v) * np.maximum(np.abs(v) - dv, 0.0)
            self.q_cmd = np.clip(self.q_cmd + self.qdot_cmd * cfg.tick_s, cfg.qlim[0],
                                 cfg.qlim[1])
            if not np.any(self.qdot_cmd) and np.all(self.measured_speed() < STANDSTILL_RAD_S):
                self.standstill = True
                self.hold_q = self._inside(q_meas)
                self.q_cmd = self.hold_q.copy()
                self.changed = True
        else:
            self.q_cmd = self.hold_q.copy()
            self.qdot_cmd[:] = 0.0

    def _inside(self, q_meas: np.ndarray) -> np.ndarray:
        """The measured position as a position to hold: inside the joint limits (braking ends
        at a limit, and its encoder count may read just beyond it; a held position outside
        would make the bumpless first set-point, = hold_q, one the limits refuse)."""
        return np.clip(q_meas, self.config.qlim[0], self.config.qlim[1])

    def _set_mode(self, mode: str) -> None:
        self.mode = mode
        self.changed = True

    def take_changed(self) -> bool:
        changed, self.changed = self.changed, False
        return changed
