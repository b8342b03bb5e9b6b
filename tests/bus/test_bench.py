"""`handarm bench latency` end to end: the system, then the baseline relay on the same router.
The figures are measured, never asserted (CI shares its cores): only their consistency is.
`handarm bench observer`: the same, plus the behaviour it shows (no stall behind a stopped
recorder), bounded far above what it measures."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
from test_launch import CI  # tests/bus is on the path


def test_bench_latency_json(tmp_path: Path) -> None:
    out = tmp_path / "bench"
    proc = subprocess.run([sys.executable, "-m", "handarm.cli", "bench", "latency",
                           "--duration", "3", "--rate", "500", "--json", "--out", str(out),
                           *CI], capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-3000:]
    r = json.loads(proc.stdout)
    assert r == json.loads((out / "bench.json").read_text())
    assert r["rate_hz"] == 500 and 0.0 <= r["late_fraction"] <= 1.0
    e2e, base = r["end_to_end"], r["baseline"]
    assert 0 < e2e["p50"] <= e2e["p90"] <= e2e["p99"] <= e2e["max"]
    assert 0 < base["p50"] <= base["p99"]
    assert r["ratio"] == pytest.approx(e2e["p50"] / base["p50"])
    # about one cycle per kinematics period of each run (3 s at 500 Hz), system and baseline.
    # The baseline's window is exactly 3 s (1501: cycles that start with jitter on a 2 ms grid
    # can hold both ends); the system's recording holds its cycles from the first to the stop,
    # a little longer than the hold (1522 seen): never two per period
    assert 300 < e2e["count"] <= 1.2 * 1500 and 300 < base["count"] <= 1501
    assert set(r["hops"]) == set(base["hops"]) == {"state", "solve", "forward", "deliver"}
    assert base["payload_bytes"]["sys/state"] > base["payload_bytes"]["ctrl/puma/setpoint"]
    assert set(r["processes"].values()) == {0}
    # each process's CPU while the system ran, in % of one core (threads add up: at most all)
    cpu = r["cpu_percent"]
    assert set(cpu) == set(r["processes"]), cpu
    assert all(0.0 < v <= 100.0 * (os.cpu_count() or 1) + 1.0 for v in cpu.values()), cpu


def test_bench_observer_a_stopped_recorder_never_holds_the_bus(tmp_path: Path) -> None:
    """Every stamp (a BLOCK stream) reaches the loop's stand-in while the recorder is stopped,
    none late by a stall (a few ms measured; without the observers' rule 5.0 s, and the
    router closed the recorder's link), and the recorder lost what the router dropped."""
    out = tmp_path / "bench"
    proc = subprocess.run([sys.executable, "-m", "handarm.cli", "bench", "observer",
                           "--duration", "4", "--json", "--out", str(out)],
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-3000:] + proc.stdout[-3000:]
    r = json.loads(proc.stdout)
    assert r == json.loads((out / "bench.json").read_text()) and r["ok"]
    base, stopped = r["runs"]
    assert [base["recorder_stopped_s"], stopped["recorder_stopped_s"]] == [0, 4]
    for run in r["runs"]:
        assert run["stamps_lost"] == 0 and run["recorder_exit"] == 0
        assert 5.5 * 200 < run["stamps"] <= 6 * 200 + 1  # 4 s + 2 x 1 s at 200 Hz
        lat = run["latency_ms"]
        assert 0 < lat["p50"] <= lat["p99"] <= lat["max"] < 500, lat
    assert stopped["p99_ratio"] == pytest.approx(stopped["latency_ms"]["p99"]
                                                 / base["latency_ms"]["p99"])
    got = stopped["recorder_received"]  # 16 MB/s for 4 s: far more than its buffers hold
    assert 0 < got["bulk"] < 0.9 * got["bulk_sent"] and 0 < got["stamps"] < stopped["stamps"]


def test_bench_cpu_json(tmp_path: Path) -> None:
    """Every process measured, system and floor, from /proc and the recording; the totals,
    the ratio and the per-process message rates follow from the parts; the floor's replicas
    carried the system's keys (the sensor samples four per state at 250 Hz: a ratio of counts
    of one tick loop, whatever the machine's speed)."""
    out = tmp_path / "bench"
    proc = subprocess.run([sys.executable, "-m", "handarm.cli", "bench", "cpu", "--duration",
                           "3", "--json", "--out", str(out), *CI],
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-3000:]
    r = json.loads(proc.stdout)
    assert r == json.loads((out / "bench.json").read_text()) and r["ok"], r.get("error")
    names = {"emulator", "servo_comm", "force_acq", "kinematics", "recorder", "router"}
    assert set(r["processes"]) == set(r["floor"]["processes"]) == names
    most = 100.0 * (os.cpu_count() or 1) + 1.0
    for p in (*r["processes"].values(), *r["floor"]["processes"].values()):
        assert 0.0 < p["cpu_percent"] <= most and p["switches_per_s"] > 0, p
        assert p["switches_per_s"] == pytest.approx(
            p["voluntary_per_s"] + p["involuntary_per_s"], abs=0.2)
        assert p["cpu_us_per_message"] == pytest.approx(
            p["cpu_percent"] * 1e4 / p["msgs_per_s"], rel=0.01)
    assert r["total_cpu_percent"] == pytest.approx(
        sum(p["cpu_percent"] for p in r["processes"].values()), abs=0.2)
    assert r["ratio"] == pytest.approx(r["total_cpu_percent"] / r["floor_cpu_percent"],
                                       abs=0.01)
    k = r["keys"]
    # the 1 kHz sensor samples in a block per set-point period, as the states
    assert k["sensors/raw"]["msgs_per_s"] == pytest.approx(
        k["ctrl/puma/state"]["msgs_per_s"], rel=0.1)
    assert k["truth"]["bytes_per_s"] > k["ctrl/puma/state"]["bytes_per_s"] > 0
    traffic = json.loads((out / "floor" / "traffic.json").read_text())
    assert set(traffic) == set(k)
    assert r["processes"]["router"]["msgs_per_s"] > sum(v["msgs_per_s"] for v in k.values())
    for role in ("emulator", "servo_comm", "force_acq", "kinematics", "recorder"):
        log = (out / "floor" / f"replica-{role}.log").read_text()
        assert "stopping:" in log and "Traceback" not in log, log


def test_bench_imports_json() -> None:
    """Every process's command measured; the layering it shows: no loop process loads
    matplotlib, the router and `handarm ctl` load no numba, the launch (it plots) does."""
    proc = subprocess.run([sys.executable, "-m", "handarm.cli", "bench", "imports", "--runs",
                           "1", "--json"], capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-3000:]
    r = json.loads(proc.stdout)["commands"]
    assert set(r) == {"board kinematics", "board servo_comm", "board force_acq", "emulator",
                      "record", "router", "relay", "ctl", "launch"}
    for name, c in r.items():
        assert 0 < c["imports_s"] < c["wall_s"], (name, c)
        assert ("matplotlib" in c["loads"]) == (name == "launch"), (name, c)
    assert r["router"]["loads"] == r["ctl"]["loads"] == r["record"]["loads"] == []
    assert "numba" in r["emulator"]["loads"] and "numba" in r["board kinematics"]["loads"]
