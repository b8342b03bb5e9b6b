"""One Unimation controller: its state machine, set-point handling, interpolation, watchdog.

Pure and tick-driven (no I/O, no clock): the emulator calls `accept_setpoint` for each
decoded set-point and `command` for each command as they arrive, then `tick` once per servo
tick; `tick` returns the position and velocity commands the joints' PD laws track. The rules
are protocol/SPEC.md's "Controller state machine" and "Reset handshake":

- INIT -> READY after the first tick, holding the measured position hold_q;
- READY -> RUNNING on the first accepted set-point, which must equal hold_q within
  `resume_counts` encoder counts per joint (bumpless start, also after a reset);
- set-points have one owner, a (sender, epoch): the reset names it (the ControllerCommand's
  own sender and epoch), and after INIT the first set-point applied in READY does; a set-point
  of any other sender or epoch is refused (`rejected_foreign`), never adopted. The owner's are
  applied in strictly increasing seq; a set-point older than `max_age_s` (its origin_ns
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
- the joints' integrators (plant.py, "Servo law") act only in READY and RUNNING: INIT and
  SAFE_HOLD clear them, so a reset starts from the PD alone at the measured position;
- SAFE_HOLD: the command velocity decelerates at no more than `decel_limit` per joint to zero,
  then, once the measured speed is below 0.01 rad/s on every joint (standstill, measured over
  20 ticks so that encoder quantisation does not mask it), the
  measured position is held, powered; set-points are refused until a reset, which is accepted
  only at standstill and moves to READY with hold_q = the measured position.

The servo tick is compiled (`servo_tick`, numba): the controller's numeric state lives in arrays
(`ServoData`: the commands, the held position, the segment towards the newest set-point, the
encoder history, and the mode, tick and latches as integers), which controllers may share side
by side (the emulated hardware's three do: its compiled tick reads their commands at once).
The Python object keeps what is event-driven: set-points and commands as they arrive, the
sender's sequence, the counters and the change flag, which the tick reports as events.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numba import njit

from .emulator_params import check_timing

MODES = ("INIT", "READY", "RUNNING", "SAFE_HOLD")
INIT, READY, RUNNING, SAFE_HOLD = range(4)
FAULTS = ("none", "watchdog", "estop")
NO_FAULT, WATCHDOG, ESTOP = range(3)
STANDSTILL_RAD_S = 0.01
STANDSTILL_WINDOW = 20  # ticks: the speed check spans them (one encoder count per tick would
# read 0.02 rad/s on the Puma; over 20 ticks two counts read 2e-3 rad/s)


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
    rejected_foreign: int = 0
    rejected_invalid: int = 0
    rejected_limits: int = 0
    rejected_mode: int = 0
    missed_periods: int = 0


# Rows of ServoData.cmd: the command the joints' servo laws track, the held position, the
# segment towards the newest set-point (its start: the command when it came; goal; velocity),
# and the joint processors' integrator (plant.pd_kernel's state, N m) with its enable (1.0 in
# READY and RUNNING, 0.0 otherwise: the law clears the integrator).
Q_CMD, QD_CMD, HOLD, SEG_START, SEG_GOAL, SEG_VFF, INTEGRAL, INTEGRATE = range(8)
CMD_ROWS = 8
# Fields of ServoData.ints: the mode (MODES), the ticks done, the tick of the last set-point
# applied, standstill (0/1), the latched fault (FAULTS) and the tick it latched at (0: none).
MODE, TICK, SETPOINT_TICK, STANDSTILL, FAULT, FAULT_TICK = range(6)
INT_FIELDS = 6
# Rows of a controller's limits (the kernels' view of its ControllerConfig): the servo tick's
# and the set-point check's (the joint limits, the velocity limits, the tolerance of a
# bumpless start: resume_counts encoder counts).
LOWER, UPPER, DECEL = range(3)
QDOT_MAX, RESUME = 2, 3
# check_setpoint's verdicts: applicable, or the counter of the refusal.
VERDICTS = ("applied", "rejected_invalid", "rejected_mode", "rejected_limits")
APPLICABLE, INVALID, WRONG_MODE, BEYOND_LIMITS = range(4)
# What `servo_tick` reports (bits): the status changed; a set-point period went by without one.
CHANGED, MISSED = 1, 2


@dataclass(frozen=True, eq=False)
class ServoData:
    """A controller's state for its compiled tick: columns lo : lo + n of `cmd` (CMD_ROWS rows)
    and of `history` (its last STANDSTILL_WINDOW encoder reads, row tick % STANDSTILL_WINDOW),
    and its own `ints` (INT_FIELDS)."""

    cmd: np.ndarray
    history: np.ndarray
    ints: np.ndarray
    lo: int


def servo_data(joints: Sequence[slice]) -> list[ServoData]:
    """The state of controllers on the columns `joints` of shared arrays (zeros: INIT)."""
    width = max(s.stop for s in joints)
    cmd, history = np.zeros((CMD_ROWS, width)), np.zeros((STANDSTILL_WINDOW, width))
    ints = np.zeros((len(joints), INT_FIELDS), dtype=np.int64)
    return [ServoData(cmd, history, ints[k], s.start) for k, s in enumerate(joints)]


class Controller:
    def __init__(self, config: ControllerConfig, data: ServoData | None = None) -> None:
        n = config.n
        data = data if data is not None else servo_data([slice(0, n)])[0]
        if data.lo < 0 or data.lo + n > data.cmd.shape[1]:
            raise ValueError(f"controller {config.name}: its {n} columns from {data.lo} are "
                             "not in its data")
        self.config = config
        self.counters = Counters()
        self.last_seq = 0
        self.owner: tuple[str, int] | None = None  # (sender, epoch) whose set-points apply
        self.last_setpoint_q: np.ndarray | None = None
        self.last_origin_ns = 0
        self.last_rx_ns = 0
        self.changed = True  # the status changed since the last `take_changed`
        self._max_age_ns = round(config.max_age_s * 1e9)
        limits = np.stack([config.qlim[0], config.qlim[1], config.decel_limit]).astype(float)
        limits.setflags(write=False)
        self._limits = limits
        self._timing = (config.tick_s, config.period_ticks, config.watchdog_ticks)
        setpoint_limits = np.stack([config.qlim[0], config.qlim[1], config.qdot_max,
                                    config.resume_counts * config.resolution]).astype(float)
        setpoint_limits.setflags(write=False)
        self._setpoint_limits = setpoint_limits
        self._cmd, self._history, self._ints, self._lo = data.cmd, data.history, data.ints, \
            data.lo
        cols = slice(data.lo, data.lo + n)
        self._q_cmd, self._qdot_cmd = data.cmd[Q_CMD, cols], data.cmd[QD_CMD, cols]
        self._hold_q = data.cmd[HOLD, cols]
        self._segment = data.cmd[SEG_START:SEG_VFF + 1, cols]  # start, goal, velocity

    # ---------------------------------------------------------------- the state (views)

    @property
    def mode(self) -> str:
        return MODES[self._ints[MODE]]

    @property
    def fault(self) -> str:
        return FAULTS[self._ints[FAULT]]

    @property
    def fault_tick(self) -> int:
        """The tick the fault latched at (0: none)."""
        return int(self._ints[FAULT_TICK])

    @property
    def tick_count(self) -> int:
        return int(self._ints[TICK])

    @property
    def last_setpoint_tick(self) -> int:
        return int(self._ints[SETPOINT_TICK])

    @property
    def standstill(self) -> bool:
        return bool(self._ints[STANDSTILL])

    @property
    def hold_q(self) -> np.ndarray:
        """The held position (a view: it changes with the controller)."""
        return self._hold_q

    @property
    def q_cmd(self) -> np.ndarray:
        """The position command of the last tick (a view)."""
        return self._q_cmd

    @property
    def qdot_cmd(self) -> np.ndarray:
        """The velocity command of the last tick (a view)."""
        return self._qdot_cmd

    # ---------------------------------------------------------------- inputs

    def accept_setpoint(self, sp: dict, rx_ns: int) -> str:
        """Take one decoded set-point; returns 'applied' or the counter it was counted in."""
        c = self.counters
        c.received += 1
        sender, seq = (str(sp["sender"]), int(sp["epoch"])), int(sp["seq"])
        if self.owner is not None and sender != self.owner:
            c.rejected_foreign += 1
            return "rejected_foreign"
        if seq <= self.last_seq or (
                self._max_age_ns and rx_ns - int(sp["origin_ns"]) > self._max_age_ns):
            c.rejected_stale += 1
            return "rejected_stale"
        q, qdot = np.asarray(sp["q"], dtype=float), np.asarray(sp["qdot"], dtype=float)
        n = self.config.n
        if q.shape != (n,) or qdot.shape != (n,):
            c.rejected_invalid += 1
            return "rejected_invalid"
        mode = self._ints[MODE]
        # the jump is checked from the previous set-point over the ticks since it (at least a
        # period), or from the held position over a period
        previous = self._hold_q if self.last_setpoint_q is None or mode == READY \
            else self.last_setpoint_q
        ticks = max(self.tick_count - self.last_setpoint_tick, self.config.period_ticks) \
            if mode == RUNNING else self.config.period_ticks
        verdict = check_setpoint(self._setpoint_limits, self.config.tick_s,
                                 self.config.jump_margin, q, qdot, mode, self._hold_q,
                                 previous, ticks)
        if verdict:
            outcome = VERDICTS[verdict]
            setattr(c, outcome, getattr(c, outcome) + 1)
            return outcome
        self.owner, self.last_seq = sender, seq
        self._ints[SETPOINT_TICK] = self._ints[TICK]
        self.last_setpoint_q = q
        self.last_origin_ns, self.last_rx_ns = int(sp["origin_ns"]), rx_ns
        seg = self._segment
        seg[0], seg[1], seg[2] = self._q_cmd, q, qdot
        if mode == READY:
            self._set_mode(RUNNING)
        c.applied += 1
        return "applied"

    def command(self, name: str, q_meas: np.ndarray, sender: str = "", epoch: int = 0) -> bool:
        """An explicit command from (sender, epoch); returns whether it was accepted. An
        accepted reset makes that sender's epoch the owner of the set-points."""
        if name == "estop":
            if _trip(self._ints, ESTOP):
                self.changed = True
            return True
        if name == "reset" and self._ints[MODE] == SAFE_HOLD and self._ints[STANDSTILL]:
            _hold_measured(self._limits, self._cmd, self._lo, self._measured(q_meas))
            self._qdot_cmd[:] = 0.0
            self._ints[FAULT] = NO_FAULT
            self._ints[FAULT_TICK] = 0
            self.last_setpoint_q = None
            if self.owner != (sender, epoch):
                self.owner, self.last_seq = (sender, epoch), 0
            self._set_mode(READY)
            return True
        return False

    # ---------------------------------------------------------------- the servo tick

    def tick(self, q_meas: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Advance one servo tick; returns (q_cmd, qdot_cmd) for the PD laws (views)."""
        tick_s, period_ticks, watchdog_ticks = self._timing
        if type(q_meas) is not np.ndarray:
            q_meas = np.asarray(q_meas, dtype=float)
        events = servo_tick(self._limits, tick_s, period_ticks, watchdog_ticks, self._cmd,
                            self._history, self._ints, self._lo, q_meas)
        if events:
            if events < 0:
                self._measured(q_meas)  # raises: the wrong shape
            if events & MISSED:
                self.counters.missed_periods += 1
            if events & CHANGED:
                self.changed = True
        return self._q_cmd, self._qdot_cmd

    def _measured(self, q_meas: np.ndarray) -> np.ndarray:
        """q_meas as the kernels take it: float, of this controller's joints."""
        if type(q_meas) is not np.ndarray or q_meas.dtype != np.float64:
            q_meas = np.asarray(q_meas, dtype=float)
        if q_meas.shape != (self.config.n,):
            raise ValueError(f"controller {self.config.name}: q_meas must have shape "
                             f"({self.config.n},), got {q_meas.shape}")
        return q_meas

    def _set_mode(self, mode: int) -> None:
        self._ints[MODE] = mode
        self.changed = True

    def take_changed(self) -> bool:
        changed, self.changed = self.changed, False
        return changed


# ---------------------------------------------------------------- the compiled checks and tick

@njit(cache=True)
def check_setpoint(limits: np.ndarray, tick_s: float, jump_margin: float, q: np.ndarray,
                   qdot: np.ndarray, mode: int, hold_q: np.ndarray, previous: np.ndarray,
                   ticks: int) -> int:
    """A set-point's verdict (VERDICTS), in the order of the rules: finite, in READY or
    RUNNING, bumpless in READY (within RESUME of hold_q), inside the joint limits, the
    velocity feed-forward and the jump from `previous` in `ticks` ticks within the velocity
    limits (times jump_margin)."""
    n = q.shape[0]
    for j in range(n):
        if not (math.isfinite(q[j]) and math.isfinite(qdot[j])):
            return INVALID
    if mode != READY and mode != RUNNING:
        return WRONG_MODE
    if mode == READY:
        for j in range(n):
            if abs(q[j] - hold_q[j]) > limits[RESUME, j]:
                return WRONG_MODE
    for j in range(n):
        vmax = limits[QDOT_MAX, j]
        if (q[j] < limits[LOWER, j] or q[j] > limits[UPPER, j] or abs(qdot[j]) > vmax
                or not abs(q[j] - previous[j]) <= vmax * ticks * tick_s * jump_margin):
            return BEYOND_LIMITS
    return APPLICABLE


@njit(cache=True)
def _clip(x: float, lower: float, upper: float) -> float:
    """np.clip of one float: the larger of x and lower, then the smaller of that and upper
    (a NaN stays NaN), as numpy's loop takes them."""
    x = x if x != x or x > lower else lower
    return x if x != x or x < upper else upper


@njit(cache=True)
def _hold_measured(limits: np.ndarray, cmd: np.ndarray, lo: int, q_meas: np.ndarray) -> None:
    """hold_q = q_cmd = the measured position inside the joint limits (braking ends at a limit,
    and its encoder count may read just beyond it; a held position outside would make the
    bumpless first set-point, = hold_q, one the limits refuse)."""
    for k in range(q_meas.shape[0]):
        held = _clip(q_meas[k], limits[LOWER, k], limits[UPPER, k])
        cmd[HOLD, lo + k] = held
        cmd[Q_CMD, lo + k] = held


@njit(cache=True)
def _trip(ints: np.ndarray, fault: int) -> bool:
    """Latch `fault` and enter SAFE_HOLD; False (nothing changed) if already there."""
    if ints[MODE] == SAFE_HOLD:
        return False
    ints[FAULT] = fault
    ints[FAULT_TICK] = ints[TICK]
    ints[STANDSTILL] = 0
    ints[MODE] = SAFE_HOLD
    return True


@njit(cache=True)
def _follow(cmd: np.ndarray, lo: int, n: int, i: int, tick_s: float,
            period_ticks: int) -> None:
    """The command i ticks along the segment: linear towards the goal over one period, then
    the last set-point's velocity extrapolated."""
    if i <= period_ticks:
        span = period_ticks * tick_s
        t = i * tick_s
        for j in range(lo, lo + n):
            rate = (cmd[SEG_GOAL, j] - cmd[SEG_START, j]) / span
            cmd[Q_CMD, j] = cmd[SEG_START, j] + rate * t
            cmd[QD_CMD, j] = rate
    else:  # missed set-point
        for j in range(lo, lo + n):
            v = cmd[SEG_VFF, j]
            cmd[QD_CMD, j] = v
            cmd[Q_CMD, j] = cmd[Q_CMD, j] + v * tick_s


@njit(cache=True)
def _still(history: np.ndarray, lo: int, n: int, tick: int, tick_s: float) -> bool:
    """|q_meas| rate over the last STANDSTILL_WINDOW ticks below STANDSTILL_RAD_S on every
    joint (quantisation-robust; never on the first tick)."""
    w = min(tick + 1, STANDSTILL_WINDOW) - 1
    if w < 1:
        return False
    now, then = tick % STANDSTILL_WINDOW, (tick - w) % STANDSTILL_WINDOW
    span = w * tick_s
    for j in range(lo, lo + n):
        if not abs(history[now, j] - history[then, j]) / span < STANDSTILL_RAD_S:
            return False
    return True


@njit(cache=True)
def _decelerate(limits: np.ndarray, cmd: np.ndarray, history: np.ndarray, ints: np.ndarray,
                lo: int, q_meas: np.ndarray, tick_s: float) -> bool:
    """SAFE_HOLD: the velocity command towards zero at the deceleration limit, then the
    measured position held at standstill; True when standstill is reached."""
    n = q_meas.shape[0]
    if ints[STANDSTILL]:
        for j in range(lo, lo + n):
            cmd[Q_CMD, j] = cmd[HOLD, j]
            cmd[QD_CMD, j] = 0.0
        return False
    moving = False
    for k in range(n):
        j = lo + k
        v = cmd[QD_CMD, j]
        slower = abs(v) - limits[DECEL, k] * tick_s
        slower = slower if slower != slower or slower > 0.0 else 0.0  # np.maximum
        sign = 1.0 if v > 0.0 else (-1.0 if v < 0.0 else (0.0 if v == 0.0 else v))  # np.sign
        v = sign * slower
        cmd[QD_CMD, j] = v
        cmd[Q_CMD, j] = _clip(cmd[Q_CMD, j] + v * tick_s, limits[LOWER, k], limits[UPPER, k])
        moving = moving or v != 0.0
    if moving or not _still(history, lo, n, ints[TICK], tick_s):
        return False
    ints[STANDSTILL] = 1
    _hold_measured(limits, cmd, lo, q_meas)
    return True


@njit(cache=True)
def servo_tick(limits: np.ndarray, tick_s: float, period_ticks: int, watchdog_ticks: int,
               cmd: np.ndarray, history: np.ndarray, ints: np.ndarray, lo: int,
               q_meas: np.ndarray) -> int:
    """One servo tick of the controller whose state is (cmd, history, ints) at columns lo..;
    returns the events (CHANGED, MISSED bits), or -1 (nothing done) if q_meas is not (n,)."""
    n = limits.shape[1]
    if q_meas.shape[0] != n:
        return -1
    tick = ints[TICK]
    row = tick % STANDSTILL_WINDOW
    for k in range(n):
        history[row, lo + k] = q_meas[k]
    events = 0
    mode = ints[MODE]
    if mode == INIT:
        _hold_measured(limits, cmd, lo, q_meas)
        ints[MODE] = READY
        events |= CHANGED
    elif mode == READY:
        for j in range(lo, lo + n):
            cmd[Q_CMD, j] = cmd[HOLD, j]
            cmd[QD_CMD, j] = 0.0
    elif mode == RUNNING:
        since = tick - ints[SETPOINT_TICK]
        if since >= watchdog_ticks:
            _trip(ints, WATCHDOG)
            events |= CHANGED
        else:
            if since >= period_ticks and since % period_ticks == 0:
                events |= MISSED
            _follow(cmd, lo, n, since + 1, tick_s, period_ticks)
    if ints[MODE] == SAFE_HOLD and _decelerate(limits, cmd, history, ints, lo, q_meas, tick_s):
        events |= CHANGED
    integrate = 1.0 if ints[MODE] == READY or ints[MODE] == RUNNING else 0.0
    for j in range(lo, lo + n):
        cmd[INTEGRATE, j] = integrate
    ints[TICK] = tick + 1
    return events
