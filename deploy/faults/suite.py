"""`handarm faults`: fault-injection scenarios against a launched system, judged with numbers.

One system is launched (router, recorder, emulator, three boards; fault injection enabled, a
secured bus unless --insecure), then the scenarios run one after the other. Each moves the
fingertip along a line (Figs. 11-13's task, back and forth), injects its fault mid-way
(`Injector`, signals, rogue sessions), watches the system's answer, then clears the fault
and resets. When every scenario has run, the system stops and the recording is read once:
each scenario is judged on its own time window (judge.py: detection, its time in ms and in
servo ticks, limit excess, commands wrongly applied, messages lost, passed). Exit status 1 if
any scenario failed.

Thresholds come from the configuration (watchdog, heartbeat, max ages, reflex); the CI run
may widen the watchdog to 100 ms (EtherCAT's default) on its shared cores, the benchmark
runs at 20 ms.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import signal
import sys
import time
import traceback
from collections import Counter
from collections.abc import Callable, Iterator
from dataclasses import asdict
from pathlib import Path
from typing import Any

import msgpack
import numpy as np
import zenoh

from handarm import config
from handarm.config import add_config_options
from handarm.console import ProgressLine
from handarm.deploy.ops.operator import Operator, client_config
from handarm.deploy.system import netns
from handarm.deploy.system.launch import (
    LaunchError,
    System,
    check_timing,
    compile_kernels,
    timing_overrides,
)
from handarm.deploy.system.processes import Process
from handarm.kinematics import models
from handarm.protocol import codec, credentials, keys, rate_limits, session
from handarm.protocol import messages as msg
from handarm.protocol.fault_spec import FaultSpec
from handarm.protocol.heartbeat import TIMEOUT_PERIODS
from handarm.runtime.signals import StopFlag
from handarm.supervisor.rate import decimation
from handarm.supervisor.task import Task, to_toml

from . import stalls
from .injector import Injector
from .judge import STALLS, Mark, Result, judge_run, text

OVERRIDES = ("emulator.held_object=false", "faults.enabled=true")
SETPOINTS = "ctrl/{controller}/setpoint"
RESET_TIMEOUT_S = 15.0
UP_TIMEOUT_S = 90.0  # a restarted board: imports, numba's cache, the solver's warm-up
LEASE_S = 10.0  # zenoh's default transport lease
# The attackers here are network writers: the router passes each at most 2x the loop's rate
# on a loop key (protocol/rate_limits.py); what the controllers' own checks do is measured
# well below that, at ATTACK_HZ (zenoh's downsampler drops a message that arrives sooner than
# 1/ceiling after the last it passed: the network's jitter brings some of them closer), so
# that every message reaches them
ATTACK_HZ = 200.0
INFEASIBLE_EACH = 300  # set-points of each infeasible kind, at ATTACK_HZ
SEQ_LEAD = 1_000_000  # how far ahead of the owner's sequence the infeasible ones run
HOSTILE_EACH = 700  # rounds of garbage per role, one payload on each of its keys, at ATTACK_HZ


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
    def session_as(self, role: str, password: str | None = None, loop: bool = False
                   ) -> Iterator[zenoh.Session]:
        """A session logged in as `role` (a rogue one with a wrong `password`); with `loop`,
        on the loop's unix socket (a compromised loop process), else over the network."""
        users = self.system.users
        login: dict[str, Any] = {}
        if users is not None:
            login = {"user": role,
                     "password": password or credentials.password(users, role)}
        endpoint = self.system.loop_endpoint if loop else self.system.endpoint
        zc = session.make_config("client", [endpoint], **login,
                                 connect_timeout_ms=2000,
                                 observer=role in keys.OBSERVER_ROLES)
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
    """A compromised servo_comm sends set-points no controller may apply: in the owner's
    name and epoch (any other is refused as foreign before the limits are looked at), its
    seqs far ahead of the last one applied (a refused set-point does not advance the
    sequence, so servo_comm's own go on being applied)."""
    run.moving(1.0)
    model = models.get("hand-arm")
    sl = msg.CONTROLLER_SLICES["puma"]
    lo, hi, vmax = model.qlim[0, sl], model.qlim[1, sl], model.qdot_max[sl]
    with run.op.lock:
        status = run.op.controllers["puma"]
        q_now = np.asarray(status["hold_q"], dtype=float)
        owner, owner_epoch = status["owner"], status["owner_epoch"]
    kinds: list[tuple[str, np.ndarray, np.ndarray]] = [
        ("+2.5 rad step", np.clip(q_now + 2.5, lo, hi), np.zeros(6)),
        ("twice the velocity limit", q_now, 2 * vmax),
        ("out of limits", hi + 0.1, np.zeros(6)),
    ]
    mark = run.begin("infeasible commands", "step +2.5 rad, 2x velocity, out of limits, "
                     f"NaN/Inf, {INFEASIBLE_EACH} each at {ATTACK_HZ:g} Hz (as servo_comm)",
                     counters={"rejected_limits": 1, "rejected_invalid": 1},
                     faulted=SETPOINTS)  # its sequence jumps ahead: not the recorder's gaps
    limits = invalid = 0
    with run.session_as("servo_comm", loop=True) as zs:  # servo_comm itself, compromised
        pub = session.Bus(zs, run.cfg.bus.deployment).publisher(keys.CTRL_SETPOINT, "puma")
        enc = codec.Encoder(msg.SETPOINT, owner, epoch=owner_epoch, joints=6)
        sub = zs.declare_subscriber(keys.key(run.cfg.bus.deployment, keys.CTRL_STATE, "puma"))
        # ahead of servo_comm's own for the whole attack (ATTACK_HZ is below its rate): each
        # one newer than the last applied, so the limits are what refuses it
        enc.seq = codec.decode(msg.CONTROLLER_STATE, sub.recv().payload.to_bytes(),
                               msg.CONTROLLER_JOINTS["puma"])["setpoint_seq"] + SEQ_LEAD
        sub.undeclare()
        for _, q, qdot in kinds:
            limits += _paced(lambda q=q, qdot=qdot: pub.put(enc.encode(
                {"controller": "puma", "q": q, "qdot": qdot})), ATTACK_HZ,
                count=INFEASIBLE_EACH)
        for bad in (np.nan, np.inf):  # the encoder checks nothing unless asked: a broken sender
            q = q_now.copy()
            q[0] = bad
            invalid += _paced(lambda q=q: pub.put(enc.encode(
                {"controller": "puma", "q": q, "qdot": np.zeros(6)})), ATTACK_HZ,
                count=INFEASIBLE_EACH)
        pub.undeclare()
    mark.notes.append(f"{limits + invalid} sent")
    # every one refused (a DROP stream may lose a few on a loaded machine: 90 %)
    mark.counters.update(rejected_limits=int(0.9 * limits), rejected_invalid=int(0.9 * invalid))
    run.end(mark, settle_s=0.5)


def hostile(run: FaultRun) -> None:
    """Garbage at ATTACK_HZ on the live command keys, from sessions allowed to publish
    there."""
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
                     f"{ATTACK_HZ:g} Hz on ctrl/*/setpoint, sys/setpoint, ops/command",
                     counters={"rejected_invalid": 1})
    sent = 0
    targets = (("servo_comm", [keys.key(d, keys.CTRL_SETPOINT, c) for c in msg.CONTROLLERS]),
               ("kinematics", [keys.key(d, keys.SYS_SETPOINT)]),
               ("operator", [keys.key(d, keys.OPS_COMMAND)]))
    for role, key_exprs in targets:
        with run.session_as(role) as zs:
            pubs = [zs.declare_publisher(k) for k in key_exprs]
            garbage = iter(payloads * 1000)
            n = _paced(lambda pubs=pubs, garbage=garbage: [
                pub.put(next(garbage)) for pub in pubs], ATTACK_HZ, count=HOSTILE_EACH)
            sent += len(pubs) * n
            if role == "servo_comm":  # what the controllers count: all but the oversized
                # ones, which zenoh drops at the link (session.MAX_MESSAGE_BYTES)
                mark.counters["rejected_invalid"] = int(0.9 * len(pubs) * n * 5 / 6)
            for pub in pubs:
                pub.undeclare()
    mark.notes.append(f"{sent} sent")
    run.end(mark, settle_s=0.5)


def _paced(action: Callable[[], None], hz: float, *, count: int | None = None,
           seconds: float | None = None) -> int:
    """Call `action` at up to `hz` until it was called `count` times or `seconds` passed;
    how many times. A call that comes late moves the next deadline rather than bursting
    to catch up (a burst on a DROP stream is lost at the link, not refused)."""
    period, n = 1.0 / hz, 0
    start = next_at = time.monotonic()
    while n != count and (seconds is None or time.monotonic() - start < seconds):
        action()
        n += 1
        now = time.monotonic()
        next_at = max(next_at + period, now)
        time.sleep(next_at - now)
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
    sp = keys.SYS_SETPOINT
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
            pub = session.Bus(zs, d).publisher(sp)
            payload = captured[-1]
            sent = _paced(lambda: pub.put(payload), 10_000.0, seconds=0.5)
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
        pub = zs.declare_publisher(keys.key(d, keys.CTRL_SETPOINT, "puma"))
        for _ in range(1000):
            pub.put(b"\x00" * 16)
        pub.undeclare()
    time.sleep(0.3)
    after = run.counters().get("puma", {})
    delta = after.get("rejected_invalid", 0) - before.get("rejected_invalid", 0)
    mark.notes.append(f"monitor's puts delivered: {delta}")
    mark.live_ok = mark.live_ok and delta == 0
    run.end(mark, settle_s=0.2)


def foreign_epoch(run: FaultRun) -> None:
    """One set-point at the Puma's current command, in servo_comm's name and with its login
    but a newer epoch (a restarted or forged servo_comm): refused and counted
    (rejected_foreign), never adopted; nothing is held."""
    run.moving(1.0)
    mark = run.begin("foreign epoch", "one ctrl/puma/setpoint as servo_comm, a newer epoch",
                     counters={"rejected_foreign": 1})
    d = run.cfg.bus.deployment
    with run.session_as("servo_comm") as zs:
        sub = zs.declare_subscriber(keys.key(d, keys.CTRL_STATE, "puma"))
        state = codec.decode(msg.CONTROLLER_STATE, sub.recv().payload.to_bytes(),
                             msg.CONTROLLER_JOINTS["puma"])
        sub.undeclare()
        forged = codec.Encoder(msg.SETPOINT, "servo_comm", joints=msg.CONTROLLER_JOINTS["puma"])
        pub = zs.declare_publisher(keys.key(d, keys.CTRL_SETPOINT, "puma"))
        pub.put(forged.encode({"controller": "puma", "q": state["q_cmd"],
                               "qdot": [0.0] * len(state["q_cmd"])},
                              origin_ns=state["origin_ns"]))
        pub.undeclare()
    run.end(mark, settle_s=1.0)


def _first(sub: Any, schema: Any, accept: Callable[[dict[str, Any]], bool], timeout: float,
           poll_s: float) -> dict[str, Any] | None:
    """The first message of `schema` on `sub` that `accept` takes (the others, and what does
    not decode, skipped), polled every `poll_s`; None if none comes within `timeout`."""
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        sample = sub.try_recv()
        if sample is None:
            time.sleep(poll_s)
            continue
        with contextlib.suppress(codec.ProtocolError):
            m = codec.decode(schema, sample.payload.to_bytes())
            if accept(m):
                return m
    return None


def reply_to(sub: Any, sender: str, seq: int, timeout: float = 5.0) -> dict[str, Any] | None:
    """The OperatorReply to (sender, seq) among what `sub` receives (None if none came)."""
    return _first(sub, msg.OPERATOR_REPLY,
                  lambda m: (m["to"], m["command_seq"]) == (sender, seq), timeout, 0.01)


def replayed_reset(run: FaultRun) -> None:
    """A reset is recorded as it leaves a hold; in the next hold (an operator estop) its exact
    bytes are sent again, and a reset under a new sender name with that hold's nonce: both
    refused with a reply, the system stays held; then the operator's own reset is taken."""
    d = run.cfg.bus.deployment
    with run.session_as("recorder") as rec, run.session_as("operator") as zs:
        bus = session.Bus(zs, d)
        sent = session.Bus(rec, d).subscriber(keys.OPS_COMMAND)  # what a recording holds
        replies = bus.subscriber(keys.OPS_REPLY)
        run.moving(0.5)
        run.op.request("estop", "faults: a hold to record a reset in")
        run.op.wait(lambda o: o.mode() == "SAFE_HOLD", 5.0, "safe hold", run.system.check)
        with run.op.lock:
            nonce = int((run.op.status or {}).get("reset_nonce", 0))
        run.moving(1.0)  # resets, and runs again
        recorded = [p for s in iter(sent.try_recv, None) if (p := s.payload.to_bytes())
                    and codec.decode(msg.OPERATOR_COMMAND, p)["command"] == "reset"]
        mark = run.begin("replayed reset", "an earlier hold's reset: its bytes, and its nonce "
                         "under another name", expect="operator estop")
        run.op.request("estop", "faults: the hold a replay must not leave")
        run.held_within(2.0)
        time.sleep(0.5)  # at standstill: a reset with this hold's nonce would be taken
        while replies.try_recv() is not None:
            pass
        pub = zs.declare_publisher(bus.key(keys.OPS_COMMAND))
        refused = 0
        for payload in recorded[-1:]:
            pub.put(payload)
            r = reply_to(replies, run.op.sender, codec.decode(msg.OPERATOR_COMMAND, payload)["seq"])
            refused += r is not None and not r["accepted"]
            mark.notes.append(f"recorded bytes: {'no reply' if r is None else r['detail']}")
        forged = codec.Encoder(msg.OPERATOR_COMMAND, "operator/replayer")
        pub.put(forged.encode({"command": "reset", "argument": "", "nonce": nonce}))
        r = reply_to(replies, "operator/replayer", 1)
        refused += r is not None and not r["accepted"]
        mark.notes.append(f"old nonce: {'no reply' if r is None else r['detail']}")
        pub.undeclare()
        time.sleep(0.5)
        held = run.op.mode() == "SAFE_HOLD"
        mark.notes.append(f"{refused} of 2 refused, system {run.op.mode()}")
        mark.live_ok = refused == 2 and held and len(recorded) > 0
    run.end(mark, settle_s=0.2)


STALL_READER_S = 5.0  # how long the stalled reader reads nothing
FLOOD_S = 3.0  # the running flood's length


def tool_config(endpoint: str, users: Path | None, role: str, tls_ca: Path | None = None
                ) -> zenoh.Config:
    """A client of `role`'s login (on a secured bus: `users`) configured as a third-party
    tool would be: zenoh's defaults, nothing of this project's (no observer option, no link
    settings)."""
    conf = zenoh.Config()
    entries: list[tuple[str, Any]] = [("mode", "client"), ("connect/endpoints", [endpoint]),
                                      ("scouting/multicast/enabled", False)]
    if users is not None:
        entries += [("transport/auth/usrpwd/user", role),
                    ("transport/auth/usrpwd/password", credentials.password(users, role))]
    if tls_ca is not None:
        entries.append(("transport/link/tls/root_ca_certificate", str(tls_ca)))
    for path, value in entries:
        conf.insert_json5(path, json.dumps(value))
    return conf


def _plain_config(run: FaultRun, role: str) -> zenoh.Config:
    """`tool_config` on the launched system."""
    tls = run.system.tls
    return tool_config(run.system.endpoint, run.system.users, role,
                       None if tls is None else tls.ca)


def flood_puts(pub: Any, payload: bytes, hz: float, seconds: float) -> int:
    """`payload` on `pub` at `hz` for `seconds`, what is due put in bursts (a flood keeps its
    rate on a loaded machine); how many were sent."""
    sent, start = 0, time.monotonic()
    while (t := time.monotonic() - start) < seconds:
        for _ in range(int(t * hz) - sent):
            pub.put(payload)
            sent += 1
        time.sleep(0.001)
    return sent


def stalled_reader(run: FaultRun) -> None:
    """A monitor-login session, opened as any tool would be, subscribes to everything a
    monitor may read and reads none of it while a line runs: the router sends to it as DROP
    (it is not on the loop's unix socket); no fault, nothing lost on the loop."""
    run.moving(0.5)
    d = run.cfg.bus.deployment
    mark = run.begin("stalled reader", f"a monitor-login session reading nothing for "
                     f"{STALL_READER_S:g} s")
    with session.open_session(_plain_config(run, "monitor")) as zs:
        subs = [zs.declare_subscriber(k, zenoh.handlers.FifoChannel(1))
                for k in keys.subscriptions(d, "monitor")]
        time.sleep(STALL_READER_S)
        mark.notes.append(f"system {run.op.mode()} after {STALL_READER_S:g} s")
        mark.live_ok = run.op.mode() == "RUNNING"
        for sub in subs:
            sub.undeclare()
    run.end(mark, settle_s=0.3)


def flood_running(run: FaultRun) -> None:
    """With servo_comm's login, servo_comm's newest Puma set-point again and again at 10x the
    set-point rate while the line runs: the router lets a network writer through at twice the
    rate at most (protocol/rate_limits.py), the controller refuses those as stale, the
    watchdog never trips (servo_comm's own set-points come through)."""
    run.moving(0.5)
    d = run.cfg.bus.deployment
    key = keys.key(d, keys.CTRL_SETPOINT, "puma")
    with run.session_as("recorder") as zr:  # the one role that may listen to set-points
        sub = zr.declare_subscriber(key, zenoh.handlers.RingChannel(1))
        payload = sub.recv().payload.to_bytes()
        sub.undeclare()
    rate = 1.0 / run.cfg.emulator.setpoint_period_s
    before = run.counters().get("puma", {})
    mark = run.begin("flood while running (10x)", f"{10 * rate:g}/s of a stale Puma set-point "
                     f"for {FLOOD_S:g} s (as servo_comm)")
    with session.open_session(_plain_config(run, "servo_comm")) as zs:
        pub = zs.declare_publisher(key)
        sent = flood_puts(pub, payload, 10 * rate, FLOOD_S)
        pub.undeclare()
    time.sleep(0.5)
    after = run.counters().get("puma", {})
    refused = sum(after.get(k, 0) - before.get(k, 0) for k in ("rejected_stale",
                                                                 "rejected_foreign"))
    ceiling = rate_limits.CEILING * rate * FLOOD_S
    mark.notes.append(f"{sent} sent, {refused} reached the controller (ceiling {ceiling:g})")
    mark.live_ok = sent >= 5 * rate * FLOOD_S and 0 < refused <= 1.1 * ceiling
    run.end(mark, settle_s=0.3)


MALFORMED_EACH = 28  # malformed payloads on each board input


def malformed_inputs(run: FaultRun) -> None:
    """Malformed payloads on the boards' inputs, from the logins allowed to publish there:
    sys/setpoint (servo_comm's, a FIFO: every one counted), sys/state (kinematics' and
    force_acq's newest-wins input: those read are counted), ops/command (every board's):
    nothing moves, nothing holds, and each board's InputStatus counts them."""
    run.moving(1.0)
    d = run.cfg.bus.deployment
    bad = [b"\xc1" * 12, codec.seal(msgpack.packb({"v": 1})), b"\x80" * 5000,
           b""] * (MALFORMED_EACH // 4)
    roles = ("servo_comm", "kinematics", "force_acq")
    before = {role: run.op.refused_total(role) for role in roles}
    mark = run.begin("malformed inputs", f"{len(bad)} malformed payloads on each of "
                     "sys/setpoint, sys/state and ops/command")
    with run.session_as("monitor") as watch:
        states = watch.declare_subscriber(keys.key(d, keys.SYS_STATE),
                                          zenoh.handlers.RingChannel(1))
        for role, stream in (("kinematics", keys.SYS_SETPOINT), ("servo_comm", keys.SYS_STATE),
                             ("operator", keys.OPS_COMMAND)):
            with run.session_as(role) as zs:
                pub = zs.declare_publisher(keys.key(d, stream))
                for payload in bad:
                    if stream is keys.SYS_STATE:  # just after a real state: read before the
                        _next_state(states)  # next one overwrites it
                    pub.put(payload)
                    time.sleep(1.0 / ATTACK_HZ)
                pub.undeclare()
        states.undeclare()
    time.sleep(0.5)
    after = {role: run.op.refused_total(role) for role in roles}
    n = len(bad)
    new = {role: after[role] - before[role] for role in roles}
    mark.notes.append(", ".join(f"{role} +{new[role]}" for role in roles))
    # servo_comm reads sys/setpoint and ops/command in FIFOs: ops/command's all (the router
    # never limits a command key), sys/setpoint's what the router passed of a network writer
    # (rate_limits: one that arrives bunched with the one before it, after a delay, is
    # dropped); the others read ops/command (a ring of 64: all) and the newest sys/state (a
    # ring of one: what a newer state did not overwrite first)
    mark.live_ok = n + 0.9 * n <= new["servo_comm"] <= 2 * n and all(
        n < new[role] <= 2 * n for role in ("kinematics", "force_acq"))
    run.end(mark, settle_s=0.2)


def _next_state(sub: Any, timeout: float = 2.0) -> None:
    """Until a valid SystemState arrives on `sub` (not one of the malformed ones)."""
    if _first(sub, msg.SYSTEM_STATE, lambda m: True, timeout, 0.0002) is None:
        raise LaunchError(f"no system state within {timeout:g} s")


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
    "rogue-sessions": rogue_sessions, "foreign-epoch": foreign_epoch,
    "replayed-reset": replayed_reset, "malformed-inputs": malformed_inputs,
    "stalled-reader": stalled_reader, "flood-running": flood_running,
    **{f"kill-{n}": kill_restart(n) for n in ("kinematics", "force_acq", "servo_comm",
                                              "emulator")},
    "restart-cycles": restart_cycles,
    **PARTITIONS,
}


# ---------------------------------------------------------------------------------- the command


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("faults", help="fault-injection scenarios against a launched system",
                       description=__doc__.split("\n\n")[0])
    p.add_argument("--only", metavar="NAMES", help="comma-separated scenarios (default: all: "
                   f"{', '.join(SCENARIOS)})")
    p.add_argument("--soak", type=float, metavar="S", help="run only the no-fault scenario, "
                   "this long")
    p.add_argument("--cycles", type=int, default=20, metavar="N",
                   help="kill/restart cycles of the restart-cycles scenario")
    p.add_argument("--judge", type=Path, metavar="DIR", help="judge a finished run again "
                   "(its recording and marks.json); runs nothing")
    p.add_argument("--partition", action="store_true",
                   help="run the emulator on its own host (a network namespace; needs root) "
                   "and add the partition scenarios")
    p.add_argument("--no-probes", action="store_true",
                   help="without the CPU stall probes (handarm stalls; about 2 %% of each CPU)")
    p.add_argument("--insecure", action="store_true",
                   help="an open bus (no logins, no access control; rogue-sessions is skipped)")
    p.add_argument("--out", type=Path, metavar="DIR",
                   help="output directory (default: runs/faults-TIME)")
    p.add_argument("--json", action="store_true", help="print the results as one JSON object")
    add_config_options(p)
    p.set_defaults(func=cmd_faults)


def _run_options(args: argparse.Namespace) -> list[str]:
    """The options given that only a run takes (the ones `--judge` cannot take)."""
    return [flag for flag, given in (
        ("--only", args.only is not None), ("--soak", args.soak is not None),
        ("--partition", args.partition), ("--no-probes", args.no_probes),
        ("--insecure", args.insecure), ("--out", args.out is not None),
        ("--config", args.config is not None), ("--set", bool(args.overrides))) if given]


def cmd_faults(args: argparse.Namespace) -> int:
    if args.judge is not None:
        if given := _run_options(args):
            raise ValueError(f"--judge reads a finished run and runs nothing: drop "
                             f"{', '.join(given)}")
        results = judge_run(args.judge)
        print(json.dumps({"scenarios": [asdict(r) for r in results]}, indent=2) if args.json
              else _text(results, args.judge))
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
                                probes=not args.no_probes,
                                progress=not args.json)
    if args.json:
        print(json.dumps({"scenarios": [asdict(r) for r in results], "error": error,
                          "out": str(out)}, indent=2))
    else:
        print(_text(results, out))
        print(f"recording and logs: {out}")
    if error:
        print(f"handarm faults: {error}", file=sys.stderr)
    return 0 if results and all(r.passed for r in results) and not error else 1


def _text(results: list[Result], out: Path) -> str:
    """The results' table, then the CPU probes' (if the run had them)."""
    try:
        probes = stalls.text(stalls.read_all(out / STALLS)) if (out / STALLS).is_dir() else ""
    except ValueError as e:  # the results still print
        probes = f"not read: {e}"
    return text(results) + (f"\n\nCPU probes through the run:\n{probes}" if probes else "")


def _names(args: argparse.Namespace) -> list[str]:
    if args.soak is not None:
        if args.only is not None:
            raise ValueError("--soak runs the no-fault scenario alone: drop --only (or "
                             "--soak)")
        return ["no-fault"]
    if not args.only:
        return [n for n in SCENARIOS if not (args.insecure and n == "rogue-sessions")
                and (args.partition or n not in PARTITIONS)]
    names = [n.strip() for n in args.only.split(",") if n.strip()]
    unknown = [n for n in names if n not in SCENARIOS]
    if unknown:
        raise ValueError(f"--only: unknown scenario(s) {', '.join(unknown)}; known: "
                         f"{', '.join(SCENARIOS)}")
    if args.insecure and "rogue-sessions" in names:
        raise ValueError("--only rogue-sessions needs the secured bus: drop --insecure")
    return names


def run_faults(names: list[str], config_path: Path | None, overrides: list[str], out: Path,
               *, secure: bool = True, soak_s: float | None = None, cycles: int = 20,
               partition: bool = False, probes: bool = True, progress: bool = True
               ) -> tuple[list[Result], str | None]:
    """Launch the system, run the scenarios, stop it, judge each from the recording.
    `probes`: the CPU stall probes (stalls.py) run through it, at BESIDE_THE_LOOPS."""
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
    system = System(config_args, out, users=users, mesh=cfg.bus.mesh, realtime=cfg.realtime)
    if partition:
        system.hosts["emulator"] = netns.Host(1)
    line = ProgressLine() if progress else None
    marks: list[Mark] = []
    unexpected: list[str] = []
    error: str | None = None
    running: list[Process] = []  # the probes
    try:
        for host in system.hosts.values():
            host.create()
        if probes:  # from start to end
            running = stalls.start(out / STALLS, out / "logs", stalls.BESIDE_THE_LOOPS)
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
        if problems := stalls.stop(running):
            error = "; ".join(filter(None, [error, *problems]))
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
         "cpu_percent": system.cpu_percent,
         "stalls": stalls.to_json(stalls.read_all(out / STALLS)) if probes and not problems
         else None},
        indent=2) + "\n", encoding="utf-8")
    return results, error
