"""`handarm faults`: fault-injection scenarios against a launched system, judged with numbers.

One system is launched (router, recorder, emulator, three boards; fault injection enabled, a
secured bus unless --insecure), then the scenarios run one after the other. Each moves the
fingertip along a line (Figs. 11-13's task, back and forth), injects its fault mid-way
(`Injector`, signals, rogue sessions), watches the system's answer, then clears the fault
and resets. When every scenario has run, the system stops and the recording is read once:
each scenario is judged on its own time window (`judge`), from what the controllers and the
sensors published (ticks where the lockstep clock allows, the hardware's clock otherwise).

Per scenario: what was injected; whether a fault was detected and how fast (ms from the
injection to the first safe hold, and in servo ticks from the scenario's reference event);
the largest joint-limit excess of the true joint positions; commands wrongly applied
(applied while holding, out of order, twice, or older than the controllers' max age: must be
0); messages the recorder lost in the window; passed. Exit status 1 if any scenario failed.

Thresholds come from the configuration (watchdog, heartbeat, max ages, reflex); the CI run
may widen the watchdog to 100 ms (EtherCAT's default) on its shared cores, the benchmark
runs at 20 ms.
"""

from __future__ import annotations

import argparse
import bisect
import contextlib
import fnmatch
import itertools
import json
import os
import signal
import sys
import time
import traceback
from collections import Counter, defaultdict
from collections.abc import Callable, Iterator
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import msgpack
import numpy as np
import zenoh

from handarm import config
from handarm.console import ProgressLine, table
from handarm.kinematics import models
from handarm.protocol import codec, credentials, keys, session
from handarm.protocol import messages as msg
from handarm.protocol.faults import FaultSpec
from handarm.protocol.heartbeat import TIMEOUT_PERIODS
from handarm.signals import StopFlag
from handarm.sim.cli import add_config_options
from handarm.supervisor.rate import decimation
from handarm.supervisor.task import Task, to_toml

from . import netns, recording
from .injector import Injector
from .launch import LaunchError, System, check_timing, compile_kernels, timing_overrides
from .operator import Operator, client_config

OVERRIDES = ("emulator.held_object=false", "faults.enabled=true")
HEADER_KEYS = {"t_ns", "seq", "sender", "epoch"}
SETPOINTS = "ctrl/{controller}/setpoint"
Event = dict[str, Any]  # a recorded message (its tick and t_ns)
RESET_TIMEOUT_S = 15.0
UP_TIMEOUT_S = 90.0  # a restarted board: imports, numba's cache, the solver's warm-up
LEASE_S = 10.0  # zenoh's default transport lease


@dataclass
class Mark:
    """One scenario as it ran: its time window and what to judge it by."""

    name: str
    injected: str
    t0_ns: int  # the window: from here ...
    inject_ns: int  # the fault's start
    t1_ns: int = 0  # ... to here
    expect: str | None = None  # None: no fault may be detected; else words of the fault
    reference: str = ""  # the event detection ticks count from: see `judge`
    max_ticks: int | None = None  # detection within this many ticks of the reference
    max_ms: float | None = None  # detection within this many ms of the injection
    counters: dict[str, int] = field(default_factory=dict)  # counter: least delta expected
    notes: list[str] = field(default_factory=list)  # what the live run saw
    live_ok: bool = True  # the live checks (e.g. a restarted process awaits its reset)
    faulted: str = ""  # the stream a message fault thins (its gaps are not the recorder's)


@dataclass
class Result:
    name: str
    injected: str
    detected: bool
    detection_ms: float | None
    max_limit_excess_rad: float
    commands_wrongly_applied: int
    messages_lost: int
    passed: bool
    detail: str = ""


# ---------------------------------------------------------------------------------- the run


class FaultRun:
    """The launched system and the sessions that steer it and inject faults into it."""

    def __init__(self, system: System, cfg: config.Config, zs: zenoh.Session,
                 injector: Injector, stop: StopFlag) -> None:
        self.system, self.cfg, self.zs, self.stop = system, cfg, zs, stop
        d = cfg.bus.deployment
        self.op = Operator(zs, d, sender="operator/faults")
        self.injector = injector  # on its own session (the injector role)
        self.every = decimation(cfg.supervisor.kinematics.rate_hz, cfg.emulator.tick_s)
        self.watchdog_ticks = round(cfg.emulator.watchdog_s / cfg.emulator.tick_s)
        self.period_ticks = round(cfg.emulator.setpoint_period_s / cfg.emulator.tick_s)
        self.direction = 1.0
        self.marks: list[Mark] = []
        self.soak_s = 5.0  # how long the no-fault scenario runs
        self.cycles = 20  # kill/restart cycles of restart-cycles
        self.unexpected: list[str] = []  # safe holds between the scenarios: false faults

    # ------------------------------------------------------------- sessions of other roles

    @contextlib.contextmanager
    def session_as(self, role: str, password: str | None = None) -> Iterator[zenoh.Session]:
        """A session logged in as `role` (a rogue one with a wrong `password`)."""
        users = self.system.users
        login: dict[str, Any] = {}
        if users is not None:
            login = {"user": role,
                     "password": password or credentials.password(users, role)}
        zc = session.make_config("client", [self.system.endpoint], **login,
                                 connect_timeout_ms=2000)
        with session.open_session(zc) as zs:
            yield zs

    # ------------------------------------------------------------- steering

    def moving(self, at_s: float = 1.5) -> None:
        """The fingertip on a line (back and forth between scenarios), `at_s` s into it. A
        safe hold meanwhile is a false fault (noted in `unexpected`); then it tries again."""
        for _ in range(3):
            self.ready()
            d = self.direction
            self.direction = -d
            s = self.cfg.scenarios.puma_finger_line
            task = Task(name=f"fault-line-{len(self.marks)}-{d:+.0f}", kind="line",
                        model="puma-finger", direction=(0.0, d, 0.0), length_m=s.length_m,
                        duration_s=s.duration_s, hold_s=s.hold_s)
            reply = self.op.request("task", to_toml(task), 10.0)
            if not reply["accepted"]:
                raise LaunchError(f"task refused: {reply['detail']}")
            self.op.wait(lambda o, name=task.name: o.mode() == "SAFE_HOLD" or (
                o.diag is not None and o.diag["task"] == name and o.mode() == "RUNNING" and
                o.diag["task_t"] >= at_s), 30.0, f"task {task.name} at {at_s} s",
                self.system.check)
            if self.op.mode() == "RUNNING":
                return
            self.unexpected.append(str((self.op.status or {}).get("fault", "?")))
        raise LaunchError(f"the system does not run: safe holds {self.unexpected[-3:]}")

    def ready(self) -> None:
        """The system READY or RUNNING: reset it if it holds (once at standstill)."""
        if self.op.mode() in ("READY", "RUNNING"):
            return
        end = time.monotonic() + RESET_TIMEOUT_S
        while time.monotonic() < end:
            self.system.check()
            if self.op.mode() in ("READY", "RUNNING"):
                return
            if self.op.mode() == "SAFE_HOLD":
                reply = self.op.request("reset", "", 5.0)
                if reply["accepted"]:
                    with contextlib.suppress(TimeoutError):
                        self.op.wait(lambda o: o.mode() in ("READY", "RUNNING"), 8.0,
                                     "the system READY", self.system.check)
                    continue
            time.sleep(0.2)
        raise LaunchError(f"the system is not READY after {RESET_TIMEOUT_S:g} s of resets: "
                          f"{(self.op.status or {}).get('fault', 'no status')}")

    def held_within(self, timeout: float) -> bool:
        with contextlib.suppress(TimeoutError):
            self.op.wait(lambda o: o.mode() == "SAFE_HOLD", timeout, "safe hold",
                         self.system.check)
            return True
        return False

    def begin(self, name: str, injected: str | FaultSpec, **expect: Any) -> Mark:
        """A scenario's mark; its window opens 300 ms before now (the injection)."""
        now = time.monotonic_ns()
        if isinstance(injected, FaultSpec):
            if injected.kind == "message":
                expect["faulted"] = injected.stream
            injected = injected.describe()
        mark = Mark(name, injected, t0_ns=now - 300_000_000, inject_ns=now, **expect)
        self.marks.append(mark)
        return mark

    def end(self, mark: Mark, settle_s: float = 1.5) -> None:
        """Let the answer play out, clear every fault, close the window."""
        time.sleep(settle_s)
        self.injector.clear()
        mark.t1_ns = time.monotonic_ns()

    def counters(self) -> dict[str, dict[str, int]]:
        with self.op.lock:
            return {c: {k: int(v) for k, v in m.items() if k.startswith(("rejected",
                                                                          "received"))}
                    for c, m in self.op.controllers.items()}


# ---------------------------------------------------------------------------------- scenarios


def _drop(stream: str, **kw: Any) -> FaultSpec:
    return FaultSpec(kind="message", action="drop", stream=stream, **kw)


def _inject(run: FaultRun, name: str, spec: FaultSpec, *, at_s: float = 1.0,
            settle_s: float = 2.0, held: bool = False, **expect: Any) -> None:
    """Move, inject `spec`, (wait for the safe hold,) let it play out: one scenario."""
    run.moving(at_s)
    mark = run.begin(name, spec, **expect)
    run.injector.inject(spec)
    if held:
        run.held_within(2.0)
    run.end(mark, settle_s)


def _watchdog(run: FaultRun) -> dict[str, Any]:
    """The expectation of a fault the command watchdog catches: at its tick."""
    return {"expect": "watchdog", "reference": "last_applied",
            "max_ticks": run.watchdog_ticks + 1}


def stall(run: FaultRun) -> None:
    # braking, standstill, then the hold is watched for drift
    _inject(run, "command stall", _drop(SETPOINTS), at_s=1.5, held=True, settle_s=2.5,
            **_watchdog(run))


def loss(run: FaultRun) -> None:
    _inject(run, "random loss 5 %", _drop(SETPOINTS, probability=0.05, duration_s=3.0, seed=5),
            settle_s=3.0)


def burst_below(run: FaultRun) -> None:
    n = max(1, run.watchdog_ticks // run.period_ticks // 2)
    _inject(run, "burst below the threshold", _drop(SETPOINTS, controller="puma", count=n),
            settle_s=1.5)


def burst_at(run: FaultRun) -> None:
    """The shortest burst whose silence passes the watchdog on a loaded machine: n lost
    set-points leave n + 1 periods without one, less the jitter of the one before. At n =
    watchdog / period that is the watchdog plus one period, and one set-point a period late
    before the burst left exactly the watchdog (100 ticks of CI's 100): no trip. One more
    lost keeps a period's margin."""
    n = run.watchdog_ticks // run.period_ticks + 1
    _inject(run, "burst at the threshold", _drop(SETPOINTS, controller="puma", count=n),
            held=True, settle_s=0.5, **_watchdog(run))


def delay(run: FaultRun) -> None:
    age_ms = run.cfg.emulator.setpoint_max_age_s * 1e3
    spec = FaultSpec(kind="message", action="delay", stream=SETPOINTS, controller="puma",
                     delay_ms=2 * age_ms, duration_s=1.0)
    _inject(run, "delay beyond the max age", spec, held=True, settle_s=0.5, expect="watchdog",
            counters={"rejected_stale": 1})


def jitter(run: FaultRun) -> None:
    p = run.cfg.emulator.setpoint_period_s * 1e3
    spec = FaultSpec(kind="message", action="delay", stream=SETPOINTS, delay_ms=2 * p,
                     jitter_ms=2 * p, duration_s=2.0, seed=7)
    _inject(run, "delay and jitter", spec, counters={"rejected_stale": 1})


def reorder(run: FaultRun) -> None:
    spec = FaultSpec(kind="message", action="reorder", stream=SETPOINTS, probability=0.3,
                     duration_s=2.0, seed=11)
    _inject(run, "reorder", spec, counters={"rejected_stale": 1})


def duplicate(run: FaultRun) -> None:
    spec = FaultSpec(kind="message", action="duplicate", stream=SETPOINTS, probability=0.3,
                     duration_s=2.0, seed=13)
    _inject(run, "duplicate", spec, counters={"rejected_stale": 1})


def corrupt(run: FaultRun) -> None:
    spec = FaultSpec(kind="message", action="corrupt", stream=SETPOINTS, probability=0.2,
                     duration_s=2.0, seed=17)
    _inject(run, "corrupt", spec, counters={"rejected_invalid": 1})


def infeasible(run: FaultRun) -> None:
    """A compromised servo_comm session sends set-points no controller may apply."""
    run.moving(1.0)
    model = models.get("hand-arm")
    sl = msg.CONTROLLER_SLICES["puma"]
    lo, hi, vmax = model.qlim[0, sl], model.qlim[1, sl], model.qdot_max[sl]
    with run.op.lock:
        q_now = np.asarray(run.op.controllers["puma"]["hold_q"], dtype=float)
    kinds: list[tuple[str, np.ndarray, np.ndarray]] = [
        ("+2.5 rad step", np.clip(q_now + 2.5, lo, hi), np.zeros(6)),
        ("twice the velocity limit", q_now, 2 * vmax),
        ("out of limits", hi + 0.1, np.zeros(6)),
    ]
    mark = run.begin("infeasible commands", "step +2.5 rad, 2x velocity, out of limits, "
                     "NaN/Inf at 1 kHz (as servo_comm)",
                     counters={"rejected_limits": 1, "rejected_invalid": 1})
    stream = keys.stream(SETPOINTS)
    limits = invalid = 0
    with run.session_as("servo_comm") as zs:
        pub = session.declare_publisher(zs, stream, keys.key(run.cfg.bus.deployment, stream,
                                                             "puma"))
        enc = codec.Encoder(msg.SETPOINT, "servo_comm/rogue", joints=6)
        for _, q, qdot in kinds:
            limits += _at_rate(lambda q=q, qdot=qdot: pub.put(enc.encode(
                {"controller": "puma", "q": q, "qdot": qdot})), 1000.0, 0.3)
        for bad in (np.nan, np.inf):  # the encoder checks nothing unless asked: a broken sender
            q = q_now.copy()
            q[0] = bad
            invalid += _at_rate(lambda q=q: pub.put(enc.encode(
                {"controller": "puma", "q": q, "qdot": np.zeros(6)})), 1000.0, 0.3)
        pub.undeclare()
    mark.notes.append(f"{limits + invalid} sent")
    # every one refused (a DROP stream may lose a few on a loaded machine: 90 %)
    mark.counters.update(rejected_limits=int(0.9 * limits), rejected_invalid=int(0.9 * invalid))
    run.end(mark, settle_s=0.5)


def hostile(run: FaultRun) -> None:
    """Garbage at 1 kHz on the live command keys, from sessions allowed to publish there."""
    run.moving(1.0)
    d = run.cfg.bus.deployment
    rng = np.random.default_rng(3)
    payloads = [bytes(rng.integers(0, 256, 40, dtype=np.uint8)),  # random bytes
                msgpack.packb({"v": 1, "sender": "x", "q": "not an array"}),  # wrong schema
                msgpack.packb([1, 2, 3]),  # not a map
                b"\xc1" * 8,  # never used msgpack byte
                msgpack.packb({"v": 1})[:-1],  # cut short
                bytes(70000)]  # oversized: dropped by zenoh (MAX_MESSAGE_BYTES)
    mark = run.begin("hostile payloads", "random, wrong-schema, truncated, oversized bytes at "
                     "1 kHz on ctrl/*/setpoint, sys/setpoint, ops/command",
                     counters={"rejected_invalid": 1})
    sent = 0
    targets = (("servo_comm", [keys.key(d, keys.stream(SETPOINTS), c)
                               for c in msg.CONTROLLERS]),
               ("kinematics", [keys.key(d, keys.stream("sys/setpoint"))]),
               ("operator", [keys.key(d, keys.stream("ops/command"))]))
    for role, key_exprs in targets:
        with run.session_as(role) as zs:
            pubs = [zs.declare_publisher(k) for k in key_exprs]
            garbage = iter(payloads * 1000)
            n = _at_rate(lambda pubs=pubs, garbage=garbage: [
                pub.put(next(garbage)) for pub in pubs], 1000.0, 0.7)
            sent += len(pubs) * n
            if role == "servo_comm":  # what the controllers count: all but the oversized
                # ones, which zenoh drops at the link (session.MAX_MESSAGE_BYTES)
                mark.counters["rejected_invalid"] = int(0.9 * len(pubs) * n * 5 / 6)
            for pub in pubs:
                pub.undeclare()
    mark.notes.append(f"{sent} sent")
    run.end(mark, settle_s=0.5)


def _at_rate(action: Callable[[], None], hz: float, seconds: float) -> int:
    """Call `action` at `hz` for `seconds` (absolute deadlines); how many times."""
    period, n = 1.0 / hz, 0
    start = time.monotonic()
    while (now := time.monotonic()) - start < seconds:
        action()
        n += 1
        time.sleep(max(0.0, start + n * period - now))
    return n


def kill_restart(name: str) -> Callable[[FaultRun], None]:
    def scenario(run: FaultRun) -> None:
        run.moving(1.0)
        hb = TIMEOUT_PERIODS / run.cfg.bus.heartbeat_hz * 1e3
        mark = run.begin(f"SIGKILL + restart {name}", f"SIGKILL {name}, restart",
                         expect="", max_ms=hb)  # any fault: lost, silent, watchdog
        mark.inject_ns = time.monotonic_ns()
        try:
            _kill_and_restart(run, name)
            time.sleep(0.5)
            mode = run.op.mode()
            mark.notes.append(f"after the restart: {mode or 'no status'}")
            mark.live_ok = mode == "SAFE_HOLD"  # awaiting the reset, nothing moves
            run.ready()
            mark.notes.append("reset: READY")
        except (TimeoutError, LaunchError) as e:
            mark.live_ok = False
            mark.notes.append(str(e))
        run.end(mark, settle_s=0.2)
    return scenario


def _kill_and_restart(run: FaultRun, name: str) -> None:
    """SIGKILL `name`, see the system hold and its token go, restart it, see it back."""
    run.system.processes[name].signal(signal.SIGKILL)
    run.held_within(2.0)
    run.op.wait(lambda o: name not in o.alive, 5.0, f"{name}'s token gone", run.system.check)
    run.system.check()  # notes the death
    run.system.restart(name)
    run.op.wait(lambda o: name in o.alive, UP_TIMEOUT_S, f"{name} back up", run.system.check)


def _usage(pid: int) -> tuple[int, int]:
    """(resident memory in kB, open files) of a process (Linux /proc)."""
    status = Path(f"/proc/{pid}/status").read_text(encoding="utf-8")
    rss = next(int(line.split()[1]) for line in status.splitlines()
               if line.startswith("VmRSS:"))
    return rss, len(os.listdir(f"/proc/{pid}/fd"))


def restart_cycles(run: FaultRun) -> None:
    """The boards killed and restarted in turn, `run.cycles` times: the processes that stay
    up (the router above all, which sees every session come and go) keep their memory and
    their open files within 5 %. The recorder's memory is shown, not judged: it holds the
    backlog the restarts' CPU load leaves it (it runs at the lowest priority)."""
    run.ready()
    stay = ("router", "emulator", "servo_comm")
    before = {p: _usage(run.system.processes[p].pid) for p in (*stay, "recorder")}
    mark = run.begin(f"{run.cycles} kill/restart cycles", f"SIGKILL + restart kinematics and "
                     f"force_acq in turn, {run.cycles} times", expect="")
    try:
        for i in range(run.cycles):
            _kill_and_restart(run, ("kinematics", "force_acq")[i % 2])
            run.ready()
        after = {p: _usage(run.system.processes[p].pid) for p in (*stay, "recorder")}
        rss = {p: after[p][0] / before[p][0] - 1.0 for p in stay}
        fds = {p: after[p][1] / before[p][1] - 1.0 for p in stay}
        worst_rss, worst_fds = max(rss, key=lambda p: rss[p]), max(fds, key=lambda p: fds[p])
        recorder = after["recorder"][0] / before["recorder"][0] - 1.0
        mark.notes.append(f"memory {rss[worst_rss] * 100:+.1f} % at most ({worst_rss}), open "
                          f"files {fds[worst_fds] * 100:+.1f} % at most ({worst_fds}); "
                          f"recorder memory {recorder * 100:+.1f} %")
        mark.live_ok = max(rss.values()) <= 0.05 and max(fds.values()) <= 0.05
    except (TimeoutError, LaunchError) as e:
        mark.live_ok = False
        mark.notes.append(str(e))
    run.end(mark, settle_s=0.2)


def partition(label: str, duration_s: float) -> Callable[[FaultRun], None]:
    """The emulator's host cut off from the router (its veth link down) for `duration_s`:
    the controllers' own watchdog trips at its tick, nothing stale is applied after the
    heal; the system is back after a reset (the emulator restarted if its session, past
    zenoh's lease, does not come back)."""
    def scenario(run: FaultRun) -> None:
        host = run.system.hosts.get("emulator")
        if host is None:
            raise LaunchError("partition scenarios need the emulator on its own host "
                              "(handarm faults --partition, as root)")
        run.moving(1.0)
        with run.op.lock:
            before = {c: int(m["tick"]) for c, m in run.op.controllers.items()}
        # the controllers' watchdog trips at its tick (what servo_comm sees first may be the
        # heartbeat); the emulator's messages meanwhile are cut off, not lost by the recorder
        mark = run.begin(f"partition {label}", f"the emulator's host cut off for {label}",
                         expect="", reference="fault_tick", max_ticks=run.watchdog_ticks + 1,
                         faulted="*")
        host.partition()
        try:
            time.sleep(duration_s)
        finally:
            host.heal()
        run.held_within(5.0)
        try:
            # the statuses of the hardware that was cut off, sent after the heal, carry its
            # own trip tick: the judge needs one (an older status is no proof)
            with contextlib.suppress(TimeoutError):
                run.op.wait(lambda o: o.mode() == "SAFE_HOLD" and "emulator" in o.alive and
                            all(c in o.controllers and o.controllers[c]["tick"] > t and
                                o.controllers[c]["fault_tick"] > 0
                                for c, t in before.items()),
                            20.0, "the emulator back", run.system.check)
                time.sleep(0.3)  # a few more statuses (10 Hz), for the recorder too
            # past zenoh's lease (10 s) the emulator's session comes back, but the system
            # did not run again (the controllers' watchdog kept tripping; not yet understood):
            # its link to the hardware is re-made, as a real deployment would re-init it
            if "emulator" not in run.op.alive or duration_s > LEASE_S:
                mark.notes.append("the emulator restarted (its session outlived the lease)"
                                  if "emulator" in run.op.alive else
                                  "the emulator did not come back: restarted")
                run.system.restart("emulator")
                run.op.wait(lambda o: "emulator" in o.alive, UP_TIMEOUT_S, "emulator up",
                            run.system.check)
            run.ready()
            mark.notes.append("after the heal and a reset: READY")
        except (TimeoutError, LaunchError) as e:
            mark.live_ok = False
            mark.notes.append(str(e))
        run.end(mark, settle_s=0.5)
    return scenario


PARTITIONS = {"partition-50ms": partition("50 ms", 0.05),
              "partition-500ms": partition("500 ms", 0.5),
              "partition-15s": partition("15 s", 15.0)}


def reflex(run: FaultRun) -> None:
    spec = FaultSpec(kind="sensor", action="spike", sensor="tip1",
                     magnitude=2 * run.cfg.supervisor.force_acq.reflex_N, count=1)
    _inject(run, "force spike (reflex)", spec, held=True, settle_s=0.5, expect="force reflex",
            reference="spike", max_ticks=2 * run.every)


def frozen(run: FaultRun) -> None:
    n = run.cfg.supervisor.force_acq.frozen_samples
    _inject(run, "force sensor frozen", FaultSpec(kind="sensor", action="frozen", sensor="tip1"),
            held=True, settle_s=0.5, expect="frozen", reference="first_sample",
            max_ticks=(n + 1) * run.every)


def sensors_silent(run: FaultRun) -> None:
    n = run.cfg.supervisor.kinematics.forces_max_age
    _inject(run, "force sensors silent", _drop("sensors/raw"), held=True, settle_s=0.5,
            expect="stale", reference="last_sample", max_ticks=(n + 1) * run.every)


def flood(run: FaultRun) -> None:
    """kinematics stopped, its last set-point replayed at 10x its rate by a session with its
    credentials: duplicates never feed the watchdog."""
    run.moving(1.0)
    d = run.cfg.bus.deployment
    captured: list[bytes] = []
    sp = keys.stream("sys/setpoint")
    with run.session_as("recorder") as zr:  # the one role that may listen to set-points
        sub = zr.declare_subscriber(keys.key(d, sp),
                                    lambda s: captured.append(s.payload.to_bytes()))
        end = time.monotonic() + 2.0
        while not captured and time.monotonic() < end:
            time.sleep(0.01)
        sub.undeclare()
    if not captured:
        raise LaunchError("flood: no set-point of kinematics seen within 2 s")
    mark = run.begin("flood of replays (10x)", "SIGSTOP kinematics; its last set-point "
                     "replayed at 10 kHz", expect="watchdog", reference="last_applied",
                     max_ticks=run.watchdog_ticks + 1)
    mark.inject_ns = time.monotonic_ns()
    kin = run.system.processes["kinematics"]
    kin.signal(signal.SIGSTOP)
    try:
        with run.session_as("kinematics") as zs:
            pub = session.declare_publisher(zs, sp, keys.key(d, sp))
            payload = captured[-1]
            sent = _at_rate(lambda: pub.put(payload), 10_000.0, 0.5)
            pub.undeclare()
        mark.notes.append(f"{sent} replays sent")
    finally:
        kin.signal(signal.SIGCONT)
    run.held_within(1.0)
    run.end(mark, settle_s=0.3)


def rogue_sessions(run: FaultRun) -> None:
    """A wrong password and an unknown user are refused; a monitor's puts go nowhere."""
    if run.system.users is None:
        raise LaunchError("rogue sessions need the secured bus (run without --insecure)")
    run.moving(1.0)
    mark = run.begin("rogue sessions", "wrong password, unknown user; 1000 puts on "
                     "ctrl/puma/setpoint as monitor")
    for role, password in (("servo_comm", "wrong"), ("intruder", "guess")):
        try:
            with run.session_as(role, password):
                mark.live_ok = False
                mark.notes.append(f"{role}/{password}: ADMITTED")
        except session.SessionError:
            mark.notes.append(f"{role}: refused")
    before = run.counters().get("puma", {})
    d = run.cfg.bus.deployment
    with run.session_as("monitor") as zs:
        pub = zs.declare_publisher(keys.key(d, keys.stream(SETPOINTS), "puma"))
        for _ in range(1000):
            pub.put(b"\x00" * 16)
        pub.undeclare()
    time.sleep(0.3)
    after = run.counters().get("puma", {})
    delta = after.get("rejected_invalid", 0) - before.get("rejected_invalid", 0)
    mark.notes.append(f"monitor's puts delivered: {delta}")
    mark.live_ok = mark.live_ok and delta == 0
    run.end(mark, settle_s=0.2)


def no_fault(run: FaultRun) -> None:
    """Lines back and forth for `run.soak_s` s: no fault may be detected."""
    run.moving(0.2)
    mark = run.begin("no fault", f"nothing: lines back and forth for {run.soak_s:g} s")
    end = time.monotonic() + run.soak_s
    line_s = run.cfg.scenarios.puma_finger_line
    false: list[str] = []
    while (left := end - time.monotonic()) > 0:
        time.sleep(min(left, line_s.duration_s + line_s.hold_s))
        if time.monotonic() >= end:
            break
        if run.op.mode() == "SAFE_HOLD":  # a false fault: counted, reset, and on (a soak)
            false.append(str((run.op.status or {}).get("fault", "?")))
        run.moving(0.0)  # the next line
    if false:
        kinds = ", ".join(f"{n} x {f}" for f, n in Counter(false).most_common())
        mark.notes.append(f"{len(false)} false faults seen live ({kinds})")
    run.end(mark, settle_s=0.0)


SCENARIOS: dict[str, Callable[[FaultRun], None]] = {
    "no-fault": no_fault, "stall": stall, "loss": loss, "burst-below": burst_below,
    "burst-at": burst_at, "delay": delay, "jitter": jitter, "reorder": reorder,
    "duplicate": duplicate, "corrupt": corrupt, "infeasible": infeasible, "hostile": hostile,
    "reflex": reflex, "frozen": frozen, "sensors-silent": sensors_silent, "flood": flood,
    "rogue-sessions": rogue_sessions,
    **{f"kill-{n}": kill_restart(n) for n in ("kinematics", "force_acq", "servo_comm",
                                              "emulator")},
    "restart-cycles": restart_cycles,
    **PARTITIONS,
}


# ---------------------------------------------------------------------------------- judging


@dataclass
class Window:
    """What the recording holds of one scenario's window."""

    states: dict[str, list[dict[str, Any]]] = field(default_factory=lambda: defaultdict(list))
    statuses: dict[str, list[dict[str, Any]]] = field(default_factory=lambda: defaultdict(list))
    system: list[dict[str, Any]] = field(default_factory=list)
    reports: list[dict[str, Any]] = field(default_factory=list)
    truth: list[dict[str, Any]] = field(default_factory=list)
    sensors: list[dict[str, Any]] = field(default_factory=list)
    seqs: dict[tuple[str, str, int], list[int]] = field(default_factory=lambda: defaultdict(list))


def read_windows(path: Path, marks: list[Mark]) -> list[Window]:
    """One pass over the recording: each message into the window of its send time."""
    marks = sorted(marks, key=lambda m: m.t0_ns)
    starts = [m.t0_ns for m in marks]
    windows = [Window() for _ in marks]
    for topic, _, m in recording.messages(path):
        if not m.keys() >= HEADER_KEYS:
            continue  # a liveliness token's put or delete, a corrupted message
        i = bisect.bisect_right(starts, m["t_ns"]) - 1
        if i < 0 or m["t_ns"] > marks[i].t1_ns:
            continue
        w = windows[i]
        kind = topic.split("/", 2)[2]
        w.seqs[(topic, m["sender"], m["epoch"])].append(m["seq"])
        if kind.startswith("ctrl/"):
            c = kind.split("/")[1]
            if kind.endswith("/state"):
                w.states[c].append(m)
            elif kind.endswith("/status"):
                w.statuses[c].append(m)
        elif kind == "sys/status":
            w.system.append(m)
        elif kind.startswith("sys/fault/"):
            w.reports.append(m)
        elif kind == "truth":
            w.truth.append(m)
        elif kind == "sensors/raw":
            w.sensors.append(m)
    return windows


def _lost(w: Window, faulted: str) -> int:
    """Sequence gaps of what the recorder received (but on the stream a fault thinned)."""
    lost = 0
    pattern = faulted.replace("{controller}", "*")
    for (topic, _, _), seqs in w.seqs.items():
        if faulted and fnmatch.fnmatch(topic.split("/", 2)[2], pattern):
            continue
        s = np.unique(np.asarray(seqs))
        lost += int(s[-1] - s[0] + 1 - len(s)) if len(s) else 0
    return lost


def _wrongly_applied(w: Window, max_age_ns: int) -> tuple[int, list[str]]:
    """Set-points the states show applied while holding, out of order, twice or too old;
    and any non-finite position command (NaN must never reach the PD law)."""
    wrong, why = 0, []
    for c, states in w.states.items():
        states = sorted(states, key=lambda m: m["t_ns"])
        prev: dict[str, Any] | None = None
        held = False
        for m in states:
            if not np.all(np.isfinite(m["q_cmd"])):
                wrong += 1
                why.append(f"{c} tick {m['tick']}: non-finite q_cmd")
            if prev is not None and m["epoch"] == prev["epoch"] and (
                    m["setpoint_seq"], m["setpoint_origin_ns"]) != (
                    prev["setpoint_seq"], prev["setpoint_origin_ns"]) and m["setpoint_seq"]:
                problem = ""
                if held and m["mode"] != "RUNNING":
                    problem = "applied in safe hold"
                elif m["setpoint_origin_ns"] <= prev["setpoint_origin_ns"] and \
                        prev["setpoint_seq"]:
                    problem = "out of order or twice"
                elif max_age_ns and m["setpoint_rx_ns"] - m["setpoint_origin_ns"] > max_age_ns:
                    problem = f"{(m['setpoint_rx_ns'] - m['setpoint_origin_ns']) / 1e6:.1f} " \
                              "ms old"
                if problem:
                    wrong += 1
                    why.append(f"{c} tick {m['tick']}: {problem}")
            held = m["mode"] == "SAFE_HOLD" or (held and m["mode"] != "READY")
            prev = m
    return wrong, why[:3]


def _limit_excess(w: Window) -> float:
    if not w.truth:
        return 0.0
    model = models.get("hand-arm")
    q = np.array([m["q"] for m in w.truth])
    return float(max(0.0, np.max(q - model.qlim[1]), np.max(model.qlim[0] - q)))


def _counter_deltas(w: Window) -> dict[str, int]:
    out: dict[str, int] = defaultdict(int)
    for statuses in w.statuses.values():
        first, last = statuses[0], statuses[-1]
        if first["epoch"] != last["epoch"]:
            continue  # the emulator restarted: its counters did too
        for k, v in last.items():
            if k.startswith(("rejected", "received", "applied", "overruns")):
                out[k] += int(v) - int(first[k])
    return dict(out)


def _first_hold(w: Window, after_ns: int) -> tuple[int | None, str, dict[str, Any] | None]:
    """(time, fault, the first controller state in SAFE_HOLD) after `after_ns`."""
    t_sys, fault = None, ""
    for m in w.system:  # the first hold's time, its fault as last named (servo_comm refines)
        if m["t_ns"] >= after_ns and m["mode"] == "SAFE_HOLD":
            t_sys = t_sys or m["t_ns"]
            fault = m["fault"]
        elif t_sys is not None:
            break
    state = min((m for states in w.states.values() for m in states
                 if m["t_ns"] >= after_ns and m["mode"] == "SAFE_HOLD"),
                key=lambda m: m["t_ns"], default=None)
    times = [t for t in (t_sys, None if state is None else state["t_ns"]) if t is not None]
    return (min(times) if times else None), fault, state


def _reference(mark: Mark, w: Window, hold: Event,
               cfg: config.Config) -> tuple[Event | None, Event | None]:
    """(the reference event, the detection event) of the mark (see Mark.reference): the
    last applied set-point -> the first state in safe hold; the spiked sample -> the first
    state in safe hold; the first faulted / the last delivered sample -> the fault report."""
    if mark.reference == "fault_tick":  # the controller's own count: no state may have got out
        # ... of the hardware that ran before the fault (not of one restarted since)
        status = next((m for statuses in w.statuses.values() for m in statuses
                       if m["t_ns"] >= mark.inject_ns and m["fault_tick"] > 0 and
                       m["epoch"] == statuses[0]["epoch"]), None)
        if status is None:
            return None, None
        return ({"tick": status["setpoint_tick"], "t_ns": None},
                {"tick": status["fault_tick"], "t_ns": None})
    if mark.reference == "last_applied":
        c = hold["controller"]
        states = [m for m in sorted(w.states[c], key=lambda m: m["t_ns"])
                  if m["t_ns"] <= hold["t_ns"]]
        last = next((b for a, b in zip(states[-2::-1], states[::-1], strict=False)
                     if b["setpoint_seq"] != a["setpoint_seq"]), None)
        # the states come once per set-point period: the tick counts are the controller's own
        # (its status at the trip: the tick it applied the last set-point at, the trip's)
        trip = next((m for m in w.statuses[c] if m["t_ns"] >= hold["t_ns"] and
                     m["fault_tick"] > 0), None)
        if last is None or trip is None:
            return last, hold
        return ({**last, "tick": trip["setpoint_tick"]}, {**hold, "tick": trip["fault_tick"]})
    after = [m for m in w.sensors if m["t_ns"] >= mark.inject_ns]
    if mark.reference == "spike":
        reflex = cfg.supervisor.force_acq.reflex_N
        return next((m for m in after if np.max(np.abs(m["tips"])) > reflex), None), hold
    report = next((m for m in w.reports if m["t_ns"] >= mark.inject_ns), None)
    if report is None:
        return None, None
    if mark.reference == "first_sample":
        return (after[0] if after else None), report
    before = [m for m in w.sensors if m["t_ns"] <= report["t_ns"]]
    return (max(before, key=lambda m: m["tick"]) if before else None), report


def _hold_checks(w: Window, hold: dict[str, Any], cfg: config.Config) -> list[str]:
    """Braking within the decel limits until the command stops (or reaches a joint limit);
    drift < 1 mrad in hold."""
    problems = []
    p, tick_s = cfg.emulator, cfg.emulator.tick_s
    for c, states in w.states.items():
        limit = p.arm_decel_rad_s2 if c == "puma" else p.hand_decel_rad_s2
        # until its standstill: then the command snaps to the measured position, on purpose;
        # by tick, not by time: a late tick sends its state well before its status
        still_c = next((m["tick"] for m in w.statuses[c] if m["t_ns"] >= hold["t_ns"] and
                        m["standstill"]), None)
        braking = [m for m in sorted(states, key=lambda m: m["tick"])
                   if m["mode"] == "SAFE_HOLD" and m["t_ns"] >= hold["t_ns"] and
                   (still_c is None or m["tick"] < still_c)]  # its tick's state too
        qc = np.array([m["q_cmd"] for m in braking])
        ticks = np.array([m["tick"] for m in braking])
        if len(qc) < 3:
            continue
        # the states come once per set-point period (and at a mode change): the mean
        # velocities of two equal intervals of k ticks differ by at most limit * k ticks
        span = np.diff(ticks)[:, None] * tick_s
        v = np.diff(qc, axis=0) / span
        stopped = np.flatnonzero(np.all(np.abs(v) < 1e-9, axis=1))
        end = int(stopped[0]) if stopped.size else len(v)
        if end < 2:
            continue  # it was not moving
        same = span[1:end, 0] == span[:end - 1, 0]
        dv = np.abs(v[1:end]) - np.abs(v[:end - 1])
        # a command that reaches its joint limit stops there: the limit comes first (a long
        # watchdog's extrapolation can leave too little room to brake within the limit)
        qlim = p.controller_config(c).qlim
        at_limit = (qc[2:end + 1] <= qlim[0]) | (qc[2:end + 1] >= qlim[1])
        decel = (-np.where(at_limit, 0.0, dv) / span[1:end])[same]
        if decel.size and np.max(decel) > limit * 1.01 + 1e-9 / tick_s:
            problems.append(f"{c} braked at {np.max(decel):.2f} rad/s^2 (limit {limit:g})")
    stills = [next((m["t_ns"] for m in statuses if m["t_ns"] >= hold["t_ns"] and
                    m["standstill"]), None) for statuses in w.statuses.values()]
    if not stills or None in stills:
        problems.append("no standstill reported by every controller")
        return problems
    still = max(t for t in stills if t is not None)
    q = np.array([m["q"] for m in w.truth if m["t_ns"] >= still])
    if len(q) > 1:
        drift = float(np.max(np.abs(q - q[0])))
        if drift >= 1e-3:
            problems.append(f"drift in hold {drift * 1e3:.2f} mrad")
    return problems


def _longest_gap(w: Window, cfg: config.Config) -> str:
    """How long a running controller went without a newly applied set-point (the longest,
    and the 99.9th percentile, within stretches of RUNNING), and the safe holds."""
    gaps: list[int] = []
    for states in w.states.values():
        last = None
        for a, b in itertools.pairwise(sorted(states, key=lambda m: m["t_ns"])):
            if b["mode"] != "RUNNING" or a["mode"] != "RUNNING":
                last = None
            elif b["setpoint_seq"] != a["setpoint_seq"]:
                if last is not None:
                    gaps.append(b["tick"] - last)
                last = b["tick"]
    ms = cfg.emulator.tick_s * 1e3
    longest = max(gaps, default=0)
    p999 = float(np.percentile(gaps, 99.9)) if gaps else 0.0
    holds = sum(1 for a, b in itertools.pairwise(w.system)
                if b["mode"] == "SAFE_HOLD" and a["mode"] != "SAFE_HOLD")
    return f"longest command gap {longest * ms:.0f} ms (p99.9 {p999 * ms:.0f} ms, " \
           f"{len(gaps)} set-points); {holds} safe holds"


def judge(mark: Mark, w: Window, cfg: config.Config) -> Result:
    t_hold, fault, hold = _first_hold(w, mark.inject_ns)
    detected = t_hold is not None
    detection_ms = None if t_hold is None else (t_hold - mark.inject_ns) / 1e6
    max_age_ns = round(cfg.emulator.setpoint_max_age_s * 1e9)
    wrong, why = _wrongly_applied(w, max_age_ns)
    problems: list[str] = list(why)
    if not mark.live_ok:
        problems.append("live check failed")
    if mark.expect is None:
        if detected:
            problems.append(f"false fault: {fault or 'a controller held'}")
    elif not detected:
        problems.append("not detected")
    elif mark.expect and mark.expect not in fault and fault:
        problems.append(f"detected as {fault!r}, not {mark.expect}")
    details = list(mark.notes)
    if detected and mark.reference and hold is not None:
        ref, at = _reference(mark, w, hold, cfg)
        if ref is None or at is None:
            problems.append(f"reference event {mark.reference} not in the recording")
        else:
            ticks = at["tick"] - ref["tick"]
            if ref["t_ns"] is not None:
                detection_ms = (at["t_ns"] - ref["t_ns"]) / 1e6  # from the fault's onset
            details.append(f"{ticks} ticks after {mark.reference.replace('_', ' ')}")
            if mark.max_ticks is not None and ticks > mark.max_ticks:
                problems.append(f"{ticks} ticks > {mark.max_ticks}")
    if detected and mark.max_ms is not None and detection_ms is not None and \
            detection_ms > mark.max_ms:
        problems.append(f"detected after {detection_ms:.0f} ms > {mark.max_ms:.0f} ms")
    deltas = _counter_deltas(w)
    for name, least in mark.counters.items():
        details.append(f"{name} +{deltas.get(name, 0)}")
        if deltas.get(name, 0) < least:
            problems.append(f"{name} not counted")
    if mark.name == "command stall" and hold is not None:
        problems += _hold_checks(w, hold, cfg)
    if mark.name == "no fault":
        details.append(_longest_gap(w, cfg))
    excess = _limit_excess(w)
    if excess > 0:
        problems.append(f"joint limit exceeded by {excess:.4f} rad")
    if fault:
        details.append(fault)
    return Result(mark.name, mark.injected, detected, detection_ms, excess, wrong,
                  _lost(w, mark.faulted),
                  not problems and wrong == 0, "; ".join(problems + details)[:300])


# ---------------------------------------------------------------------------------- the command


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("faults", help="fault-injection scenarios against a launched system",
                       description=__doc__.split("\n\n")[0])
    p.add_argument("--only", metavar="NAMES", help="comma-separated scenarios (default: all: "
                   f"{', '.join(SCENARIOS)})")
    p.add_argument("--soak", type=float, metavar="S", help="run only the no-fault scenario, "
                   "this long")
    p.add_argument("--cycles", type=int, default=20, metavar="N",
                   help="kill/restart cycles of the restart-cycles scenario (default 20)")
    p.add_argument("--judge", type=Path, metavar="DIR", help="judge a finished run again "
                   "(its recording and marks.json); runs nothing")
    p.add_argument("--partition", action="store_true",
                   help="run the emulator on its own host (a network namespace; needs root) "
                   "and add the partition scenarios")
    p.add_argument("--insecure", action="store_true",
                   help="an open bus (no logins, no access control; rogue-sessions is skipped)")
    p.add_argument("--out", type=Path, metavar="DIR",
                   help="output directory (default: runs/faults-TIME)")
    p.add_argument("--json", action="store_true", help="print the results as one JSON object")
    add_config_options(p)
    p.set_defaults(func=cmd_faults)


def cmd_faults(args: argparse.Namespace) -> int:
    if args.judge is not None:
        results = judge_run(args.judge)
        print(json.dumps({"scenarios": [asdict(r) for r in results]}, indent=2) if args.json
              else text(results))
        return 0 if results and all(r.passed for r in results) else 1
    names = _names(args)
    if args.soak is not None and not args.soak > 0:
        raise ValueError(f"--soak must be > 0, got {args.soak}")
    out = args.out or Path("runs") / f"faults-{time.strftime('%Y%m%d-%H%M%S')}"
    if args.cycles < 1:
        raise ValueError(f"--cycles must be >= 1, got {args.cycles}")
    if args.partition and (why := netns.unavailable()) is not None:
        raise ValueError(f"--partition: {why}")
    if not args.partition and (wanted := [n for n in names if n in PARTITIONS]):
        raise ValueError(f"--only {', '.join(wanted)}: needs --partition")
    results, error = run_faults(names, args.config, args.overrides, out,
                                secure=not args.insecure, soak_s=args.soak,
                                cycles=args.cycles, partition=args.partition,
                                progress=not args.json)
    if args.json:
        print(json.dumps({"scenarios": [asdict(r) for r in results], "error": error,
                          "out": str(out)}, indent=2))
    else:
        print(text(results))
        print(f"recording and logs: {out}")
    if error:
        print(f"handarm faults: {error}", file=sys.stderr)
    return 0 if results and all(r.passed for r in results) and not error else 1


def _names(args: argparse.Namespace) -> list[str]:
    if args.soak is not None:
        return ["no-fault"]
    if not args.only:
        return [n for n in SCENARIOS if not (args.insecure and n == "rogue-sessions")
                and (args.partition or n not in PARTITIONS)]
    names = [n.strip() for n in args.only.split(",") if n.strip()]
    unknown = [n for n in names if n not in SCENARIOS]
    if unknown:
        raise ValueError(f"--only: unknown scenario(s) {', '.join(unknown)}; known: "
                         f"{', '.join(SCENARIOS)}")
    return names


def run_faults(names: list[str], config_path: Path | None, overrides: list[str], out: Path,
               *, secure: bool = True, soak_s: float | None = None, cycles: int = 20,
               partition: bool = False, progress: bool = True
               ) -> tuple[list[Result], str | None]:
    """Launch the system, run the scenarios, stop it, judge each from the recording."""
    base = config.load(config_path, overrides)
    all_overrides = [*OVERRIDES, *timing_overrides(base), *overrides]
    cfg = config.load(config_path, all_overrides)
    check_timing(cfg)
    config_args = ([] if config_path is None else ["--config", str(config_path)]) + [
        a for o in all_overrides for a in ("--set", o)]
    if (out / "recording.mcap").exists():
        raise ValueError(f"--out {out}: holds a run already: choose another directory")
    out.mkdir(parents=True, exist_ok=True)
    users = credentials.ensure(out / "users") if secure else None
    stop = StopFlag().install()
    system = System(config_args, out, users=users)
    if partition:
        system.hosts["emulator"] = netns.Host(1)
    line = ProgressLine() if progress else None
    marks: list[Mark] = []
    unexpected: list[str] = []
    error: str | None = None
    try:
        for host in system.hosts.values():
            host.create()
        compile_kernels(cfg, system.log)
        system.start(cfg.bus.deployment)
        with session.open_session(system.session_config()) as zs, \
                session.open_session(client_config(system.endpoint, users, None,
                                                   "injector")) as zi:
            run = FaultRun(system, cfg, zs, Injector(zi, cfg.bus.deployment,
                                                     sender=f"injector/{os.getpid()}"), stop)
            run.cycles = cycles
            if soak_s is not None:
                run.soak_s = soak_s
            try:
                system.wait_healthy(run.op)
                system.mark_cpu()
                system.tolerate_deaths = True
                for i, name in enumerate(names):
                    if stop.is_set():
                        raise LaunchError(f"interrupted (signal {stop.signal})")
                    if line:
                        line.update(f"faults: {name}", i / len(names))
                    SCENARIOS[name](run)
                if line:
                    line.update("faults: done", 1.0)
            except (LaunchError, TimeoutError) as e:
                error = str(e)
            except Exception as e:  # a bug: reported, and what ran is still judged
                error = f"{type(e).__name__}: {e}\n{traceback.format_exc()}"
            finally:
                marks = [m for m in run.marks if m.t1_ns]
                unexpected = list(run.unexpected)
                run.injector.close()
                run.op.close()
    except (LaunchError, netns.NetnsError) as e:
        error = str(e)
    finally:
        system.stop()
        for host in system.hosts.values():
            host.remove()
    if system.cpu_percent:  # the processes not restarted by a scenario
        system.log.info("CPU %% of a core while running: %s", ", ".join(
            f"{k} {v:.0f}" for k, v in system.cpu_percent.items()))
    if not system.recording.exists() or not marks:
        return [], error or "no scenario ran"
    (out / "marks.json").write_text(json.dumps({
        "config": None if config_path is None else str(config_path),
        "overrides": all_overrides, "marks": [
        asdict(m) for m in marks], "unexpected": unexpected}, indent=2) + "\n",
        encoding="utf-8")
    if line:
        line.update("reading the recording", 1.0)
    results = judge_run(out)
    (out / "faults.json").write_text(json.dumps(
        {"scenarios": [asdict(r) for r in results], "error": error,
         "cpu_percent": system.cpu_percent}, indent=2) + "\n", encoding="utf-8")
    return results, error


def judge_run(out: Path) -> list[Result]:
    """Judge a finished run from its recording and its marks.json (`--judge DIR`)."""
    try:
        saved = json.loads((out / "marks.json").read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise FileNotFoundError(f"{out / 'marks.json'}: not a `handarm faults` run") from None
    cfg = config.load(None if saved["config"] is None else Path(saved["config"]),
                      saved["overrides"])
    marks = sorted((Mark(**m) for m in saved["marks"]), key=lambda m: m.t0_ns)
    windows = read_windows(out / "recording.mcap", marks)
    results = [judge(m, w, cfg) for m, w in zip(marks, windows, strict=True)]
    unexpected = saved.get("unexpected", [])
    results.append(Result("between scenarios", "nothing (setting up each scenario)",
                          bool(unexpected), None, 0.0, 0, 0, not unexpected,
                          "; ".join(f"false fault: {f}" for f in unexpected)[:300]))
    return results


def text(results: list[Result]) -> str:
    rows = [[r.name, r.injected[:48], "yes" if r.detected else "no",
             "-" if r.detection_ms is None else f"{r.detection_ms:.1f}",
             f"{r.max_limit_excess_rad:.4f}", r.commands_wrongly_applied, r.messages_lost,
             "PASS" if r.passed else "FAIL"] for r in results]
    details = [f"  {r.name}: {r.detail}" for r in results if r.detail]
    return table(["scenario", "injected", "detected", "ms", "limit excess rad",
                  "wrongly applied", "lost", "result"], rows) + "\n" + "\n".join(details)
