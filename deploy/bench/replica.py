"""`handarm replica ROLE`: one process's bus traffic without its work, the floor of
`handarm bench cpu`.

A replica of a role publishes on every key that role publishes payloads of the size and at the
rate the system's recording showed (`--traffic FILE`, written by the bench: {key: {"msgs_per_s",
"bytes"}}, the key below handarm/<deployment>/), with the key table's QoS, and subscribes to
every key the role subscribes to (keys.subscriptions), receiving each message and doing nothing
with it. Payloads are zeros: never decoded, never encoded. What it costs is what the bus costs
to carry the system's traffic with the system's wake-ups:

- the emulator's replica publishes from a tick loop at the servo period, as the emulator does;
- a board's replica publishes when its primary input arrives (servo_comm: a controller state,
  force_acq: a sensor sample, kinematics: the system state), from the thread that took it:
  each key's credit grows with time at its rate, and a whole credit is a message;
- the recorder's replica polls its channels every 5 ms, as the recorder does.

`--receive recv`: a thread per subscription blocked in `recv()` (the boards' pattern);
`--receive callback`: zenoh calls a Python function per message on its own thread.
"""

from __future__ import annotations

import argparse
import json
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import zenoh

from handarm.protocol import keys, session
from handarm.runtime import log, realtime
from handarm.runtime.signals import StopFlag
from handarm.runtime.ticker import run_ticks

ROLES = ("emulator", "servo_comm", "force_acq", "kinematics", "recorder")
RECEIVE = ("recv", "callback")
# the input whose arrival drives a board's publications (the real board's loop wakes on it)
PRIMARY = {"servo_comm": keys.CTRL_STATE, "force_acq": keys.SENSORS_RAW,
           "kinematics": keys.SYS_STATE}
POLL_S = 0.005  # the recorder's idle wait between two looks at its channels
Traffic = dict[str, dict[str, float]]


def stream_of(rel_key: str) -> tuple[keys.Stream, str | None, str | None]:
    """The row of a concrete key below handarm/<deployment>/, with its controller and role."""
    parts = rel_key.split("/")
    for s in keys.STREAMS:
        template = s.key.split("/")
        if len(template) != len(parts):
            continue
        fill = {t: p for t, p in zip(template, parts, strict=True) if t.startswith("{")}
        if all(t == p for t, p in zip(template, parts, strict=True) if not t.startswith("{")):
            return s, fill.get("{controller}"), fill.get("{role}")
    raise ValueError(f"{rel_key}: no key of the table")


def publisher_of(rel_key: str) -> str:
    """The role that publishes on a concrete key."""
    s, _, role = stream_of(rel_key)
    if isinstance(s.publisher, str) and s.publisher != "*":
        return s.publisher
    assert role is not None  # "*" and tuples publish on their own {role} key
    return role


def load_traffic(path: Path) -> Traffic:
    """The bench's traffic file; ValueError naming what is wrong."""
    try:
        traffic = json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise ValueError(f"--traffic {path}: no such file") from None
    except json.JSONDecodeError as e:
        raise ValueError(f"--traffic {path}: not JSON ({e})") from None
    if not isinstance(traffic, dict):
        raise ValueError(f"--traffic {path}: a JSON object of keys expected")
    for key, t in traffic.items():
        stream_of(key)
        if not (isinstance(t, dict) and t.get("msgs_per_s", -1) >= 0 and t.get("bytes", 0) >= 1):
            raise ValueError(f"--traffic {path}: {key}: needs msgs_per_s >= 0 and bytes >= 1")
    return traffic


@dataclass
class _Output:
    """One key this replica publishes: a zeroed payload at a rate, paced by credit."""

    publisher: Any
    payload: bytes
    rate: float  # messages per second
    credit: float = 0.0

    def due(self, dt: float) -> None:
        self.credit += self.rate * dt
        while self.credit >= 1.0:
            self.publisher.put(self.payload)
            self.credit -= 1.0


class Replica:
    """A role's publishers and subscribers on one deployment, and the counts of what came."""

    def __init__(self, bus: session.Bus, role: str, traffic: Traffic, receive: str) -> None:
        self.role, self.receive = role, receive
        self.outputs = [_Output(self._publisher(bus, key), bytes(int(t["bytes"])),
                                float(t["msgs_per_s"]))
                        for key, t in sorted(traffic.items()) if publisher_of(key) == role]
        self.received = 0
        self.lock = threading.Lock()
        self._last = time.monotonic()
        self.inputs = [s for s in keys.STREAMS
                       if role in s.subscribers and s.schema is not None]
        primary = PRIMARY.get(role)
        self.subs: list[tuple[keys.Stream, Any]] = []
        for s in self.inputs:
            on_arrival = self._publish_due if s is primary else None
            if receive == "callback":
                handler: Any = self._callback(on_arrival)
                self.subs.append((s, bus.session.declare_subscriber(bus.subscription(s),
                                                                    handler)))
            else:
                self.subs.append((s, bus.subscriber(s)))
        self.token = bus.token(keys.PROC_ALIVE, role=role)

    @staticmethod
    def _publisher(bus: session.Bus, rel_key: str) -> Any:
        s, controller, role = stream_of(rel_key)
        return bus.publisher(s, controller, role)

    def _callback(self, on_arrival: Callable[[], None] | None) -> Callable[[zenoh.Sample], None]:
        def take(sample: zenoh.Sample) -> None:
            self.received += 1
            if on_arrival is not None:
                on_arrival()
        return take

    def _publish_due(self) -> None:
        with self.lock:
            now = time.monotonic()
            dt, self._last = now - self._last, now
            for out in self.outputs:
                out.due(dt)

    def threads(self, stop: StopFlag) -> list[threading.Thread]:
        """recv: a thread per subscription (the primary's publishes what is due)."""
        if self.receive != "recv" or self.role == "recorder":
            return []
        primary = PRIMARY.get(self.role)

        def drain(s: keys.Stream, sub: Any) -> None:
            with_publishing = s is primary
            try:
                while not stop.is_set():
                    sub.recv()
                    self.received += 1
                    if with_publishing:
                        self._publish_due()
            except zenoh.ZError:
                if not stop.is_set():
                    raise

        return [threading.Thread(target=drain, args=(s, sub), name=f"replica-{s.key}",
                                 daemon=True) for s, sub in self.subs]

    def poll(self) -> int:
        """The recorder's way: take what every channel holds."""
        n = 0
        for _, sub in self.subs:
            while sub.try_recv() is not None:
                n += 1
        self.received += n
        return n

    def close(self) -> None:
        for _, sub in self.subs:
            try:
                sub.undeclare()
            except (zenoh.ZError, RuntimeError):  # a channel borrowed by a blocked recv()
                continue
        self.token.undeclare()


def run(role: str, traffic: Traffic, zconfig: zenoh.Config, deployment: str, receive: str,
        tick_s: float, priority: int, stop: StopFlag, logger: Any) -> int:
    with session.open_session(zconfig) as zs:
        replica = Replica(session.Bus(zs, deployment), role, traffic, receive)
        threads = replica.threads(stop)
        for t in threads:
            t.start()
        realtime.promote(priority, logger)
        logger.info("up: %d keys out, %d in (%s)", len(replica.outputs), len(replica.subs),
                    receive)
        try:
            if role == "emulator":
                run_ticks(round(tick_s * 1e9), replica._publish_due, stop)
            elif role == "recorder" and receive == "recv":
                while not stop.is_set():
                    if not replica.poll():
                        stop.wait(POLL_S)
            else:
                while not stop.wait(0.1):
                    pass
        finally:
            stop.set()
            replica.close()
        # leaving the with-block closes the session: it wakes the threads blocked in recv()
    for t in threads:
        t.join(1.0)
    logger.info("stopping: %d messages received", replica.received)
    return 0


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("replica", help="one process's bus traffic without its work (the "
                       "floor of `handarm bench cpu`)", description=__doc__.split("\n\n")[0])
    p.add_argument("role", choices=ROLES, help="the process it stands for")
    p.add_argument("--traffic", type=Path, required=True, metavar="FILE",
                   help="{key: {msgs_per_s, bytes}} of the system, from `handarm bench cpu`")
    p.add_argument("--deployment", default="floor", help="the keys' deployment")
    p.add_argument("--receive", choices=RECEIVE, default="recv",
                   help="recv: a thread per subscription blocked in recv(); callback: a "
                   "Python callback per message")
    p.add_argument("--tick-s", type=float, default=1e-3, metavar="S",
                   help="the emulator replica's tick period")
    p.add_argument("--realtime", type=int, default=0, metavar="PRIORITY",
                   help="SCHED_FIFO priority once up (0: normal scheduling)")
    session.add_session_arguments(p)
    p.add_argument("--log-level", default="INFO", choices=("DEBUG", "INFO", "WARNING"),
                   help="the least severe log record written")
    p.set_defaults(func=cmd_replica)


def cmd_replica(args: argparse.Namespace) -> int:
    if not args.tick_s > 0:
        raise ValueError(f"--tick-s must be > 0, got {args.tick_s}")
    realtime.check_priority(args.realtime)
    keys.prefix(args.deployment)  # a bad name is a one-line error
    traffic = load_traffic(args.traffic)
    logger = log.setup(f"replica.{args.role}", args.log_level)
    stop = StopFlag().install()
    return run(args.role, traffic, session.config_from_args(args, args.role), args.deployment,
               args.receive, args.tick_s, args.realtime, stop, logger)
