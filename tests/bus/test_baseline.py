"""The latency baseline (deploy/bench/relay.py): three relay processes through a real router.

Measured values are printed (`pytest -s` shows them); the bounds asserted are loose on
purpose (a shared 2-core CI machine), the structure is exact.
"""

from __future__ import annotations

import time
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest

from handarm import cli
from handarm.deploy.bench import relay
from handarm.deploy.record.hops import HOPS, percentiles_us
from handarm.protocol import codec
from handarm.protocol import messages as msg
from handarm.protocol.schema import Schema
from handarm.runtime.signals import StopFlag
from handarm.runtime.ticker import run_ticks

TICK_S = 0.001


@pytest.fixture(scope="module")
def at_1khz(router: str, tmp_path_factory: pytest.TempPathFactory
            ) -> Iterator[tuple[relay.Baseline, Path]]:
    out = tmp_path_factory.mktemp("baseline-1khz")
    yield relay.run(router, out, 1000.0, 3.0, TICK_S), out


def test_every_loop_at_1khz_is_complete_and_its_hops_add_up(
        at_1khz: tuple[relay.Baseline, Path]) -> None:
    b, out = at_1khz
    s = b.samples
    print(f"\nMEASURED baseline 1 kHz: {s['origin'].size} samples, {b.overruns} overruns, "
          f"end_to_end {percentiles_us(s['end_to_end'])}")
    assert set(s) == set(relay.SAMPLE_KEYS)
    assert all(v.dtype == np.int64 for v in s.values())
    assert s["origin"].size > 1000  # 3 s at 1 kHz: ~3000
    for hop in HOPS:
        assert (s[hop] > 0).all(), hop
    assert np.array_equal(s["end_to_end"], s["state"] + s["solve"] + s["forward"]
                          + s["deliver"])
    assert (np.diff(s["origin"]) > 0).all()
    assert np.percentile(s["end_to_end"], 50) < 50e6
    assert np.median(np.diff(s["origin"])) == pytest.approx(1e6, rel=0.5)
    assert b.exit_codes == dict.fromkeys(relay.STOP_ORDER, 0)
    assert b.overruns >= 0
    # the hardware's own file holds every sample of its run (the window is a part of it)
    with np.load(out / "baseline.npz") as data:
        assert data["origin"].size >= s["origin"].size
        assert int(data["overruns"]) == b.overruns
    assert sorted(p.name for p in out.iterdir()) == ["baseline.npz", "logs"]
    assert sorted(p.name for p in (out / "logs").iterdir()) == [
        f"relay-{role}.log" for role in sorted(relay.MIRRORS)]


def test_at_500hz_the_kinematics_relays_every_second_tick(
        router: str, tmp_path: Path, at_1khz: tuple[relay.Baseline, Path]) -> None:
    b = relay.run(router, tmp_path, 500.0, 2.0, TICK_S)
    origin = b.samples["origin"]
    gaps = np.diff(origin)
    print(f"\nMEASURED baseline 500 Hz: {origin.size} samples, median gap "
          f"{np.median(gaps) * 1e-6:.3f} ms")
    assert origin.size > 300  # 2 s at 500 Hz: ~1000
    assert np.median(gaps) >= 1.9 * TICK_S * 1e9  # two ticks apart (1 kHz: one)
    assert np.median(gaps) <= 2.5 * TICK_S * 1e9
    per_s_500 = origin.size / 2.0
    per_s_1k = at_1khz[0].samples["origin"].size / 3.0
    assert 0.3 < per_s_500 / per_s_1k < 0.7


def test_payload_sizes_are_the_real_messages() -> None:
    """Encoded here independently (codec.encode, a Header of our own), with values of the
    same msgpack widths as the representative message: tick and seq in 256..65535, time
    stamps above 2**32, non-integer floats."""
    tick, now = 4321, time.monotonic_ns() + 2**32
    epoch = codec.new_epoch()
    sizes = relay.payload_sizes()

    def size(schema: Schema, sender: str, joints: int | None = None, **f: object) -> int:
        header = codec.Header(sender, epoch, tick, t_ns=now, origin_ns=now - 17)
        return len(codec.encode(schema, f, header, joints=joints))

    rng = np.random.default_rng(1)
    expected = {}
    for c, n in msg.CONTROLLER_JOINTS.items():
        expected[f"ctrl/{c}/state"] = size(
            msg.CONTROLLER_STATE, f"emulator/{c}", n, controller=c, tick=tick, mode="RUNNING",
            q=rng.uniform(-1, 1, n), qdot=rng.uniform(-1, 1, n), q_cmd=rng.uniform(-1, 1, n),
            tau=rng.uniform(-1, 1, n), setpoint_seq=tick - 1, setpoint_origin_ns=now - 5,
            setpoint_rx_ns=now - 3)
        expected[f"ctrl/{c}/setpoint"] = size(msg.SETPOINT, "servo_comm", n, controller=c,
                                              q=rng.uniform(-1, 1, n),
                                              qdot=rng.uniform(-1, 1, n))
    m = msg.SYSTEM_JOINTS
    expected["sys/state"] = size(msg.SYSTEM_STATE, "servo_comm", tick=tick,
                                 q=rng.uniform(-1, 1, m), qdot=rng.uniform(-1, 1, m),
                                 q_cmd=rng.uniform(-1, 1, m), modes="RUNNING,RUNNING,RUNNING",
                                 mode="RUNNING")
    expected["sys/setpoint"] = size(msg.JOINT_SETPOINT, "kinematics", tick=tick,
                                    q=rng.uniform(-1, 1, m), qdot=rng.uniform(-1, 1, m))
    print(f"\nMEASURED payload bytes: {sizes}")
    assert sizes == expected
    assert min(sizes.values()) > relay.HEADER.size


@pytest.mark.parametrize(("argv", "words"), [
    (["relay", "hardware", "--out", "x.npz", "--rate", "0"], "must be > 0"),
    (["relay", "kinematics", "--rate", "-500"], "must be > 0"),
    (["relay", "kinematics", "--rate", "300"], "must divide"),
    (["relay", "servo_comm", "--tick-s", "0"], "must be > 0"),
    (["relay", "hardware"], "needs --out"),
    (["relay", "kinematics", "--out", "x.npz"], "hardware relay only"),
    (["relay", "hardware", "--out", "/nonexistent-dir/x.npz"], "no directory"),
])
def test_bad_relay_arguments_are_one_line_errors(
        argv: list[str], words: str, capsys: pytest.CaptureFixture[str]) -> None:
    assert cli.main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("handarm: error:") and words in err[0], err


def test_bad_run_arguments(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="must divide"):
        relay.run("tcp/127.0.0.1:1", tmp_path, 300.0, 1.0, TICK_S)
    with pytest.raises(ValueError, match="duration"):
        relay.run("tcp/127.0.0.1:1", tmp_path, 1000.0, 0.0, TICK_S)
    assert list(tmp_path.iterdir()) == []  # nothing started, nothing written


def test_run_ticks_counts_a_late_tick_once_and_does_not_catch_up() -> None:
    """Periods of 20 ms, so that only the step made late counts (a loaded machine)."""
    stop, period = StopFlag(), 20_000_000
    starts: list[int] = []
    live: list[int] = []

    def step() -> None:
        starts.append(time.monotonic_ns())
        if len(starts) == 5:
            time.sleep(0.1)  # five periods late
        if len(starts) == 15:
            stop.set()

    assert run_ticks(period, step, stop, lambda: live.append(1)) == 1
    assert live == [1]
    gaps = np.diff(starts)
    assert gaps[4] >= 5 * period  # the late tick ...
    # ... then the schedule restarts: no burst. Caught up, the missed steps would run back to
    # back, microseconds apart; a wake-up the machine delays only shortens the next gap
    # (absolute deadlines), by a few ms at most.
    assert (gaps[5:] >= 0.25 * period).all()
