"""The message-fault layer of the protocol: drop, delay, duplicate, reorder or corrupt what one
stream of this process publishes (the "message" faults of protocol/fault_spec.py).

It sits in the protocol layer at the publisher: while an `Interposer` is installed in a process
(`install(role)`), every publisher `session.declare_publisher` makes comes back wrapped in an
`InterposedPublisher`, and `Interposer.apply(spec)` starts a fault on one stream of the key
table (every key of it, or one controller's). A fault therefore hits exactly one stream of one
process, and what it lets through still travels with the stream's own QoS (priority,
congestion control, express); subscribers, the router and the other processes are untouched.

A process installs it only when its configuration enables fault injection (`faults.enabled`);
that wiring, and the FaultPort that hands it the specs (protocol/fault_port.py), live in the
processes. Without it `declare_publisher` returns zenoh's own publisher: no cost at all.

Cost of a put: installed, with no fault on the publisher, the wrapper's `put` attribute *is*
zenoh's bound put (re-pointed when a fault on the publisher starts and ends), so it costs
nothing; a fault that selects nothing adds a lock, a monotonic clock read and one RNG draw; a
selected message costs its action (a drop saves the put, a duplicate adds one, a delay or a
held-back reorder message is a heap push and a notify). Figures: docs/measurements.md.

The decisions are `MessageFault`'s, a pure class with no threads, clock or publisher (its
tests are tests/unit/test_interposer.py); `Interposer` adds the lock, the monotonic clock and
one daemon thread that sends delayed and held-back messages when they are due.
"""

from __future__ import annotations

import contextlib
import heapq
import itertools
import math
import random
import threading
import time
import weakref
from collections.abc import Callable, Hashable, Iterable
from typing import Any, Generic, TypeVar

import zenoh

from . import keys
from .fault_spec import FaultSpec, FaultSpecError

REORDER_WAIT_S = 0.05  # a held-back message goes out alone if no next message comes this soon
COUNTS = ("seen", "dropped", "delayed", "duplicated", "reordered", "corrupted")
COUNTED = {"drop": "dropped", "delay": "delayed", "duplicate": "duplicated",
           "reorder": "reordered", "corrupt": "corrupted"}

K = TypeVar("K", bound=Hashable)


class MessageFault(Generic[K]):
    """The decisions of one message fault: what to send for each message put while it lasts.

    `K` names a publisher (the Interposer passes its InterposedPublisher; tests pass strings);
    times are seconds on the caller's clock. `counts`: the COUNTS (the Interposer makes it its
    stream's dict, which a fault replacing this one counts on in).
    """

    def __init__(self, spec: FaultSpec, now_s: float) -> None:
        if spec.kind != "message":
            raise FaultSpecError(f"fault kind: a {spec.kind} fault is not applied at a "
                                 "publisher (message faults are)")
        self.spec = spec
        self.counts = dict.fromkeys(COUNTS, 0)
        self._rng = random.Random(spec.seed)
        self._ends_s = now_s + spec.duration_s if spec.duration_s > 0 else math.inf
        self._selected = 0
        self._held: dict[K, tuple[bytes, float]] = {}  # reorder: publisher -> (payload, until)

    def active(self, now_s: float) -> bool:
        """Still selecting messages: neither its duration nor its count is over."""
        return now_s < self._ends_s and not 0 < self.spec.count <= self._selected

    def finished(self, now_s: float) -> bool:
        """Over, and nothing held back any more: the fault can go."""
        return not self._held and not self.active(now_s)

    def on_message(self, key: K, payload: bytes, now_s: float) -> list[tuple[float, bytes]]:
        """What to send for one message put on `key`: (delay_s, payload) pairs in order, delay 0
        meaning now. A message reorder holds back is in none of them: it comes right after the
        next message on its key (which is never selected itself), or from `release`."""
        active = self.active(now_s)
        if active:
            self.counts["seen"] += 1
        held = self._held.pop(key, None)
        if held is not None:
            return [(0.0, payload), (0.0, held[0])]
        if not active or self._rng.random() >= self.spec.probability:
            return [(0.0, payload)]
        spec = self.spec
        self._selected += 1
        self.counts[COUNTED[spec.action]] += 1
        if spec.action == "drop":
            return []
        if spec.action == "delay":
            ms = spec.delay_ms + self._rng.uniform(-spec.jitter_ms, spec.jitter_ms)
            return [(max(ms, 0.0) / 1000.0, payload)]
        if spec.action == "duplicate":
            return [(0.0, payload), (0.0, payload)]
        if spec.action == "reorder":
            self._held[key] = (payload, now_s + REORDER_WAIT_S)
            return []
        return [(0.0, self._corrupt(payload))]

    def _corrupt(self, payload: bytes) -> bytes:
        """The payload with 1 to 3 of its bytes XOR-ed with random non-zero values."""
        out = bytearray(payload)
        for i in self._rng.sample(range(len(out)), min(self._rng.randint(1, 3), len(out))):
            out[i] ^= self._rng.randint(1, 255)
        return bytes(out)

    def held_until(self, key: K) -> float | None:
        """When the message held back on `key` goes out alone (None: nothing held)."""
        held = self._held.get(key)
        return None if held is None else held[1]

    def release(self, key: K, now_s: float) -> list[bytes]:
        """The message held back on `key` if its wait is over ([]: none, or not yet)."""
        held = self._held.get(key)
        if held is None or held[1] > now_s:
            return []
        del self._held[key]
        return [held[0]]

    def take_held(self) -> list[tuple[K, bytes]]:
        """Every message held back, no longer held (the fault is cleared or closed)."""
        out = [(key, payload) for key, (payload, _) in self._held.items()]
        self._held.clear()
        return out


def _controller_of(stream: keys.Stream, key_expr: str) -> str:
    """The controller chunk of a per-controller stream's key ("" for other streams)."""
    if not stream.per_controller:
        return ""
    template = stream.key.split("/")
    return key_expr.split("/")[template.index("{controller}") - len(template)]


class InterposedPublisher:
    """A zenoh publisher behind the interposer. `put` is an attribute: zenoh's own put while no
    fault targets this publisher, the interposer's faulty path while one does (routed by
    `Interposer`); every other attribute is the zenoh publisher's (`matching_status`, ...)."""

    __slots__ = ("__weakref__", "_interposer", "controller", "fault", "publisher", "put",
                 "stream_key")

    def __init__(self, interposer: Interposer, publisher: zenoh.Publisher, stream: keys.Stream,
                 key_expr: str) -> None:
        self._interposer = interposer
        self.publisher = publisher
        self.stream_key = stream.key
        self.controller = _controller_of(stream, key_expr)
        self.fault: MessageFault[InterposedPublisher] | None = None
        self.put: Callable[[bytes], None] = publisher.put

    def put_faulty(self, payload: bytes) -> None:
        self._interposer._put_through(self, payload)

    def undeclare(self) -> None:
        self.publisher.undeclare()

    def __getattr__(self, name: str) -> Any:
        return getattr(self.publisher, name)


def _send_quietly(sends: Iterable[tuple[InterposedPublisher, bytes]]) -> None:
    """Send what was delayed or held back; a publisher or session closed since is ignored."""
    for publisher, payload in sends:
        with contextlib.suppress(zenoh.ZError):
            publisher.publisher.put(payload)


# (send at, order, publisher, payload, None) or, for a held-back message's wait:
# (wait ends, order, publisher, b"", its fault)
_Scheduled = tuple[float, int, InterposedPublisher, bytes,
                   MessageFault[InterposedPublisher] | None]


class Interposer:
    """The message faults of one process (its `role`), applied at its publishers."""

    def __init__(self, role: str) -> None:
        if role not in keys.ROLES:
            raise ValueError(f"unknown role {role!r}; roles: {', '.join(keys.ROLES)}")
        self.role = role
        self._cond = threading.Condition()  # guards everything below
        self._faults: dict[str, MessageFault[InterposedPublisher]] = {}  # by stream template
        self._publishers: weakref.WeakSet[InterposedPublisher] = weakref.WeakSet()
        self._stats: dict[str, dict[str, int]] = {}
        self._queue: list[_Scheduled] = []  # a heap
        self._order = itertools.count()
        self._thread: threading.Thread | None = None
        self._closed = False

    def wrap(self, publisher: zenoh.Publisher, stream: keys.Stream,
             key_expr: str) -> InterposedPublisher:
        wrapped = InterposedPublisher(self, publisher, stream, key_expr)
        with self._cond:
            self._publishers.add(wrapped)
            self._route(wrapped)
        return wrapped

    def apply(self, spec: FaultSpec) -> str:
        """Start a message fault on spec.stream, replacing the one it has (or clear, for a
        "clear" spec); returns what was done, in one line."""
        if spec.kind == "clear":
            self.clear(spec.stream)
            return spec.describe()
        fault: MessageFault[InterposedPublisher] = MessageFault(spec, time.monotonic())
        stream = keys.stream(spec.stream)
        if stream.publisher != self.role and not keys.key_of_role(stream, self.role):
            raise FaultSpecError(f"fault stream: {spec.stream} is published by "
                                 f"{stream.publisher_text}, not by {self.role}")
        with self._cond:
            if self._closed:
                raise RuntimeError("the interposer is closed")
            fault.counts = self._stats.setdefault(spec.stream, fault.counts)
            old = self._faults.get(spec.stream)
            self._faults[spec.stream] = fault
            self._route_stream(spec.stream)
            held = old.take_held() if old is not None else []
        _send_quietly(held)
        return spec.describe()

    def clear(self, stream: str = "") -> None:
        """End the fault of `stream` ("": every fault). Messages held back by reorder go out
        now; delayed ones still go out when due."""
        with self._cond:
            ended = [self._faults.pop(s) for s in ([stream] if stream else list(self._faults))
                     if s in self._faults]
            for fault in ended:
                self._route_stream(fault.spec.stream)
            held = [h for fault in ended for h in fault.take_held()]
        _send_quietly(held)

    def stats(self) -> dict[str, dict[str, int]]:
        """Per stream template that had a fault: the COUNTS, over every fault it had."""
        with self._cond:
            return {stream: dict(counts) for stream, counts in self._stats.items()}

    def close(self) -> None:
        """End every fault and stop the scheduler thread; messages still delayed or held back
        are dropped (counted). The wrapped publishers pass every message through afterwards."""
        with self._cond:
            self._closed = True
            for _, _, publisher, _, fault in self._queue:
                if fault is None:
                    self._stats[publisher.stream_key]["dropped"] += 1
            self._queue.clear()
            for fault in self._faults.values():
                fault.counts["dropped"] += len(fault.take_held())
            self._faults.clear()
            for publisher in self._publishers:
                self._route(publisher)
            self._cond.notify_all()
            thread = self._thread
        if thread is not None:
            thread.join()

    # Under the lock from here on (but _run and the sends).

    def _route(self, publisher: InterposedPublisher) -> None:
        """Point the publisher's put at the fault that targets it, or at zenoh's own put."""
        fault = self._faults.get(publisher.stream_key)
        if fault is not None and fault.spec.controller not in ("", publisher.controller):
            fault = None
        publisher.fault = fault
        publisher.put = publisher.publisher.put if fault is None else publisher.put_faulty

    def _route_stream(self, stream: str) -> None:
        for publisher in self._publishers:
            if publisher.stream_key == stream:
                self._route(publisher)

    def _put_through(self, publisher: InterposedPublisher, payload: bytes) -> None:
        """The faulty path of a put (called without the lock)."""
        now = time.monotonic()
        with self._cond:
            fault = publisher.fault
            sends = [(0.0, payload)] if fault is None else fault.on_message(publisher, payload,
                                                                            now)
            if fault is not None:
                held_until = fault.held_until(publisher)
                if held_until is not None:
                    self._schedule(held_until, publisher, b"", fault)
                self._forget_if_finished(fault, now)
            for delay, later in sends:
                if delay > 0:
                    self._schedule(now + delay, publisher, later, None)
        for delay, payload_now in sends:
            if delay <= 0:
                publisher.publisher.put(payload_now)

    def _forget_if_finished(self, fault: MessageFault[InterposedPublisher], now: float) -> None:
        stream = fault.spec.stream
        if fault.finished(now) and self._faults.get(stream) is fault:
            del self._faults[stream]
            self._route_stream(stream)

    def _schedule(self, at: float, publisher: InterposedPublisher, payload: bytes,
                  fault: MessageFault[InterposedPublisher] | None) -> None:
        heapq.heappush(self._queue, (at, next(self._order), publisher, payload, fault))
        if self._thread is None:
            self._thread = threading.Thread(target=self._run, name=f"interposer-{self.role}",
                                            daemon=True)
            self._thread.start()
        self._cond.notify()

    def _run(self) -> None:
        while (due := self._next_due()) is not None:
            _send_quietly(due)

    def _next_due(self) -> list[tuple[InterposedPublisher, bytes]] | None:
        """Wait for the next scheduled send that is due; None once closed."""
        with self._cond:
            while not self._closed:
                now = time.monotonic()
                if self._queue and self._queue[0][0] <= now:
                    _, _, publisher, payload, fault = heapq.heappop(self._queue)
                    if fault is None:
                        return [(publisher, payload)]
                    released = fault.release(publisher, now)
                    self._forget_if_finished(fault, now)
                    return [(publisher, p) for p in released]
                self._cond.wait(self._queue[0][0] - now if self._queue else None)
            return None


_installed: Interposer | None = None


def install(role: str) -> Interposer:
    """Install an interposer in this process: publishers declared from now on are wrapped."""
    global _installed
    if _installed is not None:
        raise RuntimeError(f"an interposer is installed already (role {_installed.role})")
    _installed = Interposer(role)
    return _installed


def uninstall() -> None:
    """Close the installed interposer, if any: publishers declared from now on are zenoh's own
    (those wrapped before pass every message through)."""
    global _installed
    interposer, _installed = _installed, None
    if interposer is not None:
        interposer.close()


def installed() -> Interposer | None:
    return _installed
