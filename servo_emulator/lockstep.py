"""A lockstep client: drives `handarm emulator --clock lockstep` tick by tick over the protocol.

The emulator in lockstep advances only when told: each clock/tick message names the tick to
reach. `LockstepClient` plays that clock and a servo_comm at once (the counterpart of
ros2_control's use_sim_time, or a simulator's synchronous mode): it sends a tick's
set-points, then Tick{k}, then waits for the three ControllerStates of tick k, and keeps every
state, status, sensor sample and truth message it received, decoded with the codec. It speaks
only the protocol (protocol/SPEC.md through `keys`, `codec`, `session`) and never imports the
emulator: the bus tests drive the emulator as a black box with it.

    with session.open_session(client_config("tcp/127.0.0.1:7447")) as zs:
        bus = LockstepClient(zs, "default")  # before the emulator starts: it sees everything
        bus.wait_emulator()                  # `handarm emulator --clock lockstep` is up
        hold = bus.start_running(["puma"])["puma"]  # first set-point = hold_q: RUNNING
        states = bus.step({"puma": (hold, None)})   # set-points, Tick{k}, the states of k
"""

from __future__ import annotations

import contextlib
import threading
import time
from collections.abc import Callable, Mapping, Sequence
from typing import Any, Protocol

import msgpack
import numpy as np
import zenoh

from handarm.protocol import codec, keys, session
from handarm.protocol import messages as msg

CONTROLLERS: tuple[str, ...] = msg.CONTROLLERS
JOINTS: dict[str, int] = dict(msg.CONTROLLER_JOINTS)
SENDER = "servo_comm/pytest"
START_TIMEOUT_S = 60.0  # emulator start (imports, numba cache): ~1-3 s, >30 s seen on a busy CI
MESSAGE_TIMEOUT_S = 10.0  # one tick's messages; in practice well under a millisecond
LOSS_GRACE_S = 0.25  # a state missing this long after its tick's other messages: lost


# The client's own transmit queue: zenoh's default holds 2 batches per priority and drops
# a DROP message after 1 ms of a full queue; an express message is a batch of its own, so a
# tick's few set-points could be dropped whenever this process is descheduled for a millisecond.
# A deeper queue and a longer wait at OUR end only (the emulator's and the router's are theirs).
CLIENT_TX = {"transport/link/tx/queue/size/real_time": 16,
             "transport/link/tx/queue/congestion_control/drop/wait_before_drop": 20000}

Message = dict[str, Any]
Setpoints = Mapping[str, tuple[np.ndarray, np.ndarray | None]]


class BusError(AssertionError):
    """The bus did not deliver what the protocol promises (with the emulator's log tail)."""


class EmulatorProcess(Protocol):
    """What the client asks of the emulator's process when it started one (deploy/system/
    processes.py's Process): to stop waiting once it exited, and show its log's end."""

    def alive(self) -> bool: ...

    def returncode(self) -> int | None: ...

    def log_tail(self) -> str: ...


def client_config(endpoint: str) -> zenoh.Config:
    """A client session's config for a LockstepClient, connecting to the router `endpoint`."""
    return session.make_config("client", [endpoint], extra=CLIENT_TX)


def _controller_of(key_expr: object) -> str:
    """`handarm/<deployment>/ctrl/<controller>/<what>` -> controller."""
    return str(key_expr).split("/")[-2]


class LockstepClient:
    """A servo_comm-like client of one deployment that also plays the lockstep clock.

    Receives (decoded with the codec, in background threads blocked in `recv`) every state,
    status, sensor sample and truth message; drives the emulator tick by tick: `step` sends the
    tick's set-points, then Tick{k}, then waits for the three ControllerStates of tick k.
    """

    def __init__(self, zsession: zenoh.Session, deployment: str,
                 process: EmulatorProcess | None = None) -> None:
        self.session = zsession
        self.deployment = deployment
        self.process = process
        self.epoch = codec.new_epoch()
        self.ticks = 0  # the last tick requested and completed
        self.running: set[str] = set()  # controllers started by start_running
        self.last_setpoint: dict[str, np.ndarray] = {}  # last q sent (Encoder-numbered)
        self.lost_ticks: list[int] = []  # ticks whose states did not all come (dropped)
        self.decode_errors: list[str] = []
        self._cv = threading.Condition()
        self.states: dict[str, dict[int, Message]] = {c: {} for c in CONTROLLERS}
        self.statuses: dict[str, list[Message]] = {c: [] for c in CONTROLLERS}
        self.sensors: dict[int, Message] = {}
        self.truth: dict[int, Message] = {}
        bus = session.Bus(zsession, deployment)
        self._subs = [(bus.subscriber(keys.CTRL_STATE), self._on_state),
                      (bus.subscriber(keys.CTRL_STATUS), self._on_status),
                      (bus.subscriber(keys.SENSORS_RAW), self._on_sensors),
                      (bus.subscriber(keys.TRUTH), self._on_truth)]
        self._alive = zsession.liveliness().declare_subscriber(
            bus.key(keys.PROC_ALIVE, role="emulator"), zenoh.handlers.FifoChannel(16),
            history=True)
        self._tick_pub = bus.publisher(keys.CLOCK_TICK)
        self._tick_enc = codec.Encoder(msg.TICK, "clock/pytest", validate=True)
        self._sp_pub = {c: bus.publisher(keys.CTRL_SETPOINT, c) for c in CONTROLLERS}
        self.sp_enc = {c: codec.Encoder(msg.SETPOINT, SENDER, epoch=self.epoch, joints=JOINTS[c],
                                        validate=True) for c in CONTROLLERS}
        self._cmd_pub = {c: bus.publisher(keys.CTRL_COMMAND, c) for c in CONTROLLERS}
        self._cmd_enc = {c: codec.Encoder(msg.CONTROLLER_COMMAND, SENDER, epoch=self.epoch,
                                          validate=True) for c in CONTROLLERS}
        self._threads = [threading.Thread(target=self._drain, args=(sub, handler), daemon=True,
                                          name=f"drain-{i}")
                         for i, (sub, handler) in enumerate(self._subs)]
        for t in self._threads:
            t.start()

    # ----------------------------------------------------------------- reception

    def _drain(self, sub: zenoh.Subscriber[Any], handler: Callable[[Any], None]) -> None:
        while True:
            try:
                sample = sub.recv()
            except Exception:  # the session was closed: the channel is closed and empty
                return
            try:
                handler(sample)
            except Exception as e:  # a ProtocolError (or worse): recorded, and draining goes on
                with self._cv:
                    self.decode_errors.append(f"{sample.key_expr}: {type(e).__name__}: {e}")

    def _on_state(self, sample: Any) -> None:
        c = _controller_of(sample.key_expr)
        m = codec.decode(msg.CONTROLLER_STATE, sample.payload.to_bytes(), joints=JOINTS[c])
        with self._cv:
            self.states[c][m["tick"]] = m
            self._cv.notify_all()

    def _on_status(self, sample: Any) -> None:
        c = _controller_of(sample.key_expr)
        m = codec.decode(msg.CONTROLLER_STATUS, sample.payload.to_bytes(), joints=JOINTS[c])
        with self._cv:
            self.statuses[c].append(m)
            self._cv.notify_all()

    def _on_sensors(self, sample: Any) -> None:
        m = codec.decode(msg.SENSOR_SAMPLE, sample.payload.to_bytes())
        with self._cv:
            self.sensors.update((row["tick"], row) for row in msg.sensor_rows(m))
            self._cv.notify_all()

    def _on_truth(self, sample: Any) -> None:
        m = codec.decode(msg.TRUTH, sample.payload.to_bytes())
        with self._cv:
            self.truth.update((row["tick"], row) for row in msg.truth_rows(m))
            self._cv.notify_all()

    def _wait(self, what: str, ready: Callable[[], Any],
              timeout: float = MESSAGE_TIMEOUT_S) -> Any:
        """Wait (real time) until `ready()` returns something truthy; returns it."""
        end = time.monotonic() + timeout
        with self._cv:
            while True:
                result = ready()
                if result:
                    return result
                left = end - time.monotonic()
                if left <= 0:
                    raise BusError(f"{self.deployment}: timed out waiting for {what}"
                                   + self._log_tail())
                if self.process is not None and not self.process.alive():
                    raise BusError(f"{self.deployment}: the emulator exited while waiting for "
                                   f"{what}" + self._log_tail())
                self._cv.wait(min(left, 0.2))

    def _log_tail(self) -> str:
        if self.process is None:
            return ""
        state = "running" if self.process.alive() else f"exited {self.process.returncode()}"
        return f"\nemulator ({state}) log:\n{self.process.log_tail()}"

    # ----------------------------------------------------------------- start-up

    def wait_emulator(self, timeout: float = START_TIMEOUT_S) -> None:
        """Until the emulator's proc/emulator/alive token is seen (its last declaration), then
        until it answers Tick{1} (re-sent: an absolute tick is harmless when duplicated)."""
        end = time.monotonic() + timeout
        while True:
            sample = self._alive.try_recv()
            if sample is not None and sample.kind == zenoh.SampleKind.PUT:
                break
            if self.process is not None and not self.process.alive():
                raise BusError("the emulator exited during start-up" + self._log_tail())
            if time.monotonic() > end:
                raise BusError("no emulator liveliness token" + self._log_tail())
            time.sleep(0.02)
        while True:
            self._tick_pub.put(self._tick_enc.encode({"tick": 1}))
            try:
                self._wait("the first tick", lambda: self._reached(1), timeout=0.5)
                break
            except BusError:
                if time.monotonic() > end or (self.process and not self.process.alive()):
                    raise
        self._await_tick(1)
        self.ticks = 1

    # ----------------------------------------------------------------- sending

    def send_setpoint(self, controller: str, q: np.ndarray | Sequence[float],
                      qdot: np.ndarray | Sequence[float] | None = None, *,
                      seq: int | None = None, epoch: int | None = None,
                      remember: bool = True) -> int:
        """Publish one SetPoint (validated by the codec); returns its seq.

        Without `seq` the controller's Encoder numbers it (+1 each) and, with `remember`, it
        becomes `last_setpoint` (what `hold_setpoints` re-sends: pass False for a set-point
        meant to be rejected); an explicit `seq` (and `epoch`) is sent as given and changes
        neither. origin_ns is copied from the controller's latest state, as a servo_comm would.
        """
        n = JOINTS[controller]
        q = np.asarray(q, dtype=float)
        qd = np.zeros(n) if qdot is None else np.asarray(qdot, dtype=float)
        fields = {"controller": controller, "q": q, "qdot": qd}
        origin = self.latest_state(controller)["origin_ns"] if self.states[controller] else None
        if seq is None and epoch is None:
            enc = self.sp_enc[controller]
            payload = enc.encode(fields, origin_ns=origin)
            seq = enc.seq
            if remember:
                self.last_setpoint[controller] = q.copy()
        else:
            seq = self.sp_enc[controller].seq + 1 if seq is None else seq
            header = codec.Header(SENDER, self.epoch if epoch is None else epoch, seq,
                                  origin_ns=origin)
            payload = codec.encode(msg.SETPOINT, fields, header, joints=n)
        self._sp_pub[controller].put(payload)
        return seq

    def raw_setpoint_map(self, controller: str, q: Sequence[float], qdot: Sequence[float],
                         seq: int) -> dict[str, Any]:
        """A SetPoint map built by hand per SPEC.md (header first, then the fields)."""
        now = time.monotonic_ns()
        return {"v": msg.SETPOINT.version, "sender": SENDER, "epoch": self.epoch, "seq": seq,
                "t_ns": now, "origin_ns": now, "controller": controller,
                "q": [float(x) for x in q], "qdot": [float(x) for x in qdot]}

    def send_raw(self, controller: str, payload: bytes | Mapping[str, Any]) -> None:
        """Publish bytes (or a map packed with msgpack as is, sealed) on ctrl/<c>/setpoint."""
        if not isinstance(payload, bytes):
            payload = codec.seal(msgpack.packb(dict(payload), use_bin_type=True))
        self._sp_pub[controller].put(payload)

    def send_raw_command(self, controller: str, payload: bytes | Mapping[str, Any]) -> None:
        """Publish bytes (or a map packed with msgpack as is, sealed) on ctrl/<c>/command."""
        if not isinstance(payload, bytes):
            payload = codec.seal(msgpack.packb(dict(payload), use_bin_type=True))
        self._cmd_pub[controller].put(payload)

    def command(self, controller: str, command: str, reason: str = "pytest") -> None:
        self._cmd_pub[controller].put(self._cmd_enc[controller].encode(
            {"controller": controller, "command": command, "reason": reason}))

    # ----------------------------------------------------------------- the clock

    def _all_states(self, tick: int) -> dict[str, Message] | None:
        got = {c: self.states[c].get(tick) for c in CONTROLLERS}
        return got if all(m is not None for m in got.values()) else None  # type: ignore

    def _reached(self, tick: int) -> bool:
        """Something the emulator published at `tick` (or later) has arrived."""
        return (any(tick in self.states[c] for c in CONTROLLERS) or tick in self.truth
                or tick in self.sensors)

    def _await_tick(self, k: int) -> dict[str, Message]:
        """The states of tick k, once they are all there. The state streams use congestion
        control DROP (SPEC, QoS), and the emulator publishes a tick's three states and its
        sensor sample back to back: now and then one is lost. Once the emulator has evidently
        completed tick k (any of its messages of tick k arrived) and a state is still missing
        after LOSS_GRACE_S, the tick counts in `lost_ticks` and only the states that came are
        returned (a late one is still stored when it comes)."""
        try:
            return self._wait(f"the states of tick {k}", lambda: self._all_states(k),
                              LOSS_GRACE_S)
        except BusError:
            if self.process is not None and not self.process.alive():
                raise
        try:
            self._wait(f"any message of tick {k}", lambda: self._reached(k))
            return self._wait(f"the states of tick {k}", lambda: self._all_states(k),
                              LOSS_GRACE_S)
        except BusError as e:
            if not self._reached(k):
                raise BusError(f"{e}\n{self._inventory(k)}") from None
        with self._cv:
            self.lost_ticks.append(k)
            return {c: self.states[c][k] for c in CONTROLLERS if k in self.states[c]}

    def _inventory(self, k: int) -> str:
        with self._cv:
            have = {c: sorted(self.states[c])[-3:] for c in CONTROLLERS}
            return (f"tick {k}: states {[c for c in CONTROLLERS if k in self.states[c]]}, "
                    f"sensors {k in self.sensors}, truth {k in self.truth}; last states {have}"
                    f", last sensors {sorted(self.sensors)[-3:]}, truth {sorted(self.truth)[-3:]}")

    def step(self, setpoints: Setpoints | None = None) -> dict[str, Message]:
        """Send `setpoints` ({controller: (q, qdot or None)}), then the next tick; returns the
        states of that tick (all three unless one was lost: see `_await_tick`)."""
        for c, (q, qd) in (setpoints or {}).items():
            self.send_setpoint(c, q, qd)
        return self.tick()

    def hold_setpoints(self) -> dict[str, tuple[np.ndarray, None]]:
        """Each running controller's last set-point again (qdot 0): keeps the watchdogs fed."""
        return {c: (self.last_setpoint[c], None) for c in sorted(self.running)}

    def tick(self, n: int = 1) -> dict[str, Message]:
        """Advance n ticks ONE AT A TIME (each waits for its states); the last tick's states."""
        states: dict[str, Message] = {}
        for _ in range(n):
            k = self.ticks + 1
            self._tick_pub.put(self._tick_enc.encode({"tick": k}))
            states = self._await_tick(k)
            self.ticks = k
        return states

    def advance(self, n: int, chunk: int = 5) -> dict[str, Message]:
        """Advance n ticks, up to `chunk` per Tick message (for idle stretches: no set-points
        in between), waiting for the end of each chunk; the last tick's states."""
        target = self.ticks + n
        states: dict[str, Message] = {}
        while self.ticks < target:
            k = min(self.ticks + chunk, target)
            self._tick_pub.put(self._tick_enc.encode({"tick": k}))
            states = self._await_tick(k)
            self.ticks = k
        return states

    # ----------------------------------------------------------------- reading

    def state(self, controller: str, tick: int) -> Message | None:
        """The controller's state of `tick`, or None if it never came (lost)."""
        with self._cv:
            return self.states[controller].get(tick)

    def latest_state(self, controller: str) -> Message:
        with self._cv:
            return self.states[controller][max(self.states[controller])]

    def series(self, controller: str, field: str, first: int, last: int
               ) -> tuple[np.ndarray, np.ndarray]:
        """(ticks, values): `field` of the states of ticks first..last that came."""
        with self._cv:
            got = [k for k in range(first, last + 1) if k in self.states[controller]]
            return np.array(got, dtype=np.int64), np.array(
                [self.states[controller][k][field] for k in got])

    def system(self, tick: int, field: str = "q") -> np.ndarray | None:
        """`field` of the 15 joints (puma, hand_a, hand_b) at `tick`; None unless all came."""
        with self._cv:
            got = [self.states[c].get(tick) for c in CONTROLLERS]
        if any(m is None for m in got):
            return None
        return np.concatenate([m[field] for m in got if m is not None])

    def system_series(self, first: int, last: int, field: str = "q"
                      ) -> tuple[np.ndarray, np.ndarray]:
        """(ticks, (n, 15) values) of the ticks first..last whose three states came."""
        ticks, rows = [], []
        for k in range(first, last + 1):
            row = self.system(k, field)
            if row is not None:
                ticks.append(k)
                rows.append(row)
        return np.array(ticks, dtype=np.int64), np.array(rows)

    def latest_status(self, controller: str) -> Message:
        with self._cv:
            return self.statuses[controller][-1]

    def wait_status(self, controller: str, predicate: Callable[[Message], bool],
                    timeout: float = MESSAGE_TIMEOUT_S, since: int = 0) -> Message:
        """The first status (with tick >= since) that satisfies `predicate` (real-time wait:
        statuses travel on another priority than the states and may come a little later)."""
        def found() -> Message | None:
            for s in self.statuses[controller]:
                if s["tick"] >= since and predicate(s):
                    return s
            return None
        return self._wait(f"a matching {controller} status", found, timeout)

    def find_status(self, controller: str, predicate: Callable[[Message], bool],
                    since: int = 0) -> Message | None:
        """The first status so far (tick >= since) that satisfies `predicate`, or None."""
        with self._cv:
            for s in self.statuses[controller]:
                if s["tick"] >= since and predicate(s):
                    return s
        return None

    def counters(self, controller: str, setpoints: Callable[[], Setpoints] | None = None
                 ) -> Message:
        """A status that counts everything sent so far: steps to the next periodic status
        (10 Hz: every 100 ticks; `setpoints()` gives each tick's set-points to keep the
        watchdog fed) and returns it."""
        target = self.ticks + 1
        period = 100
        target = ((target + period - 1) // period) * period
        while self.ticks < target:
            self.step(setpoints() if setpoints else None)
        return self.wait_status(controller, lambda s: s["tick"] == target, since=target)

    def settle(self) -> None:
        """Give the sensor sample and the truth of the last tick (other lanes than the states)
        up to LOSS_GRACE_S to come; after it, a missing one counts as lost."""
        k = self.ticks
        with contextlib.suppress(BusError):
            self._wait("the last truth and sensor sample",
                       lambda: k in self.truth and k in self.sensors, LOSS_GRACE_S)

    def hold_q(self, controller: str) -> np.ndarray:
        return np.asarray(self.latest_status(controller)["hold_q"], dtype=float)

    def start_running(self, controllers: Sequence[str]) -> dict[str, np.ndarray]:
        """From READY: send each controller's first set-point q = hold_q (exactly as published),
        qdot = 0, with the next tick; returns the hold_q's. The controllers are RUNNING after it
        (and their watchdogs run: keep sending, e.g. `step(hold_setpoints())`).

        Mind the bursts: every set-point is an express REAL_TIME message with congestion
        control DROP, and zenoh's default transmit queue (the router's towards the emulator
        too) holds two batches: with the tick behind them (BLOCK: it waits), two set-points per
        tick are never dropped, a third one can be."""
        hold = {}
        for c in controllers:
            status = self.wait_status(c, lambda s: s["mode"] == "READY")
            hold[c] = np.asarray(status["hold_q"], dtype=float)
        self.step({c: (hold[c], None) for c in controllers})
        self.running.update(controllers)
        for c in controllers:  # a mode change: its status comes at once (and is never dropped)
            self.wait_status(c, lambda s: s["mode"] == "RUNNING", since=self.ticks)
        return hold

    def close(self) -> None:
        self.session.close()  # ends the drain threads' recv()
        for t in self._threads:
            t.join(5.0)
