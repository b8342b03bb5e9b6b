"""The latency baseline: a pure relay over the control loop's four hops (what the bus alone costs).

Three relay processes mirror the real ones through the same router, on the same stream keys
(hence the same QoS) under deployment `baseline`: `hardware` (the emulator: a real-time tick
loop publishing the three ctrl/<c>/state every k-th tick, the set-point period, a receiving
thread on ctrl/*/setpoint), `servo_comm`
(ctrl/*/state -> sys/state once a tick's three states are in; sys/setpoint -> the three
ctrl/<c>/setpoint) and `kinematics` (sys/state -> sys/setpoint every k-th tick). Each is a
supervisor Board (`board.serve`: blocking `recv()` on its own threads, a liveliness token,
a clean stop). Payloads are raw bytes, never decoded: a header (tick, origin_ns, and each
hop's send time) padded with zeros to exactly the size of the real message on that key.
The hardware records, per puma set-point received, the same hops as `latency.LatencyJoin`.
All times are one host's monotonic clock.
"""

from __future__ import annotations

import argparse
import array
import functools
import gc
import os
import signal
import struct
import threading
import time
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import zenoh

from handarm import config
from handarm.deploy.ops.operator import Operator
from handarm.deploy.system.processes import Process
from handarm.protocol import keys, session
from handarm.protocol import messages as msg
from handarm.protocol.codec import DecodeStats, Encoder
from handarm.runtime import log
from handarm.runtime.net import wait_socket
from handarm.runtime.signals import StopFlag
from handarm.runtime.ticker import run_ticks
from handarm.servo_emulator.process import SENDER as EMULATOR
from handarm.supervisor import board, kinematics_board
from handarm.supervisor import servo_comm as servo_comm_board
from handarm.supervisor.rate import decimation

DEPLOYMENT = "baseline"
# relay role -> the real process it mirrors (the role of its proc/<role>/alive token)
MIRRORS = {"hardware": "emulator", "servo_comm": "servo_comm", "kinematics": "kinematics"}
STOP_ORDER = ("servo_comm", "kinematics", "hardware")
SAMPLE_KEYS = ("origin", "end_to_end", "state", "solve", "forward", "deliver")
HEADER = struct.Struct("<q4q")  # tick, origin_ns, t_state_ns, t_solve_ns, t_forward_ns
# The sizes are those of a message about 10 s into a run: tick and seq take 3 msgpack bytes
# from 256 to 65535 (5 beyond), every time stamp 9, every float 9 (msgpack packs float64).
REPRESENTATIVE_TICK = 10_000
FILL = 0.123456789
START_TIMEOUT_S = 60.0
DEFAULTS = config.Config()


# --------------------------------------------------------------------------------------------
# Payloads


def _relative(full_key: str) -> str:
    return full_key.removeprefix(keys.prefix(DEPLOYMENT) + "/")


@functools.cache
def _sizes() -> dict[str, int]:
    now = time.monotonic_ns()
    tick = REPRESENTATIVE_TICK

    def size(schema: Any, sender: str, **fields: Any) -> int:
        return len(Encoder(schema, sender, first_seq=tick).encode(fields, origin_ns=now))

    def floats(n: int) -> np.ndarray:
        return np.full(n, FILL)

    state, setpoint = keys.CTRL_STATE, keys.CTRL_SETPOINT
    n = msg.SYSTEM_JOINTS
    out = {}
    for c in msg.CONTROLLERS:
        j = msg.CONTROLLER_JOINTS[c]
        out[_relative(keys.key(DEPLOYMENT, state, c))] = size(
            msg.CONTROLLER_STATE, f"{EMULATOR}/{c}", controller=c, tick=tick, mode="RUNNING",
            q=floats(j), qdot=floats(j), q_cmd=floats(j), tau=floats(j), setpoint_seq=tick,
            setpoint_origin_ns=now, setpoint_rx_ns=now)
    out["sys/state"] = size(msg.SYSTEM_STATE, servo_comm_board.ROLE, tick=tick, q=floats(n),
                            qdot=floats(n), q_cmd=floats(n), modes="RUNNING,RUNNING,RUNNING",
                            mode="RUNNING")
    out["sys/setpoint"] = size(msg.JOINT_SETPOINT, kinematics_board.ROLE, tick=tick,
                               q=floats(n), qdot=floats(n))
    for c in msg.CONTROLLERS:
        j = msg.CONTROLLER_JOINTS[c]
        out[_relative(keys.key(DEPLOYMENT, setpoint, c))] = size(
            msg.SETPOINT, servo_comm_board.ROLE, controller=c, q=floats(j), qdot=floats(j))
    return out


def payload_sizes() -> dict[str, int]:
    """Bytes of the real message on each key of the loop (key below handarm/<deployment>/),
    computed once by encoding a representative message of each schema with the codec."""
    return dict(_sizes())


class _Out:
    """A publisher on one key of the loop and its payload: the header, then zeros."""

    def __init__(self, bus: session.Bus, stream: keys.Stream, controller: str | None = None
                 ) -> None:
        key = bus.key(stream, controller)
        self._pub = bus.publisher(stream, controller)
        self._buf = bytearray(_sizes()[_relative(key)])

    def put(self, *header: int) -> None:
        HEADER.pack_into(self._buf, 0, *header)
        self._pub.put(self._buf)


def _header(sample: zenoh.Sample) -> tuple[int, ...]:
    return HEADER.unpack_from(sample.payload.to_bytes())


# --------------------------------------------------------------------------------------------
# The relays


class Record:
    """The hardware relay's measurements: per puma set-point received, its origin, the three
    send times and the receive time; and the tick loop's overruns."""

    def __init__(self) -> None:
        self._rows = array.array("q")
        self._lock = threading.Lock()
        self.overruns = 0

    def add(self, header: tuple[int, ...], rx_ns: int) -> None:
        with self._lock:
            self._rows.extend(header[1:])
            self._rows.append(rx_ns)

    def samples(self) -> dict[str, np.ndarray]:
        """The hops of every complete loop, by origin (LatencyJoin.samples()' keys), ns."""
        with self._lock:
            rows = np.frombuffer(self._rows, dtype=np.int64).reshape(-1, 5).copy()
        o, sys_t, sp_t, ctrl_t, rx = rows[np.argsort(rows[:, 0], kind="stable")].T
        return {"origin": o, "end_to_end": rx - o, "state": sys_t - o, "solve": sp_t - sys_t,
                "forward": ctrl_t - sp_t, "deliver": rx - ctrl_t}

    def save(self, path: Path) -> int:
        """An .npz of the samples and `overruns`, written atomically (temp file + rename);
        returns the number of samples."""
        samples = self.samples()
        tmp = path.with_name(f".{path.name}.tmp")
        with open(tmp, "wb") as f:
            np.savez(f, **samples, overruns=np.int64(self.overruns))
        os.replace(tmp, path)
        return len(samples["origin"])


class HardwareRelay:
    """The emulator's part: the three states every k-th tick (once per set-point period, at
    the kinematics rate), the set-points on their own thread."""

    role = MIRRORS["hardware"]

    def __init__(self, bus: session.Bus, period_ns: int, every: int, record: Record,
                 stop: StopFlag) -> None:
        self.inputs = board.Inputs()
        self.stats: dict[str, DecodeStats] = {}  # nothing decoded, nothing refused
        self.period_ns, self.every, self.record, self.stop = period_ns, every, record, stop
        self.out = [_Out(bus, keys.CTRL_STATE, c) for c in msg.CONTROLLERS]
        self.sub = self.inputs.subscribe(bus, keys.CTRL_SETPOINT)
        self.puma = bus.key(keys.CTRL_SETPOINT, "puma")
        self.tick = 0

    def cycles(self) -> list[board.Cycle]:
        return [self.run, self.receive]

    def run(self) -> None:
        """The whole tick loop (it returns once stopped)."""
        gc.collect()
        gc.freeze()  # like the emulator: start-up objects never again scanned
        self.record.overruns += run_ticks(self.period_ns, self.publish, self.stop)

    def publish(self) -> None:
        self.tick += 1
        if self.tick % self.every:
            return
        now = time.monotonic_ns()
        for out in self.out:
            out.put(self.tick, now, 0, 0, 0)

    def receive(self) -> None:
        sample = self.sub.recv()
        rx = time.monotonic_ns()
        if str(sample.key_expr) == self.puma:
            self.record.add(_header(sample), rx)

    def shutdown(self) -> None:
        """Nothing to say: the states stop."""


class ServoCommRelay:
    """servo_comm's part: up, the three states of a tick into sys/state (puma's origin);
    down, sys/setpoint into the three ctrl/<c>/setpoint."""

    role = MIRRORS["servo_comm"]

    def __init__(self, bus: session.Bus) -> None:
        self.inputs = board.Inputs()
        self.stats: dict[str, DecodeStats] = {}  # nothing decoded, nothing refused
        self.sub_state = self.inputs.subscribe(bus, keys.CTRL_STATE)
        self.sub_setpoint = self.inputs.subscribe(bus, keys.SYS_SETPOINT)
        self.bits = {bus.key(keys.CTRL_STATE, c): 1 << i for i, c in enumerate(msg.CONTROLLERS)}
        self.out_state = _Out(bus, keys.SYS_STATE)
        self.out_setpoint = [_Out(bus, keys.CTRL_SETPOINT, c) for c in msg.CONTROLLERS]
        self.tick = -1
        self.seen = 0  # bits of the controllers whose state of self.tick came
        self.every_bit = (1 << len(msg.CONTROLLERS)) - 1
        self.origin = 0

    def cycles(self) -> list[board.Cycle]:
        return [self.upstream, self.downstream]

    def upstream(self) -> None:
        sample = self.sub_state.recv()
        bit = self.bits.get(str(sample.key_expr), 0)
        if not bit:
            return  # not a key of the loop
        tick, origin = _header(sample)[:2]
        if tick != self.tick:
            self.tick, self.seen = tick, 0
        if bit == 1:  # CONTROLLERS[0], the puma: its origin is the system state's
            self.origin = origin
        self.seen |= bit
        if self.seen == self.every_bit:
            self.out_state.put(tick, self.origin, time.monotonic_ns(), 0, 0)

    def downstream(self) -> None:
        tick, origin, t_state, t_solve, _ = _header(self.sub_setpoint.recv())
        for out in self.out_setpoint:
            out.put(tick, origin, t_state, t_solve, time.monotonic_ns())

    def shutdown(self) -> None:
        """Nothing to say: the relay holds no controller."""


class KinematicsRelay:
    """The kinematics board's part: every k-th sys/state into a sys/setpoint."""

    role = MIRRORS["kinematics"]

    def __init__(self, bus: session.Bus, every: int) -> None:
        self.inputs = board.Inputs()
        self.stats: dict[str, DecodeStats] = {}  # nothing decoded, nothing refused
        self.every = every
        self.sub = self.inputs.subscribe(bus, keys.SYS_STATE)
        self.out = _Out(bus, keys.SYS_SETPOINT)

    def cycles(self) -> list[board.Cycle]:
        return [self.cycle]

    def cycle(self) -> None:
        tick, origin, t_state, _, _ = _header(self.sub.recv())
        if tick % self.every == 0:
            self.out.put(tick, origin, t_state, time.monotonic_ns(), 0)

    def shutdown(self) -> None:
        """Nothing to say: the set-points stop."""


# --------------------------------------------------------------------------------------------
# Command line


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("relay", help="a pure relay of the latency baseline (handarm bench "
                       "latency starts them)")
    p.add_argument("role", choices=list(MIRRORS), help="which relay")
    session.add_session_arguments(p)
    p.add_argument("--rate", type=float, default=DEFAULTS.supervisor.kinematics.rate_hz,
                   metavar="HZ", help="kinematics rate (must divide the servo rate; default: "
                   "%(default)g)")
    p.add_argument("--tick-s", type=float, default=DEFAULTS.emulator.tick_s, metavar="S",
                   help="servo tick (default: %(default)g)")
    p.add_argument("--out", type=Path, metavar="FILE",
                   help="hardware only: the samples (.npz), written on exit")
    p.add_argument("--realtime", type=int, default=DEFAULTS.realtime.priority,
                   metavar="PRIORITY", help="SCHED_FIFO priority once up, as the process it "
                   "mirrors (0: normal scheduling; default: %(default)d)")
    p.add_argument("--log-level", default="INFO", choices=("DEBUG", "INFO", "WARNING"),
                   help="the least severe log record written")
    p.set_defaults(func=cmd_relay)


def _decimation(rate_hz: float, tick_s: float) -> int:
    """Servo ticks per kinematics cycle; ValueError for a rate or tick that cannot be."""
    if not tick_s > 0:
        raise ValueError(f"tick {tick_s:g} s: must be > 0")
    if not rate_hz > 0:
        raise ValueError(f"rate {rate_hz:g} Hz: must be > 0")
    return decimation(rate_hz, tick_s)


def cmd_relay(args: argparse.Namespace) -> int:
    every = _decimation(args.rate, args.tick_s)
    if args.role == "hardware":
        if args.out is None:
            raise ValueError("relay hardware needs --out FILE (where its samples go)")
        if not args.out.parent.is_dir():
            raise FileNotFoundError(f"--out {args.out}: no directory {args.out.parent}")
    elif args.out is not None:
        raise ValueError(f"--out is for the hardware relay only, not {args.role}")
    zconfig = session.config_from_args(args)  # its errors before the logs start
    logger = log.setup(f"relay.{args.role}", args.log_level)
    stop = StopFlag().install()
    role = MIRRORS[args.role]
    # the relays beat heartbeats too, on the baseline's deployment
    cfg = config.load(None, [f"bus.deployment={DEPLOYMENT}",
                             f"realtime.priority={args.realtime}"])
    if args.role == "servo_comm":
        return board.serve(role, zconfig, ServoCommRelay, cfg, stop, logger)
    if args.role == "kinematics":
        return board.serve(role, zconfig, lambda bus: KinematicsRelay(bus, every), cfg, stop,
                           logger)
    record = Record()
    code = board.serve(role, zconfig, lambda bus: HardwareRelay(
        bus, round(args.tick_s * 1e9), every, record, stop), cfg, stop, logger)
    logger.info("%d samples, %d overruns -> %s", record.save(args.out), record.overruns,
                args.out)
    return code


# --------------------------------------------------------------------------------------------
# The bench's entry point


@dataclass(frozen=True)
class Baseline:
    samples: dict[str, np.ndarray]  # SAMPLE_KEYS, ns, the loops whose origin is in the window
    overruns: int  # the hardware relay's, over its whole run
    payload_bytes: dict[str, int]
    exit_codes: dict[str, int]


def run(endpoint: str, out_dir: Path, rate_hz: float, duration_s: float, tick_s: float,
        nice: Mapping[str, int] | None = None, mesh_dir: Path | None = None,
        realtime: int = 0) -> Baseline:
    """Run the three relays on the router at `endpoint` for `duration_s` once all are up.

    Logs go to out_dir/logs/relay-<role>.log, the hardware's samples to out_dir/baseline.npz;
    the samples returned are the loops that started (origin) while all three were up. `nice`:
    niceness by the name of the process each relay mirrors (emulator, servo_comm,
    kinematics: launch.NICE fits). `realtime`: the relays' SCHED_FIFO priority (the
    system's realtime.priority; 0: normal scheduling). `mesh_dir`: the relays are peers of a
    mesh, as the system's processes are, on sockets of this directory (named as the processes
    they mirror, start 0: the system's own start at 1), each linked to those started before
    it.
    RuntimeError if a relay does not come up within
    START_TIMEOUT_S, dies, exits non-zero, or leaves no samples file.
    """
    _decimation(rate_hz, tick_s)
    if not duration_s > 0:
        raise ValueError(f"duration {duration_s:g} s: must be > 0")
    logs = out_dir / "logs"
    logs.mkdir(parents=True, exist_ok=True)
    out = out_dir / "baseline.npz"
    out.unlink(missing_ok=True)  # an older run's file must not pass for this one's
    nice = nice or {}
    procs: dict[str, Process] = {}
    exit_codes: dict[str, int] = {}
    try:
        for role, mirror in MIRRORS.items():
            args = ["relay", role, "--connect", endpoint, "--rate", repr(rate_hz), "--tick-s",
                    repr(tick_s), "--realtime", str(realtime)]
            if mesh_dir is not None:
                args += session.peer_arguments(
                    session.peer_socket(mesh_dir, mirror, 0),
                    [session.peer_socket(mesh_dir, MIRRORS[other], 0) for other in procs])
            procs[role] = Process([*args, "--out", str(out)] if role == "hardware" else args,
                                  logs / f"relay-{role}.log", name=f"relay-{role}",
                                  nice=nice.get(mirror, 0))
            if mesh_dir is not None:  # the next one links to it
                try:
                    wait_socket(session.peer_socket(mesh_dir, mirror, 0), START_TIMEOUT_S,
                                lambda: _check_alive(procs))
                except TimeoutError as e:
                    raise RuntimeError(f"relay {role}: {e}") from None
        _wait_up(endpoint, procs)
        first = time.monotonic_ns()
        last = first + round(duration_s * 1e9)  # the window: exactly duration_s
        while (left := last - time.monotonic_ns()) > 0:
            _check_alive(procs)
            time.sleep(min(left / 1e9, 0.05))
    finally:
        for p in procs.values():  # all at once: each takes about a second to stop
            p.signal(signal.SIGTERM)
        for role in STOP_ORDER:
            if role in procs:
                exit_codes[role] = procs[role].stop()
    failed = [role for role, code in exit_codes.items() if code != 0]
    if failed:
        raise RuntimeError("; ".join(
            f"relay {role} exited {exit_codes[role]}:\n{procs[role].log_tail(15)}"
            for role in failed))
    if not out.exists():
        raise RuntimeError(f"relay hardware wrote no {out}:\n{procs['hardware'].log_tail(15)}")
    with np.load(out) as data:
        samples = {k: data[k] for k in SAMPLE_KEYS}
        overruns = int(data["overruns"])
    window = (samples["origin"] >= first) & (samples["origin"] < last)
    return Baseline({k: v[window] for k, v in samples.items()}, overruns, payload_sizes(),
                    exit_codes)


def _check_alive(procs: Mapping[str, Process]) -> None:
    for role, p in procs.items():
        if not p.alive():
            raise RuntimeError(f"relay {role} died (exit {p.returncode()}):\n{p.log_tail(15)}")


def _wait_up(endpoint: str, procs: Mapping[str, Process]) -> None:
    """Until every relay holds its proc/<role>/alive token (deployment baseline)."""
    with session.open_session(session.make_config("client", [endpoint])) as zs:
        op = Operator(zs, DEPLOYMENT, "bench")
        try:
            op.wait(lambda o: set(MIRRORS.values()) <= o.alive, START_TIMEOUT_S,
                    "every relay's token", lambda: _check_alive(procs))
        except TimeoutError:
            with op.lock:
                missing = [role for role, mirror in MIRRORS.items() if mirror not in op.alive]
            raise RuntimeError(f"relay {', '.join(missing)} not up within "
                               f"{START_TIMEOUT_S:g} s:\n" + "\n".join(
                                   procs[r].log_tail(15) for r in missing)) from None
        finally:
            op.close()
