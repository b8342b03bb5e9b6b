"""Injected faults of the emulated hardware (servo_emulator/hardware_faults.py), counted in ticks.

Sensor faults do not touch the plant, so a twin Hardware without the fault gives the live
readings bit for bit: every unaffected sample must equal the twin's.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import pytest

from handarm.kinematics.contact import Plane
from handarm.protocol.fault_spec import FaultSpec, FaultSpecError
from handarm.servo_emulator.emulator_params import EmulatorParams
from handarm.servo_emulator.hardware import JOINTS, Hardware
from handarm.servo_emulator.sensors import Reading

SETTLE = 5  # ticks before a fault


def make(**kw: Any) -> Hardware:
    hw = Hardware(EmulatorParams(**kw), Plane())
    for _ in range(SETTLE):
        hw.tick()
    return hw


def sensor(**kw: Any) -> FaultSpec:
    return FaultSpec(kind="sensor", **kw)


def ctrl(**kw: Any) -> FaultSpec:
    return FaultSpec(kind="controller", **kw)


def rows(r: Reading) -> np.ndarray:
    """The four sensors' values (4, 3): tip1, tip2, tip3, palm."""
    return np.vstack([r.tips, r.palm])


def readings(hw: Hardware, n: int) -> list[Reading]:
    out = []
    for _ in range(n):
        r = hw.tick().reading
        assert r is not None  # 1 kHz sensors: a sample every tick
        out.append(r)
    return out


def clean_read(hw: Hardware, j: int) -> float:
    """The encoder read of joint j from the plant's true q (nearest count)."""
    res = hw.plant_params.resolution[j]
    return math.floor(hw.state.q[j] / res + 0.5) * res


def setpoint(hw: Hardware, name: str, seq: int, q: np.ndarray | None = None) -> dict:
    c = hw.controllers[name]
    return {"sender": "servo_comm", "epoch": 1, "seq": seq,
            "q": c.hold_q.copy() if q is None else q, "qdot": np.zeros(len(JOINTS[name])),
            "origin_ns": 1}


# --- sensor faults -----------------------------------------------------------------------------

def test_frozen_sensor_repeats_its_last_reading_bit_for_bit_then_lives_again() -> None:
    hw, twin = make(), make()
    before = rows(hw.sensors.last).copy()
    flag = int(hw.sensors.last.saturated[1])
    hw.inject(sensor(action="frozen", sensor="tip2", count=4))
    got, live = readings(hw, 8), readings(twin, 8)
    for k, (r, t) in enumerate(zip(got, live, strict=True)):
        others = [0, 2, 3]
        assert np.array_equal(rows(r)[others], rows(t)[others])  # the others: live
        if k < 4:
            assert np.array_equal(rows(r)[1], before[1]) and r.saturated[1] == flag
            assert not np.array_equal(rows(t)[1], before[1])  # the live value moved
        else:
            assert np.array_equal(rows(r)[1], rows(t)[1])
    assert len({tuple(rows(r)[1]) for r in got[4:]}) == 4  # live noise: all different
    assert [r.sample for r in got] == [t.sample for t in live]  # samples kept coming
    assert hw.active_faults() == []


def test_nan_only_on_the_chosen_sensor() -> None:
    hw, twin = make(), make()
    hw.inject(sensor(action="nan", sensor="palm", count=3))
    got, live = readings(hw, 5), readings(twin, 5)
    for k, (r, t) in enumerate(zip(got, live, strict=True)):
        assert np.array_equal(r.tips, t.tips)
        if k < 3:
            assert np.all(np.isnan(r.palm)) and r.saturated[3] == 0
        else:
            assert np.array_equal(r.palm, t.palm)


def test_spike_adds_its_magnitude_on_the_counted_samples_only() -> None:
    hw, twin = make(), make()
    hw.inject(sensor(action="spike", sensor="tip1", magnitude=5.0, count=3))
    got, live = readings(hw, 6), readings(twin, 6)
    for k, (r, t) in enumerate(zip(got, live, strict=True)):
        np.testing.assert_allclose(r.tips[0] - t.tips[0], 5.0 if k < 3 else 0.0, atol=1e-12)
        assert np.array_equal(rows(r)[1:], rows(t)[1:])
    hw.inject(sensor(action="spike", sensor="all", magnitude=-2.0))  # count 0: one sample
    got, live = readings(hw, 3), readings(twin, 3)
    diffs = [rows(r) - rows(t) for r, t in zip(got, live, strict=True)]
    np.testing.assert_allclose(diffs[0], -2.0, atol=1e-12)
    assert not np.any(diffs[1]) and not np.any(diffs[2])


def test_spike_is_added_before_the_saturation() -> None:
    hw = make()
    hw.inject(sensor(action="spike", sensor="tip3", magnitude=100.0))
    r = readings(hw, 1)[0]
    assert np.all(r.tips[2] == 20.0) and r.saturated[2] == 1


def test_saturation_reads_full_scale_and_sets_the_flag() -> None:
    hw, twin = make(), make()
    hw.inject(sensor(action="saturation", sensor="tip3", count=2))
    got, live = readings(hw, 3), readings(twin, 3)
    for r in got[:2]:
        assert np.all(r.tips[2] == 20.0) and list(r.saturated) == [0, 0, 1, 0]
    assert np.array_equal(got[2].tips, live[2].tips) and not np.any(got[2].saturated)
    hw.inject(sensor(action="saturation", sensor="palm", count=1))
    r = readings(hw, 1)[0]
    assert np.all(r.palm == 50.0) and list(r.saturated) == [0, 0, 0, 1]


def test_bias_drift_grows_linearly_at_its_rate() -> None:
    hw, twin = make(), make()
    assert np.all(hw.tick().palm == 0.0) and np.all(twin.tick().palm == 0.0)  # no contact
    hw.inject(sensor(action="bias_drift", sensor="palm", magnitude=2.0, duration_s=0.5))
    got, live = readings(hw, 600), readings(twin, 600)
    palm = np.array([r.palm for r in got[:500]])
    t = np.arange(1, 501) * hw.params.tick_s  # the sample of tick T is taken at its end
    for axis in range(3):  # the raw readings: the drift on the sensor's noise
        slope = np.polyfit(t, palm[:, axis], 1)[0]
        assert slope == pytest.approx(2.0, rel=0.01)
    drift = palm - np.array([r.palm for r in live[:500]])
    np.testing.assert_allclose(drift, 2.0 * t[:, None] * np.ones(3), atol=1e-12)
    for r, w in zip(got[500:], live[500:], strict=True):  # 0.5 s = 500 ticks, then over
        assert np.array_equal(r.palm, w.palm)
    assert all(np.array_equal(r.tips, w.tips) for r, w in zip(got, live, strict=True))


def test_noise_times_ten_gives_ten_times_the_std() -> None:
    hw = make()
    n = hw.params.sensors.noise_N
    base = np.array([r.palm for r in readings(hw, 2000)])  # palm: no contact, bias 0
    assert np.std(base) == pytest.approx(n, rel=0.1)
    hw.inject(sensor(action="noise", sensor="palm", magnitude=10.0))
    got = readings(hw, 2000)
    noisy = np.array([r.palm for r in got])
    assert np.std(noisy) == pytest.approx(10 * n, rel=0.1)
    assert np.std(noisy, axis=0) == pytest.approx(np.full(3, 10 * n), rel=0.15)


def test_noise_times_1_5_is_the_total_std_not_the_extra() -> None:
    hw = make()
    hw.inject(sensor(action="noise", sensor="palm", magnitude=1.5))
    noisy = np.array([r.palm for r in readings(hw, 4000)])
    # an extra 1.5 x noise_N on top of the sensor's own would give sqrt(1 + 2.25) = 1.80 x
    assert np.std(noisy) == pytest.approx(1.5 * hw.params.sensors.noise_N, rel=0.05)


def test_noise_on_a_noiseless_sensor_uses_0_02_N() -> None:
    from handarm.servo_emulator.emulator_params import SensorParams

    hw = make(sensors=SensorParams(noise_N=0.0))
    hw.inject(sensor(action="noise", sensor="palm", magnitude=5.0))
    noisy = np.array([r.palm for r in readings(hw, 2000)])
    assert np.std(noisy) == pytest.approx(5 * 0.02, rel=0.1)


def test_probability_affects_samples_independently_and_count_counts_the_affected() -> None:
    hw, twin = make(), make()
    hw.inject(sensor(action="spike", sensor="tip1", magnitude=1.0, probability=0.3, count=40,
                     seed=7))
    got, live = readings(hw, 400), readings(twin, 400)
    hit = [bool(r.tips[0, 0] - t.tips[0, 0] > 0.5) for r, t in zip(got, live, strict=True)]
    assert sum(hit) == 40
    last = max(k for k, h in enumerate(hit) if h)
    assert 40 / 0.3 * 0.6 < last + 1 < 40 / 0.3 * 1.6  # ~133 samples for 40 at p = 0.3
    assert not all(hit[:40])
    rng = np.random.default_rng(7)  # the fault's own generator: one draw per sample
    expected = [k for k in range(400) if rng.random() < 0.3][:40]
    assert [k for k, h in enumerate(hit) if h] == expected


# --- controller faults -------------------------------------------------------------------------

def test_freeze_hangs_the_controller_for_its_duration_then_it_resumes() -> None:
    hw = make()
    puma, hand = hw.controllers["puma"], hw.controllers["hand_a"]
    ticks, hand_ticks = puma.tick_count, hand.tick_count
    received = puma.counters.received
    tau_g = hw.state.tau[1]  # the shoulder holds the arm against gravity
    assert abs(tau_g) > 10
    text = hw.inject(ctrl(action="freeze", controller="puma", duration_s=0.005))
    assert "5 ticks" in text and hw.frozen("puma") and not hw.frozen("hand_a")
    q_cmd = hw._q_cmd[JOINTS["puma"]].copy()
    for k in range(5):
        assert hw.setpoint("puma", setpoint(hw, "puma", k + 1), 1) == "rejected_frozen"
        assert hw.command("puma", "estop") is False
        hw.tick()
        assert hw.frozen("puma"), k
        assert puma.tick_count == ticks and puma.mode == "READY"
        assert hand.tick_count == hand_ticks + k + 1
        assert np.array_equal(hw._q_cmd[JOINTS["puma"]], q_cmd)  # the PD keeps servoing it
        assert hw.state.tau[1] == pytest.approx(tau_g, rel=0.05)
    assert puma.counters.received == received  # never reached the controller
    assert hw.active_faults() != []
    hw.tick()
    assert not hw.frozen("puma") and puma.tick_count == ticks + 1
    assert hw.active_faults() == []
    assert hw.setpoint("puma", setpoint(hw, "puma", 1), 1) == "applied"
    hw.tick()
    assert puma.mode == "RUNNING"


def test_freeze_by_count() -> None:
    hw = make()
    hw.inject(ctrl(action="freeze", controller="hand_b", count=3))
    frozen = []
    for _ in range(5):
        hw.tick()
        frozen.append(hw.frozen("hand_b"))
    assert frozen == [True, True, True, False, False]
    assert hw.controllers["hand_b"].tick_count == SETTLE + 2


def test_encoder_glitch_offsets_the_first_joint_seen_by_the_controller_only() -> None:
    hw, twin = make(), make()
    seen: list[np.ndarray] = []
    puma = hw.controllers["puma"]
    tick = puma.tick

    def spy(q_meas: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        seen.append(q_meas.copy())
        return tick(q_meas)

    puma.tick = spy  # type: ignore[method-assign]
    hw.inject(ctrl(action="encoder_glitch", controller="puma", magnitude=0.01, count=3))
    published, clean = [], []
    for _ in range(6):
        hw.tick()
        twin.tick()
        published.append(hw.q_meas("puma"))
        clean.append(np.array([clean_read(hw, j) for j in range(6)]))
        if len(published) == 1:  # the glitched read does not move the plant: still the twin's
            assert np.array_equal(hw.state.q, twin.state.q)
            assert np.array_equal(hw.state.qd_meas, twin.state.qd_meas)
    offset = np.array(published) - np.array(clean)
    np.testing.assert_allclose(offset[:, 0], [0.01] * 3 + [0.0] * 3, atol=1e-12)
    assert not np.any(offset[:, 1:])  # the other joints are not offset
    for k in range(5):  # the controller's tick k + 1 sees the read published after tick k
        assert np.array_equal(seen[k + 1], published[k])
    # the true q moved by the servo's reaction alone: at most the velocity of three ticks at
    # the amplifier's limit, held over the six ticks
    p = hw.plant_params
    assert 0 < abs(hw.state.q[0] - twin.state.q[0]) < p.tau_max[0] / p.inertia[0] * 3e-3 * 6e-3
    assert hw.active_faults() == []


def test_encoder_glitch_reaches_the_pd_law() -> None:
    hw, twin = make(), make()
    hw.inject(ctrl(action="encoder_glitch", controller="hand_a", magnitude=0.05))  # 1 tick
    hw.tick()
    twin.tick()
    j = JOINTS["hand_a"][0]
    assert hw.state.tau[j] == twin.state.tau[j]  # this tick's PD used the clean read
    hw.tick()
    twin.tick()
    assert hw.state.tau[j] < twin.state.tau[j] - 1e-3  # measured too high: pushes back
    assert hw.q_meas("hand_a")[0] == clean_read(hw, j)  # one read only


# --- clear, replace, refuse, durations ---------------------------------------------------------

def test_clear_ends_every_fault_at_once() -> None:
    hw = make()
    hw.inject(ctrl(action="freeze", controller="hand_a"))
    hw.inject(ctrl(action="encoder_glitch", controller="puma", magnitude=0.02, count=100))
    hw.inject(sensor(action="nan", sensor="all"))
    hw.tick()
    hw.tick()
    assert len(hw.active_faults()) == 3 and hw.frozen("hand_a")
    assert hw.q_meas("puma")[0] != clean_read(hw, 0)
    ticks = hw.controllers["hand_a"].tick_count
    hw.clear()
    assert hw.active_faults() == [] and not hw.frozen("hand_a")
    assert hw.q_meas("puma")[0] == clean_read(hw, 0)  # restored at once
    r = hw.tick().reading
    assert r is not None and np.all(np.isfinite(rows(r)))
    assert hw.controllers["hand_a"].tick_count == ticks + 1
    assert hw.q_meas("puma")[0] == clean_read(hw, 0)
    assert hw.inject(FaultSpec(kind="clear")) == "clear every fault"


def test_a_new_fault_on_the_same_target_replaces_the_old_one() -> None:
    hw, twin = make(), make()
    hw.inject(sensor(action="spike", sensor="tip1", magnitude=5.0, count=0, duration_s=1.0))
    hw.inject(sensor(action="nan", sensor="tip1", count=1))
    assert len(hw.active_faults()) == 1
    r, t = readings(hw, 1)[0], readings(twin, 1)[0]
    assert np.all(np.isnan(r.tips[0]))
    r, t = readings(hw, 1)[0], readings(twin, 1)[0]
    assert np.array_equal(rows(r), rows(t))  # the spike is gone too
    hw.inject(sensor(action="frozen", sensor="all"))
    hw.inject(sensor(action="saturation", sensor="palm"))
    faults = hw.active_faults()
    assert len(faults) == 2 and "still on tip1, tip2, tip3" in faults[0]
    hw.inject(ctrl(action="freeze", controller="puma"))
    hw.inject(ctrl(action="encoder_glitch", controller="puma", magnitude=0.01, count=5))
    assert not hw.frozen("puma") and len(hw.active_faults()) == 3


def test_inject_refuses_message_faults_and_stream_clears() -> None:
    hw = make()
    with pytest.raises(FaultSpecError, match="kind"):
        hw.inject(FaultSpec(kind="message", action="drop", stream="ctrl/{controller}/state"))
    with pytest.raises(FaultSpecError, match="stream"):
        hw.inject(FaultSpec(kind="clear", stream="ctrl/{controller}/state"))
    assert hw.active_faults() == []
    before = hw.tick_count
    hw.tick()
    assert hw.tick_count == before + 1


# 0.043 / 1e-3 = 42.99999999999999 (int() gives 42), 4.001 / 1e-3 = 4001.0000000000005 (ceil()
# gives 4002): only round() gives the ticks
@pytest.mark.parametrize("duration_s", [0.003, 0.043, 4.001])
def test_durations_convert_to_ticks_exactly(duration_s: float) -> None:
    ticks = round(duration_s * 1000)
    hw = make()
    hw.inject(ctrl(action="freeze", controller="hand_b", duration_s=duration_s))
    frozen = []
    for _ in range(ticks + 3):
        hw.tick()
        frozen.append(hw.frozen("hand_b"))
    assert frozen == [True] * ticks + [False] * 3
    assert hw.controllers["hand_b"].tick_count == SETTLE + 3


@pytest.mark.parametrize("duration_s", [0.003, 0.043, 0.071])
def test_sensor_durations_convert_to_samples_exactly(duration_s: float) -> None:
    ticks = round(duration_s * 1000)
    hw, twin = make(), make()
    hw.inject(sensor(action="spike", sensor="tip2", magnitude=1.0, count=1000,
                     duration_s=duration_s))
    got, live = readings(hw, ticks + 3), readings(twin, ticks + 3)
    spiked = [r.tips[1, 0] - t.tips[1, 0] > 0.5 for r, t in zip(got, live, strict=True)]
    assert spiked == [True] * ticks + [False] * 3
    assert hw.active_faults() == []


def test_encoder_glitch_by_duration() -> None:
    hw = make()
    hw.inject(ctrl(action="encoder_glitch", controller="hand_b", magnitude=-0.02, count=1000,
                   duration_s=0.004))
    j = JOINTS["hand_b"][0]
    offsets, listed = [], []
    for _ in range(6):
        hw.tick()
        offsets.append(hw.q_meas("hand_b")[0] - clean_read(hw, j))
        listed.append(len(hw.active_faults()))
    np.testing.assert_allclose(offsets, [-0.02] * 4 + [0.0] * 2, atol=1e-12)
    assert listed == [1, 1, 1, 0, 0, 0]
