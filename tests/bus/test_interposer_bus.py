"""The message-fault interposer against REAL zenoh: a router process, two client sessions, the
publisher from `session.declare_publisher` in one and a subscriber in the other."""

from __future__ import annotations

import time
import uuid
from collections.abc import Iterator
from typing import Any

import pytest
import zenoh

from handarm.protocol import interposer, keys, session
from handarm.protocol.fault_spec import FaultSpec
from handarm.protocol.interposer import InterposedPublisher, Interposer

SETPOINT = keys.SYS_SETPOINT
N = 100
PERIOD_S = 0.001  # about the real 1 kHz
ARRIVAL_TIMEOUT_S = 5.0
QUIET_S = 0.2  # after the last expected message: nothing else may come


@pytest.fixture
def faults() -> Iterator[Interposer]:
    """An interposer installed in this process as kinematics; always uninstalled."""
    try:
        yield interposer.install("kinematics")
    finally:
        interposer.uninstall()


class Link:
    """A publisher of sys/setpoint in session `a`, what session `b` receives of it, stamped."""

    def __init__(self, a: zenoh.Session, b: zenoh.Session) -> None:
        self.a = a
        self.deployment = f"ipose-{uuid.uuid4().hex[:8]}"  # this test's keys only
        self.got: list[tuple[float, int]] = []  # (monotonic arrival, number)
        self.sent: list[float] = []
        self._sub = b.declare_subscriber(
            keys.wildcard(self.deployment, SETPOINT),
            lambda s: self.got.append((time.monotonic(), int.from_bytes(s.payload.to_bytes(),
                                                                        "big"))))

    def publisher(self) -> zenoh.Publisher | InterposedPublisher:
        pub = session.declare_publisher(self.a, SETPOINT, keys.key(self.deployment, SETPOINT))
        deadline = time.monotonic() + ARRIVAL_TIMEOUT_S
        while not pub.matching_status.matching:
            assert time.monotonic() < deadline, "the subscriber never matched the publisher"
            time.sleep(0.005)
        return pub

    def send(self, pub: zenoh.Publisher | InterposedPublisher, n: int = N) -> None:
        for i in range(n):
            self.sent.append(time.monotonic())
            pub.put(i.to_bytes(4, "big"))
            time.sleep(PERIOD_S)

    def received(self, expected: int) -> list[int]:
        """The numbers received, once `expected` of them came (and a quiet while after)."""
        deadline = time.monotonic() + ARRIVAL_TIMEOUT_S
        while len(self.got) < expected and time.monotonic() < deadline:
            time.sleep(0.005)
        time.sleep(QUIET_S)
        return [i for _, i in self.got]


@pytest.fixture
def link(router: str) -> Iterator[Link]:
    sessions: list[zenoh.Session] = []
    try:
        for _ in range(2):
            sessions.append(zenoh.open(session.make_config("client", [router])))
        yield Link(*sessions)
    finally:
        for s in sessions:
            s.close()


def message_fault(action: str, **kw: Any) -> FaultSpec:
    return FaultSpec(kind="message", action=action, stream="sys/setpoint", **kw)


def test_no_fault_delivers_everything_in_order(faults: Interposer, link: Link) -> None:
    pub = link.publisher()
    assert isinstance(pub, InterposedPublisher)
    link.send(pub)
    assert link.received(N) == list(range(N))
    assert faults.stats() == {}


def test_a_burst_of_drops_loses_exactly_that_many(faults: Interposer, link: Link) -> None:
    pub = link.publisher()
    faults.apply(message_fault("drop", probability=0.3, count=10, seed=4))
    link.send(pub)
    got = link.received(N - 10)
    assert len(got) == N - 10 and got == sorted(got)
    missing = sorted(set(range(N)) - set(got))
    assert len(missing) == 10 and missing != list(range(10))  # p < 1: not simply the first ten
    assert faults.stats()["sys/setpoint"]["dropped"] == 10


def test_a_delay_holds_every_message_back(faults: Interposer, link: Link) -> None:
    pub = link.publisher()
    faults.apply(message_fault("delay", delay_ms=30))
    link.send(pub)
    assert link.received(N) == list(range(N))
    lags = [t - link.sent[i] for t, i in link.got]
    assert min(lags) >= 0.030, min(lags)
    assert faults.stats()["sys/setpoint"]["delayed"] == N


def test_reorder_swaps_neighbours_on_the_wire(faults: Interposer, link: Link) -> None:
    pub = link.publisher()
    faults.apply(message_fault("reorder", count=10))
    link.send(pub, 40)
    swapped = [i ^ 1 for i in range(20)]  # 1, 0, 3, 2, ...
    assert link.received(40) == swapped + list(range(20, 40))
    assert faults.stats()["sys/setpoint"]["reordered"] == 10


def test_uninstall_restores_plain_publishers(faults: Interposer, link: Link) -> None:
    wrapped = link.publisher()
    faults.apply(message_fault("drop"))
    interposer.uninstall()
    plain = link.publisher()
    assert isinstance(plain, zenoh.Publisher) and not isinstance(plain, InterposedPublisher)
    link.send(wrapped, 10)  # uninstalled: its fault is gone too
    link.send(plain, 10)
    assert link.received(20) == list(range(10)) * 2
