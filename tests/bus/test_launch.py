"""The whole system launched (real router, real processes), as a user runs it.

CI shares its two cores: see CI below; the line is shortened to keep the suite quick.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from handarm.deploy.record import reader
from handarm.kinematics import models
from handarm.protocol import messages

LAUNCH = [sys.executable, "-m", "handarm.cli", "launch"]
# CI shares its two cores: the watchdog here is the emulator's upper bound, 200 ms, and the
# other timeouts as wide (the default configuration and the benchmarks run 20 ms; the fault
# suite, tests/fault, checks the thresholds themselves). Fresh-clone CI-like runs stalled a
# board past 100 ms under load.
CI = [a for s in ("emulator.watchdog_s=0.2", "emulator.setpoint_max_age_s=0.2",
                  "supervisor.kinematics.forces_max_age=50", "bus.heartbeat_hz=5.0")
      for a in ("--set", s)]
TIMEOUT_S = 300


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    return True


def wait_for_hold_task(proc: subprocess.Popen[str], out: Path) -> None:
    """Until the launch in `out` runs its hold task (its kinematics board logged it)."""
    end = time.monotonic() + TIMEOUT_S
    log = out / "logs" / "kinematics.log"
    while not (log.exists() and "task hold" in log.read_text()):
        assert proc.poll() is None, proc.communicate()[1][-3000:]
        assert time.monotonic() < end, "the system did not start"
        time.sleep(0.2)


def assert_every_setpoint_applied(controllers: dict[str, dict]) -> None:
    """Every set-point was applied but those in flight when the stop's estop came (refused
    in SAFE_HOLD: `mode`); none stale, invalid or beyond the limits."""
    for c, v in controllers.items():
        r = v["rejected"]
        assert r["stale"] == r["invalid"] == r["limits"] == 0 and r["mode"] <= 5, (c, r)


def test_puma_finger_line_on_the_bus(tmp_path: Path) -> None:
    out = tmp_path / "run"
    proc = subprocess.run([*LAUNCH, "--scenario", "puma-finger-line", "--out", str(out),
                           "--json", *CI, "--set", "scenarios.puma_finger_line.duration_s=3.0",
                           "--set", "scenarios.puma_finger_line.hold_s=0.5"],
                          capture_output=True, text=True, timeout=TIMEOUT_S)
    assert proc.returncode == 0, proc.stderr[-3000:]
    s = json.loads(proc.stdout)
    assert s["processes"] == dict.fromkeys(
        ("kinematics", "force_acq", "servo_comm", "emulator", "recorder", "router"), 0)
    # the algorithm's own error |x_d - f(q_s)| and the report's behaviour (Figs. 11-13)
    assert s["tracking"]["max_error_m"] < 2e-3
    m = s["metrics"]
    assert m["latch_time_s"] is not None and m["arm_start_time_s"] >= m["latch_time_s"] - 0.01
    assert max(abs(v) for v in m["finger_final_offset_rad"]) < 1e-3  # finger restored
    # the encoders follow: the fingertip within 2 mm of the set-point's path all along, within
    # 0.5 mm after the hold, every Puma joint within 4 encoder counts, every finger joint 2
    assert 0 < s["tracking"]["measured_max_error_m"] < 2e-3
    assert s["tracking"]["measured_final_error_m"] < 0.5e-3
    hold = s["hold"]
    assert hold["joints"] == list(models.get("hand-arm").joint_names)
    assert np.all(np.abs(hold["error_counts"][:6]) <= 4), hold
    assert np.all(np.abs(hold["error_counts"][6:]) <= 2), hold
    assert "servo.png" in s["files"]
    # every controller took every set-point (the first one at its held position)
    assert set(s["controllers"]) == {"hand_a", "hand_b", "puma"}
    assert_every_setpoint_applied(s["controllers"])
    assert s["latency_us"]["count"] > 500 and s["loop_rate_hz"] > 0  # 250 Hz, a short line
    # the recording: every message, no gap, readable with the mcap package's reader
    r = s["recording"]
    assert r["sequence_gaps"] == 0 and r["messages"] > 10_000
    topics: dict[str, int] = {}
    truth_ticks: list[int] = []
    for topic, _, message in reader.messages(Path(r["path"])):
        topics[topic] = topics.get(topic, 0) + 1
        if topic.endswith("/truth"):
            truth_ticks += [row["tick"] for row in messages.truth_rows(message)]
    assert sum(topics.values()) == r["messages"]
    # the truth in blocks of ticks (one per state period): every tick recorded, once, in order
    assert truth_ticks == list(range(truth_ticks[0], truth_ticks[0] + len(truth_ticks)))
    assert topics["handarm/default/truth"] * 3 < len(truth_ticks)
    # a diagnostics message per step; before the first, the held position while READY
    held = topics["handarm/default/sys/setpoint"] - topics["handarm/default/sys/diag"]
    assert 0 < held < 200
    assert {t.split("/", 2)[2] for t in topics} >= {
        "ctrl/puma/state", "ctrl/hand_b/setpoint", "sensors/raw", "sys/state", "sys/forces",
        "sys/setpoint", "sys/diag", "sys/status", "truth", "ops/command"}
    # `handarm report` rebuilds the same summary from the recording alone
    again = subprocess.run([sys.executable, "-m", "handarm.cli", "report", str(out), "--json"],
                           capture_output=True, text=True, timeout=TIMEOUT_S)
    assert again.returncode == 0, again.stderr
    rebuilt = json.loads(again.stdout)
    assert rebuilt["tracking"] == s["tracking"]
    assert (out / "task.png").stat().st_size > 10_000


def test_puma_finger_force_on_the_bus(tmp_path: Path) -> None:
    """The fingertip pushes 5 N on a surface 3 mm in front of it (Figs. 9-10 on the bus)."""
    out = tmp_path / "run"
    proc = subprocess.run([*LAUNCH, "--scenario", "puma-finger-force", "--out", str(out),
                           "--json", "--no-plots", *CI, "--duration", "3.5"],
                          capture_output=True, text=True, timeout=TIMEOUT_S)
    assert proc.returncode == 0, proc.stderr[-3000:]
    s = json.loads(proc.stdout)
    assert_every_setpoint_applied(s["controllers"])
    assert s["metrics"]["final_force_error_N"] < 0.5  # the force loop settled on F_d
    # On CI's saturated cores the router may drop a DROP-stream message on its way to the
    # recorder (the controllers get them all; the stop notes): at most 0.1 % here, the
    # line's test above holds the acceptance's zero.
    r = s["recording"]
    assert r["sequence_gaps"] <= 1e-3 * r["messages"]
    # the truth: the real fingertip touches the surface and presses with F_d at the end
    pressed: dict[int, float] = {}
    last_step = 0
    for topic, _, m in reader.messages(Path(s["recording"]["path"])):
        if topic.endswith("/truth"):  # the plane pushes back along its normal, -x
            pressed.update((row["tick"], -row["tips"][0]) for row in messages.truth_rows(m))
        elif topic.endswith("/sys/diag"):
            last_step = max(last_step, m["tick"])
    tail = np.array([f for t, f in pressed.items() if last_step - 500 < t <= last_step])
    assert len(tail) > 400 and np.abs(tail - 5.0).max() < 0.5
    assert pressed[min(pressed)] == 0.0  # no contact at the start


def test_a_killed_process_ends_the_run_in_safe_hold(tmp_path: Path) -> None:
    out = tmp_path / "run"
    proc = subprocess.Popen([*LAUNCH, "--scenario", "hold", "--duration", "60", "--out",
                             str(out), "--json", "--no-plots", *CI],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        wait_for_hold_task(proc, out)
        time.sleep(1.0)
        pids = json.loads((out / "processes.json").read_text())
        os.kill(pids["kinematics"], signal.SIGKILL)
        stdout, _ = proc.communicate(timeout=TIMEOUT_S)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    assert proc.returncode == 1
    s = json.loads(stdout)
    assert s["dead"] == "kinematics" and "kinematics died" in s["error"]
    assert s["processes"]["kinematics"] == -signal.SIGKILL
    assert all(code == 0 for name, code in s["processes"].items() if name != "kinematics")
    modes = {c: v["mode"] for c, v in s["controllers"].items()}
    assert modes == dict.fromkeys(("hand_a", "hand_b", "puma"), "SAFE_HOLD")
    assert not any(_alive(pid) for pid in pids.values())
    assert np.isfinite(s["recording"]["messages"])
