"""`handarm bench servo` (deploy/bench/servo.py): its figures are the emulator's behaviour, not
timings, so the issue's targets are asserted on them, for a Puma joint and a finger joint: a
hold within 4 (Puma) or 2 (finger) encoder counts of the set-point after a move each way, a
0.05 rad step's overshoot within 5 %; and the figures are sane and the same run after run."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest

from handarm.cli import main
from handarm.deploy.bench import servo

pytestmark = pytest.mark.unit

NAMES = ("puma2", "f1_flex1")  # the Puma joint slowest to settle; a finger joint


@pytest.fixture(scope="module")
def measured() -> dict[str, dict]:
    return {name: servo.measure_joint(servo.joint_indices(name)[0]) for name in NAMES}


def test_the_issue_targets_are_met(measured: dict[str, dict]) -> None:
    assert servo.TARGETS == {"hold_error_counts_max": {"puma": 4.0, "finger": 2.0},
                             "overshoot_pct_max": 5.0}
    assert servo.failures(measured) == []
    for name, r in measured.items():
        assert r["step"]["overshoot_pct"] <= 5.0 and r["step"]["overshoot_met"]
        tolerance = 4.0 if name.startswith("puma") else 2.0
        for way, sign in (("up", 1), ("down", -1)):
            h = r["hold"][way]
            assert h["hold_error_counts"] <= tolerance and h["met"], (name, way, h)
            assert h["target_counts"] == tolerance
            assert h["move_rad"] == sign * (0.1 if name.startswith("puma") else 0.2)


def test_the_figures_are_sane(measured: dict[str, dict]) -> None:
    for name, r in measured.items():
        j = servo.joint_indices(name)[0]
        res = servo.PARAMS.resolution[j]
        s = r["step"]
        assert 0.0 < s["rise_ms"] <= s["settling_ms"] <= 1e3 * servo.STEP_S, (name, s)
        assert s["overshoot_pct"] >= 0.0 and s["final_error_counts"] <= servo.SETTLE_COUNTS
        assert 0.0 < s["peak_torque_Nm"] <= s["tau_max_Nm"] == servo.PARAMS.tau_max[j]
        assert s["peak_torque_pct"] == pytest.approx(100 * s["peak_torque_Nm"] / s["tau_max_Nm"])
        for h in r["hold"].values():
            assert h["hold_error_rad"] == pytest.approx(h["hold_error_counts"] * res)
        slow, fast = r["ramp"]["10%"], r["ramp"]["50%"]
        assert 0.0 < slow["steady_error_counts"] <= fast["steady_error_counts"], (name, r)
        for fraction, v in ((0.1, slow), (0.5, fast)):
            assert 0.0 < v["steady_error_counts"] <= v["max_error_counts"]
            assert v["steady_error_rad"] == pytest.approx(v["steady_error_counts"] * res)
            assert v["max_error_rad"] == pytest.approx(v["max_error_counts"] * res)
            assert abs(v["speed_rad_s"]) == pytest.approx(fraction * servo.PARAMS.qd_max[j])
            assert v["blend_ms"] <= v["duration_ms"] / 4  # the middle half cruises
            end = servo.MODEL.q0[j] + v["travel_rad"]
            assert servo.MODEL.qlim[0, j] < end < servo.MODEL.qlim[1, j]
    # the Puma (8 Hz) rises slower than a finger (20 Hz) and its step saturates the amplifier
    puma, finger = (measured[n]["step"] for n in NAMES)
    assert puma["rise_ms"] > finger["rise_ms"] and puma["peak_torque_pct"] == 100.0


def test_the_step_is_the_same_run_after_run() -> None:
    assert servo.step_response(6) == servo.step_response(6)


def test_the_ramp_blends_in_and_out_smoothly() -> None:
    speed, blend, duration = 0.5, 0.05, 0.4
    path = servo.ramp(speed, blend, duration)
    assert path(0.0) == (0.0, 0.0) and path(-0.1) == (0.0, 0.0)
    assert path(duration) == pytest.approx((speed * (duration - blend), 0.0))
    assert path(duration + 1.0) == pytest.approx((speed * (duration - blend), 0.0))
    assert path(duration / 2)[1] == speed
    # the velocity is the position's derivative, continuous through the blends
    t = np.linspace(0.0, duration, 4001)
    x, v = np.array([path(float(s)) for s in t]).T
    assert np.allclose(np.gradient(x, t), v, atol=1e-3 * speed)
    assert np.max(np.abs(np.diff(v))) < 1.6 * speed * (t[1] - t[0]) / blend


def test_joint_names() -> None:
    assert servo.joint_indices("all") == list(range(15))
    assert servo.joint_indices("f1_abd, puma1") == [0, 6]
    for bad in ("puma7", "puma1,f4_abd", ","):
        with pytest.raises(ValueError, match="the hand-arm's are puma1"):
            servo.joint_indices(bad)


def test_cli_json_has_the_documented_keys() -> None:
    proc = subprocess.run([sys.executable, "-m", "handarm.cli", "bench", "servo", "--joints",
                           "puma1", "--json"], capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-3000:]
    r = json.loads(proc.stdout)
    assert set(r) == {"joints", "targets"} and set(r["joints"]) == {"puma1"}
    assert r["targets"]["met"] and r["targets"]["failed"] == []
    joint = r["joints"]["puma1"]
    assert set(joint["step"]) == {"rise_ms", "overshoot_pct", "settling_ms",
                                  "final_error_counts", "peak_torque_Nm", "tau_max_Nm",
                                  "peak_torque_pct", "overshoot_met"}
    assert set(joint["hold"]) == {"up", "down"}
    for h in joint["hold"].values():
        assert set(h) == {"move_rad", "hold_error_counts", "hold_error_rad", "target_counts",
                          "met"}
    assert set(joint["ramp"]) == {"10%", "50%"}
    for v in joint["ramp"].values():
        assert set(v) == {"speed_rad_s", "travel_rad", "duration_ms", "blend_ms",
                          "steady_error_counts", "steady_error_rad", "max_error_counts",
                          "max_error_rad"}


def test_cli_unknown_joint_is_a_one_line_error(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["bench", "servo", "--joints", "puma7"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("handarm: error: --joints: unknown joint puma7") and \
        err.count("\n") == 1, err
