"""The message-fault interposer: MessageFault's decisions with numbers, and the Interposer's
routing, clearing and scheduling with a recording stand-in for a zenoh publisher."""

from __future__ import annotations

import math
import random
import threading
import time
from collections.abc import Iterator
from typing import Any

import pytest
import zenoh

from handarm.protocol import interposer, keys
from handarm.protocol.fault_spec import FaultSpec, FaultSpecError
from handarm.protocol.interposer import REORDER_WAIT_S, Interposer, MessageFault

SETPOINT = "sys/setpoint"  # published by kinematics
DIAG = "sys/diag"  # kinematics too


def spec(action: str, stream: str = SETPOINT, **kw: Any) -> FaultSpec:
    return FaultSpec(kind="message", action=action, stream=stream, **kw)


def message(i: int) -> bytes:
    return i.to_bytes(4, "big")


def run(fault: MessageFault[str], n: int, key: str = "k", t0: float = 0.0
        ) -> list[list[tuple[float, bytes]]]:
    """Messages 0..n-1 on `key`, 1 ms apart from t0: each one's sends."""
    return [fault.on_message(key, message(i), t0 + i * 1e-3) for i in range(n)]


def sent(outputs: list[list[tuple[float, bytes]]]) -> list[int]:
    return [int.from_bytes(p, "big") for out in outputs for _, p in out]


# ---------------------------------------------------------------------------------------------
# MessageFault


def test_drop_with_a_probability_is_binomial_and_deterministic_for_a_seed() -> None:
    n, p = 20000, 0.05
    dropped = [i for i, out in enumerate(run(MessageFault(spec("drop", probability=p, seed=7),
                                                          0.0), n)) if not out]
    sigma = math.sqrt(n * p * (1 - p))
    assert abs(len(dropped) - n * p) <= 5 * sigma, len(dropped)
    again = MessageFault(spec("drop", probability=p, seed=7), 0.0)
    assert [i for i, out in enumerate(run(again, n)) if not out] == dropped
    other = MessageFault(spec("drop", probability=p, seed=8), 0.0)
    assert [i for i, out in enumerate(run(other, n)) if not out] != dropped
    assert again.counts == {"seen": n, "dropped": len(dropped), "delayed": 0, "duplicated": 0,
                            "reordered": 0, "corrupted": 0}


def test_a_burst_drops_exactly_count_messages_then_none() -> None:
    fault: MessageFault[str] = MessageFault(spec("drop", count=7), 0.0)
    assert sent(run(fault, 20)) == list(range(7, 20))
    assert fault.counts["dropped"] == 7 and fault.counts["seen"] == 7
    assert not fault.active(1.0) and fault.finished(1.0)


def test_delay_without_and_with_jitter() -> None:
    fault: MessageFault[str] = MessageFault(spec("delay", delay_ms=30), 0.0)
    assert run(fault, 3) == [[(0.030, message(i))] for i in range(3)]
    fault = MessageFault(spec("delay", delay_ms=30, jitter_ms=10, seed=3), 0.0)
    delays = [d for out in run(fault, 2000) for d, _ in out]
    assert len(delays) == 2000 and fault.counts["delayed"] == 2000
    assert 0.020 <= min(delays) < 0.021 and 0.039 < max(delays) <= 0.040
    # clipped at 0: 5 +- 10 ms is 0 for about a quarter of the messages
    fault = MessageFault(spec("delay", delay_ms=5, jitter_ms=10, seed=3), 0.0)
    delays = [d for out in run(fault, 2000) for d, _ in out]
    assert min(delays) == 0.0 and max(delays) <= 0.015
    assert 400 < delays.count(0.0) < 600


def test_duplicate_sends_each_selected_message_twice_in_a_row() -> None:
    fault: MessageFault[str] = MessageFault(spec("duplicate", count=3), 0.0)
    assert sent(run(fault, 5)) == [0, 0, 1, 1, 2, 2, 3, 4]
    assert fault.counts["duplicated"] == 3


def test_reorder_swaps_neighbours() -> None:
    fault: MessageFault[str] = MessageFault(spec("reorder"), 0.0)
    outputs = run(fault, 6)
    assert outputs[0] == [] and sent(outputs) == [1, 0, 3, 2, 5, 4]
    assert fault.counts["reordered"] == 3 and fault.counts["seen"] == 6
    fault = MessageFault(spec("reorder", count=2), 0.0)
    assert sent(run(fault, 7)) == [1, 0, 3, 2, 4, 5, 6]
    assert fault.finished(1.0)


def test_reorder_holds_per_key_and_releases_after_the_wait() -> None:
    fault: MessageFault[str] = MessageFault(spec("reorder"), 0.0)
    assert fault.on_message("a", b"a0", 0.0) == []
    assert fault.on_message("b", b"b0", 0.0) == []  # another publisher: its own hold
    assert fault.on_message("a", b"a1", 0.001) == [(0.0, b"a1"), (0.0, b"a0")]
    assert fault.held_until("b") == REORDER_WAIT_S and fault.held_until("a") is None
    assert fault.release("b", REORDER_WAIT_S - 1e-6) == []
    assert not fault.finished(10.0)  # holds a message
    assert fault.release("b", REORDER_WAIT_S) == [b"b0"]
    assert fault.release("b", 1.0) == [] and fault.held_until("b") is None
    assert fault.on_message("b", b"b1", 0.1) == []  # selected again: held
    assert fault.take_held() == [("b", b"b1")] and fault.held_until("b") is None


def test_corrupt_changes_one_to_three_bytes_of_the_same_length() -> None:
    fault: MessageFault[str] = MessageFault(spec("corrupt", seed=5), 0.0)
    rng = random.Random(1)
    changed = []
    for i in range(1000):
        payload = rng.randbytes(64)
        ((delay, out),) = fault.on_message("k", payload, i * 1e-3)
        assert delay == 0.0 and len(out) == len(payload)
        changed.append(sum(a != b for a, b in zip(out, payload, strict=True)))
    assert set(changed) == {1, 2, 3}
    assert fault.counts["corrupted"] == 1000
    ((_, one),) = fault.on_message("k", b"\x00", 2.0)
    assert one != b"\x00" and len(one) == 1


def test_duration_ends_the_fault() -> None:
    fault: MessageFault[str] = MessageFault(spec("drop", duration_s=1.0), 100.0)
    assert fault.on_message("k", b"x", 100.999) == []
    assert fault.active(100.999) and not fault.finished(100.999)
    assert fault.on_message("k", b"y", 101.0) == [(0.0, b"y")]
    assert fault.finished(101.0) and fault.counts["seen"] == 1


def test_a_fault_is_a_message_fault() -> None:
    with pytest.raises(FaultSpecError, match="sensor"):
        MessageFault(FaultSpec(kind="sensor", action="frozen"), 0.0)


# ---------------------------------------------------------------------------------------------
# Interposer, with a recording publisher


class Recorder:
    """Stands for a zenoh.Publisher: records (monotonic time, payload) of each put."""

    def __init__(self, fail: bool = False) -> None:
        self.got: list[tuple[float, bytes]] = []
        self.fail = fail
        self.arrived = threading.Event()

    def put(self, payload: bytes) -> None:
        if self.fail:
            raise zenoh.ZError("session closed")
        self.got.append((time.monotonic(), payload))
        self.arrived.set()

    def undeclare(self) -> None:
        pass

    @property
    def payloads(self) -> list[bytes]:
        return [p for _, p in self.got]


@pytest.fixture
def kinematics() -> Iterator[Interposer]:
    faults = Interposer("kinematics")
    try:
        yield faults
    finally:
        faults.close()


def wrap(faults: Interposer, stream: str = SETPOINT, controller: str | None = None
         ) -> tuple[interposer.InterposedPublisher, Recorder]:
    pub = Recorder()
    s = keys.stream(stream)
    return faults.wrap(pub, s, keys.key("unit", s, controller)), pub  # type: ignore[arg-type]


def put_all(publisher: interposer.InterposedPublisher, n: int) -> None:
    for i in range(n):
        publisher.put(message(i))


def test_no_fault_is_zenohs_own_put_and_a_burst_ends_by_itself(kinematics: Interposer) -> None:
    wrapped, pub = wrap(kinematics)
    assert wrapped.put == pub.put  # the very bound method: nothing in between
    put_all(wrapped, 3)
    assert kinematics.apply(spec("drop", count=10)) == "drop sys/setpoint, 10 messages"
    assert wrapped.put != pub.put
    put_all(wrapped, 30)
    assert pub.payloads == [message(i) for i in (0, 1, 2, *range(10, 30))]
    assert kinematics.stats() == {SETPOINT: {"seen": 10, "dropped": 10, "delayed": 0,
                                             "duplicated": 0, "reordered": 0, "corrupted": 0}}
    assert wrapped.put == pub.put  # the ended fault is gone
    later, later_pub = wrap(kinematics)
    assert later.put == later_pub.put


def test_a_publisher_declared_during_a_fault_gets_it(kinematics: Interposer) -> None:
    kinematics.apply(spec("drop"))
    wrapped, pub = wrap(kinematics)
    put_all(wrapped, 5)
    assert pub.got == [] and kinematics.stats()[SETPOINT]["dropped"] == 5


def test_a_controller_fault_hits_that_controllers_key_only() -> None:
    faults = Interposer("servo_comm")
    try:
        stream = "ctrl/{controller}/setpoint"
        puma, puma_pub = wrap(faults, stream, "puma")
        hand, hand_pub = wrap(faults, stream, "hand_a")
        faults.apply(spec("drop", stream=stream, controller="hand_a"))
        assert puma.put == puma_pub.put
        put_all(puma, 4)
        put_all(hand, 4)
        assert len(puma_pub.got) == 4 and hand_pub.got == []
        faults.apply(spec("drop", stream=stream))  # replaces it: every controller
        put_all(puma, 4)
        assert len(puma_pub.got) == 4 and faults.stats()[stream]["dropped"] == 8
    finally:
        faults.close()


def test_replacing_and_clearing(kinematics: Interposer) -> None:
    setpoint, setpoint_pub = wrap(kinematics)
    diag, diag_pub = wrap(kinematics, DIAG)
    kinematics.apply(spec("drop"))
    put_all(setpoint, 2)
    kinematics.apply(spec("duplicate"))  # the same stream: replaces the drop
    put_all(setpoint, 2)
    assert setpoint_pub.payloads == [message(0), message(0), message(1), message(1)]
    kinematics.apply(spec("drop", stream=DIAG))
    kinematics.apply(FaultSpec(kind="clear", stream=SETPOINT))
    put_all(setpoint, 1)
    put_all(diag, 1)
    assert len(setpoint_pub.got) == 5 and diag_pub.got == []  # only the set-points' cleared
    assert kinematics.apply(FaultSpec(kind="clear")) == "clear every fault"
    put_all(diag, 1)
    assert diag.put == diag_pub.put and len(diag_pub.got) == 1
    stats = kinematics.stats()
    assert (stats[SETPOINT]["seen"], stats[SETPOINT]["dropped"],
            stats[SETPOINT]["duplicated"]) == (4, 2, 2)
    assert stats[DIAG]["dropped"] == 1


def test_apply_refuses_what_is_not_a_message_fault_of_this_process(
        kinematics: Interposer) -> None:
    with pytest.raises(FaultSpecError, match="sensor"):
        kinematics.apply(FaultSpec(kind="sensor", action="frozen"))
    with pytest.raises(FaultSpecError, match="servo_comm"):
        kinematics.apply(spec("drop", stream="sys/state"))
    assert kinematics.stats() == {}


def test_delays_and_a_held_message_go_out_from_the_scheduler(kinematics: Interposer) -> None:
    wrapped, pub = wrap(kinematics)
    kinematics.apply(spec("delay", delay_ms=20))
    t0 = time.monotonic()
    put_all(wrapped, 3)
    assert pub.got == []
    assert pub.arrived.wait(2.0)
    deadline = time.monotonic() + 2.0
    while len(pub.got) < 3 and time.monotonic() < deadline:
        time.sleep(0.001)
    assert pub.payloads == [message(i) for i in range(3)]
    assert all(t - t0 >= 0.020 for t, _ in pub.got)
    pub.arrived.clear()
    kinematics.apply(spec("reorder", count=1))
    t1 = time.monotonic()
    wrapped.put(b"held")  # nothing follows it: out after REORDER_WAIT_S
    assert pub.arrived.wait(2.0)
    assert pub.got[-1][1] == b"held" and pub.got[-1][0] - t1 >= REORDER_WAIT_S
    deadline = time.monotonic() + 1.0
    while wrapped.put != pub.put and time.monotonic() < deadline:
        time.sleep(0.001)
    assert wrapped.put == pub.put  # finished once the held message went


def test_a_closed_publisher_does_not_stop_the_scheduler(kinematics: Interposer) -> None:
    closed, closed_pub = wrap(kinematics)
    closed_pub.fail = True
    wrapped, pub = wrap(kinematics)
    kinematics.apply(spec("delay", delay_ms=5))
    closed.put(b"lost")
    time.sleep(0.02)
    wrapped.put(b"fine")
    assert pub.arrived.wait(2.0) and pub.payloads == [b"fine"]


def test_close_drops_what_is_still_delayed_or_held() -> None:
    faults = Interposer("kinematics")
    setpoint, setpoint_pub = wrap(faults)
    diag, diag_pub = wrap(faults, DIAG)
    faults.apply(spec("delay", delay_ms=10_000))
    faults.apply(spec("reorder", stream=DIAG))
    put_all(setpoint, 3)
    put_all(diag, 1)
    faults.close()
    assert setpoint_pub.got == [] and diag_pub.got == []
    stats = faults.stats()
    assert (stats[SETPOINT]["delayed"], stats[SETPOINT]["dropped"]) == (3, 3)
    assert (stats[DIAG]["reordered"], stats[DIAG]["dropped"]) == (1, 1)
    put_all(setpoint, 1)  # closed: every message passes
    assert len(setpoint_pub.got) == 1
    with pytest.raises(RuntimeError, match="closed"):
        faults.apply(spec("drop"))


def test_install_and_uninstall() -> None:
    assert interposer.installed() is None
    try:
        faults = interposer.install("kinematics")
        assert interposer.installed() is faults and faults.role == "kinematics"
        with pytest.raises(RuntimeError, match="installed already"):
            interposer.install("kinematics")
    finally:
        interposer.uninstall()
    assert interposer.installed() is None
    interposer.uninstall()  # nothing installed: nothing to do
    with pytest.raises(ValueError, match="role"):
        interposer.install("nobody")
    assert interposer.installed() is None
