"""What every supervisor board process shares: its session, its liveliness token, its loops.

A board is a few read -> update -> write cycles, each run over and over on its own thread and
each blocked in a subscriber's `recv()` until its input arrives (the fastest way to receive in
zenoh-python: no callback thread, no Event to wait on). A blocked `recv()` never returns to the
interpreter for a signal, so the main thread keeps the signals: it waits for SIGINT/SIGTERM (or
a loop that died), then lets each loop finish its cycle, calls the board's `shutdown` (its last
words on the bus), and closes the session, which wakes any loop still blocked in `recv()`.

The liveliness token `proc/<role>/alive` is declared once the board's subscriptions exist, so
"alive" means "receiving".
"""

from __future__ import annotations

import contextlib
import gc
import logging
import threading
import time
import traceback
from collections.abc import Callable, Sequence
from typing import Any, Protocol

import zenoh

from handarm.config import Config
from handarm.protocol import interposer, keys, session
from handarm.protocol import messages as msg
from handarm.protocol.codec import DecodeStats, Encoder, SeqTracker
from handarm.protocol.fault_port import FaultPort
from handarm.protocol.fault_spec import FaultSpec
from handarm.protocol.heartbeat import Heartbeat
from handarm.protocol.input_status import InputReport
from handarm.runtime import realtime
from handarm.runtime.signals import StopFlag

Cycle = Callable[[], None]
JOIN_S = 1.0  # how long a loop may take to finish its cycle once asked to stop
MAIN_PERIOD_S = 0.01  # the main thread: heartbeat and fault commands


def _never(spec: FaultSpec) -> str:
    raise AssertionError("a disabled fault port applies nothing")


class Inputs:
    """A board's subscribers, undeclared before its session closes: a loop that has stopped
    leaves its FIFO channel undrained, zenoh's receiving task then blocks on it, and
    `session.close()` waits for that task forever (servo_comm would hang at every stop).
    A subscriber still borrowed by a loop blocked in `recv()` is skipped: its channel is empty.
    """

    def __init__(self) -> None:
        self._subs: list[Any] = []

    def add(self, sub: Any) -> Any:
        self._subs.append(sub)
        return sub

    def subscribe(self, bus: session.Bus, stream: keys.Stream) -> zenoh.Subscriber[Any]:
        """A subscriber to every key of `stream`, with its QoS channel."""
        return self.add(bus.subscriber(stream))

    def close(self) -> None:
        for sub in self._subs:
            with contextlib.suppress(RuntimeError, zenoh.ZError):
                sub.undeclare()


class Replies:
    """A board's answers to the operator commands it handles (ops/reply/<role>): `handarm ctl`
    waits for the answer to its command (matched by the command's sender and seq)."""

    def __init__(self, bus: session.Bus, role: str) -> None:
        self._pub = bus.publisher(keys.OPS_REPLY, role=role)
        self._enc = Encoder(msg.OPERATOR_REPLY, role)

    def send(self, command: dict[str, Any], accepted: bool, detail: str) -> None:
        """Answer the decoded OperatorCommand `command`."""
        self._pub.put(self._enc.encode({
            "to": command["sender"], "command_seq": command["seq"], "command": command["command"],
            "accepted": accepted, "detail": detail[:200]}))


class OperatorCommands:
    """The operator commands (ops/command) a board handles, in order: decoded (rejects counted
    in `stats`), and each sender's taken in (epoch, seq) order (SPEC.md, "Encoding"). A command
    older than the newest one taken from its sender (a replay, a reordering, an older epoch) is
    never used: the board that handles it refuses it with an OperatorReply and counts it
    (`stale`, in `stats`). The other boards' commands pass through the order check too,
    so each board's view of a sender's sequence is the whole of it."""

    def __init__(self, bus: session.Bus, role: str, inputs: Inputs, handles: tuple[str, ...],
                 stats: DecodeStats) -> None:
        self.sub = inputs.subscribe(bus, keys.OPS_COMMAND)
        self.replies = Replies(bus, role)
        self.handles = handles
        self.stats = stats
        self.order = SeqTracker()

    def take(self) -> list[dict[str, Any]]:
        """The commands for this board that came since the last call, oldest first."""
        taken = []
        while (sample := self.sub.try_recv()) is not None:
            m = self.stats.decode(msg.OPERATOR_COMMAND, sample.payload.to_bytes())
            if m is None:
                continue
            last = self.order.last(m["sender"])
            if self.order.check(m) == "stale":
                if m["command"] in self.handles:
                    assert last is not None
                    why = f"refused: seq {m['seq']} of epoch {m['epoch']} is not after the " \
                          f"last taken from {m['sender']} (seq {last[1]} of epoch " \
                          f"{last[0]}): replayed or reordered"
                    self.stats.refuse("stale", f"{m['command']} {why}")
                    self.replies.send(m, False, why)
                continue
            if m["command"] in self.handles:
                taken.append(m)
        return taken


class Board(Protocol):
    role: str
    inputs: Inputs
    stats: dict[str, DecodeStats]  # per input: what it took and refused (proc/<role>/inputs)

    def cycles(self) -> Sequence[Cycle]:
        """The loops of the board; each call runs one cycle (it may block in recv)."""
        ...

    def shutdown(self) -> None:
        """Last words on the bus before the session closes (may be empty)."""
        ...


def _loop(name: str, cycle: Cycle, stop: StopFlag, failures: list[str],
          log: logging.Logger) -> None:
    try:
        while not stop.is_set():
            cycle()
    except zenoh.ZError:
        if not stop.is_set():  # a closed session while stopping is the normal wake-up
            failures.append(f"{name}: {traceback.format_exc()}")
    except Exception:
        failures.append(f"{name}: {traceback.format_exc()}")
    finally:
        if not stop.is_set():
            log.error("loop %s ended", name)
        stop.set()


def serve(role: str, zconfig: zenoh.Config, build: Callable[[session.Bus], Board],
          cfg: Config, stop: StopFlag, log: logging.Logger) -> int:
    """Run a board until a signal or a failure; 0 on a clean stop, 1 if a loop failed.

    The main thread, between signals, beats the heartbeat, reports the inputs' refusals and takes
    fault commands (with fault injection enabled, the interposer is installed before any
    publisher exists)."""
    failures: list[str] = []
    faulty = interposer.install(role) if cfg.faults.enabled else None
    try:
        return _serve(role, zconfig, build, cfg, faulty, stop, log, failures)
    finally:
        if faulty is not None:
            interposer.uninstall()


def _serve(role: str, zconfig: zenoh.Config, build: Callable[[session.Bus], Board],
           cfg: Config, faulty: interposer.Interposer | None, stop: StopFlag,
           log: logging.Logger, failures: list[str]) -> int:
    with session.open_session(zconfig) as zs:
        bus = session.Bus(zs, cfg.bus.deployment)
        board = build(bus)
        heartbeat = Heartbeat(bus, role, cfg.bus.heartbeat_hz)
        refusals = InputReport(bus, role, board.stats, log)
        port = FaultPort(bus, role, faulty is not None,
                         faulty.apply if faulty is not None else _never, log)
        # start-up objects (modules, numba's dispatchers, the warm-up's garbage) never again
        # scanned by the collector: a full collection of them stalls a loop for tens of ms
        gc.collect()
        gc.freeze()
        realtime.promote(cfg.realtime.priority, log, cfg.realtime.required)  # warm-up done
        token = bus.token(keys.PROC_ALIVE, role=role)
        threads = [threading.Thread(target=_loop, args=(f"{role}.{i}", c, stop, failures, log),
                                    name=f"{role}-loop{i}", daemon=True)
                   for i, c in enumerate(board.cycles())]
        for t in threads:
            t.start()
        log.info("up: %d loop(s)%s", len(threads),
                 ", fault injection enabled" if faulty is not None else "")
        try:
            while not stop.wait(MAIN_PERIOD_S):
                now = time.monotonic()
                heartbeat.beat(now)
                refusals.poll(now)
                port.poll()
            for t in threads:
                t.join(JOIN_S)
            board.shutdown()
        finally:
            token.undeclare()
            port.close()
            board.inputs.close()
            if faulty is not None:
                faulty.close()
        # leaving the with-block closes the session: it wakes loops still blocked in recv()
    for t in threads:
        t.join(JOIN_S)
    for failure in failures:
        log.error("%s", failure.rstrip())
    log.info("stopped (%s)", f"signal {stop.signal}" if stop.signal else
             "a loop failed" if failures else "asked to")
    return 1 if failures else 0
