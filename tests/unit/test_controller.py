"""The controller's state machine, set-point rules, interpolation and watchdog, in ticks."""

from __future__ import annotations

import numpy as np
import pytest

from handarm.servo_emulator.controller import Controller, ControllerConfig

N = 2
QLIM = np.array([[-1.0, -1.0], [1.0, 1.0]])
VMAX = np.array([2.0, 2.0])
RES = np.array([1e-4, 1e-4])


def config(**kw) -> ControllerConfig:
    return ControllerConfig(name="test", qlim=QLIM, qdot_max=VMAX, resolution=RES,
                            decel_limit=np.array([4.0, 4.0]), **kw)


class Harness:
    """A controller on an ideal plant: the measured position is the command."""

    def __init__(self, **kw) -> None:
        self.c = Controller(config(**kw))
        self.q = np.array([0.1, -0.2])
        self.seq = 0
        self.tick()

    def tick(self, n: int = 1) -> None:
        for _ in range(n):
            q_cmd, _ = self.c.tick(self.q.copy())
            self.q = q_cmd.copy()

    def send(self, q, qdot=(0.0, 0.0), seq: int | None = None, epoch: int = 1,
             sender: str = "servo_comm") -> str:
        if seq is None:
            self.seq += 1
            seq = self.seq
        return self.c.accept_setpoint({"sender": sender, "epoch": epoch, "seq": seq,
                                       "q": np.asarray(q, float),
                                       "qdot": np.asarray(qdot, float), "origin_ns": 5}, 7)

    def trip_and_reset(self, sender: str = "servo_comm", epoch: int = 1) -> bool:
        """An estop, the standstill (the ideal plant stops with the command), a reset."""
        self.c.command("estop", self.q)
        while not self.c.standstill:
            self.tick()
        return self.c.command("reset", self.q, sender, epoch)


def test_start_ready_then_running_only_from_the_held_position() -> None:
    h = Harness()
    assert h.c.mode == "READY" and np.allclose(h.c.hold_q, [0.1, -0.2])
    assert h.send([0.2, -0.2]) == "rejected_mode"  # 1000 counts away from hold_q
    assert h.c.mode == "READY" and h.c.counters.rejected_mode == 1
    assert h.send([0.1 + 1.5e-4, -0.2]) == "applied"  # within 2 counts
    assert h.c.mode == "RUNNING"


def test_duplicates_reordering_and_foreign_epochs() -> None:
    h = Harness()
    h.send([0.1, -0.2], seq=10)  # the first one applied in READY: its sender owns them
    assert h.c.owner == ("servo_comm", 1)
    h.tick()
    assert h.send([0.1, -0.2], seq=10) == "rejected_stale"  # duplicate
    assert h.send([0.1, -0.2], seq=9) == "rejected_stale"  # reordered, older
    assert h.send([0.101, -0.2], seq=11) == "applied"
    assert h.send([0.1, -0.2], seq=1, epoch=0) == "rejected_foreign"  # an older epoch
    assert h.send([0.101, -0.2], seq=12, epoch=2) == "rejected_foreign"  # never adopted
    assert h.send([0.101, -0.2], seq=12, sender="rogue") == "rejected_foreign"
    assert h.send([0.101, -0.2], seq=12) == "applied"  # the owner goes on
    c = h.c.counters
    assert (c.applied, c.rejected_stale, c.rejected_foreign, c.received) == (3, 2, 3, 8)
    assert h.c.owner == ("servo_comm", 1) and h.c.mode == "RUNNING"


def test_a_reset_names_the_owner() -> None:
    h = Harness()
    h.send([0.1, -0.2])
    h.tick()
    # servo_comm restarted (a new epoch): refused until its reset
    assert h.send(h.q, seq=1, epoch=2) == "rejected_foreign"
    assert h.trip_and_reset(epoch=2) and h.c.owner == ("servo_comm", 2)
    assert h.send(h.c.hold_q, seq=1, epoch=1) == "rejected_foreign"  # the old epoch is out
    assert h.send(h.c.hold_q, seq=1, epoch=2) == "applied"  # its sequence starts again
    assert h.c.mode == "RUNNING"
    # a reset by the same owner keeps its sequence: a replayed old seq stays stale
    h.tick()
    assert h.trip_and_reset(epoch=2)
    assert h.send(h.c.hold_q, seq=1, epoch=2) == "rejected_stale"
    assert h.send(h.c.hold_q, seq=2, epoch=2) == "applied"


def test_limits_are_refused_and_the_command_does_not_move() -> None:
    h = Harness()
    h.send([0.1, -0.2])
    h.tick()
    before = h.c.q_cmd.copy()
    for q, qd in (([1.5, -0.2], [0, 0]),  # outside the joint limit
                  ([0.1, -0.2], [2.5, 0]),  # feed-forward above the velocity limit
                  ([0.2, -0.2], [0, 0]),  # a 0.1 rad jump in 1 ms: 100 rad/s
                  ([np.nan, -0.2], [0, 0])):
        assert h.send(q, qd) in ("rejected_limits", "rejected_invalid")
    h.tick()
    assert np.array_equal(h.c.q_cmd, before)
    assert h.c.counters.rejected_limits == 3 and h.c.counters.rejected_invalid == 1


def test_linear_interpolation_over_a_28_ms_period() -> None:
    h = Harness(setpoint_period_s=0.028, watchdog_s=0.2)
    h.send([0.1, -0.2])
    h.tick(28)
    goal = np.array([0.128, -0.2])  # 1 rad/s
    assert h.send(goal, [1.0, 0.0]) == "applied"
    path = []
    for _ in range(28):
        h.tick()
        path.append(h.c.q_cmd[0])
    assert np.allclose(np.diff(path), 1e-3, atol=1e-12)  # equal steps: linear
    assert path[-1] == pytest.approx(0.128, abs=1e-12)


def test_watchdog_trips_20_ticks_after_the_last_setpoint_never_earlier() -> None:
    h = Harness()
    q = np.array([0.1, -0.2])
    h.send(q)
    v = np.array([1.0, -1.0])  # half the velocity limit
    for _ in range(50):
        h.tick()
        q = q + v * 1e-3
        assert h.send(q, v) == "applied"
    received_at = h.c.tick_count  # the tick the last set-point arrived before
    trip_tick = None
    for _ in range(40):
        executing = h.c.tick_count
        h.tick()
        if h.c.mode == "SAFE_HOLD":
            trip_tick = executing
            break
        assert h.c.qdot_cmd == pytest.approx(v)  # extrapolating the last velocity
    assert trip_tick is not None and h.c.fault == "watchdog"
    assert trip_tick - received_at == 20  # 20 ticks after the last valid set-point
    assert h.c.counters.missed_periods == 19


def test_safe_hold_decelerates_within_the_limit_holds_and_waits_for_reset() -> None:
    h = Harness()
    q = np.array([0.1, -0.2])
    h.send(q)
    v = np.array([1.0, -1.0])
    for _ in range(30):
        h.tick()
        q = q + v * 1e-3
        h.send(q, v)
    h.c.command("estop", h.q)
    speeds = []
    for _ in range(400):
        h.tick()
        speeds.append(h.c.qdot_cmd.copy())
    speeds = np.array(speeds)
    assert np.max(np.abs(np.diff(speeds, axis=0))) <= 4.0 * 1e-3 + 1e-12  # <= 4 rad/s^2
    stop_tick = int(np.argmax(np.all(speeds == 0, axis=1)))
    assert stop_tick <= 1.0 / 4.0 / 1e-3 + 1  # v0 / a
    assert h.c.standstill and h.c.mode == "SAFE_HOLD" and h.c.fault == "estop"
    held = h.c.q_cmd.copy()
    assert h.send(held) == "rejected_mode"  # latched: no set-point until reset
    h.tick(100)
    assert np.array_equal(h.c.q_cmd, held)
    assert h.c.command("reset", h.q, "servo_comm", 1)
    assert h.c.mode == "READY" and h.c.fault == "none"
    assert h.send(held + 1e-2) == "rejected_mode"  # the first set-point must be hold_q
    assert h.send(held) == "applied" and h.c.mode == "RUNNING"


def test_reset_is_refused_while_moving() -> None:
    h = Harness()
    q = np.array([0.1, -0.2])
    h.send(q)
    for _ in range(10):
        h.tick()
        q = q + np.array([1.0, 0.0]) * 1e-3
        h.send(q, [1.0, 0.0])
    h.c.command("estop", h.q)
    h.tick(5)
    assert not h.c.standstill
    assert not h.c.command("reset", h.q) and h.c.mode == "SAFE_HOLD"


@pytest.mark.parametrize("kw", [{"watchdog_s": 0.0}, {"watchdog_s": 0.001}, {"watchdog_s": 0.3},
                                {"setpoint_period_s": 0.0015},
                                {"setpoint_period_s": 0.028, "watchdog_s": 0.05}])
def test_bad_configurations_are_refused(kw: dict) -> None:
    with pytest.raises(ValueError):
        config(**kw)


def test_a_position_read_beyond_a_limit_is_held_at_the_limit() -> None:
    c = Controller(config())
    c.tick(np.array([1.00004, -0.2]))  # braking ended at the limit; the encoder reads past it
    assert c.mode == "READY" and c.hold_q.tolist() == [1.0, -0.2]
    ok = c.accept_setpoint({"sender": "servo_comm", "epoch": 1, "seq": 1,
                            "q": c.hold_q.copy(), "qdot": np.zeros(2), "origin_ns": 5}, 7)
    assert ok == "applied"  # the bumpless first set-point is one the limits accept


def test_a_set_point_older_than_its_max_age_is_stale() -> None:
    c = Controller(config(max_age_s=0.02))
    c.tick(np.array([0.1, -0.2]))
    old = {"sender": "servo_comm", "epoch": 1, "seq": 1, "q": c.hold_q.copy(),
           "qdot": np.zeros(2), "origin_ns": 0}
    assert c.accept_setpoint(old, 20_000_001) == "rejected_stale"
    assert c.accept_setpoint({**old, "seq": 2}, 20_000_000) == "applied"  # at the bound
    assert c.counters.rejected_stale == 1
