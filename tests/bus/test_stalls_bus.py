"""`handarm stalls` as real processes: one probe per CPU, its wakes and percentiles; a guest
stall (a FIFO 99 spinner on the probe's CPU: the probe is woken on time and waits for the
CPU) and the host stall's signature (the probe not run although it did not wait for the CPU:
here it is stopped, as a vCPU the host does not run stops it). Those need SCHED_FIFO."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from test_realtime import needs_rt  # tests/bus is on the path

from handarm.cli import main
from handarm.deploy.faults import stalls
from handarm.deploy.system.processes import Process

MS = 1_000_000
SPINNER = """
import os, sys, time
os.sched_setaffinity(0, {int(sys.argv[1])})
os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(99))
end = time.monotonic() + float(sys.argv[2])
while time.monotonic() < end:
    pass
"""


def test_one_probe_per_cpu_wakes_on_its_period(tmp_path: Path,
                                               capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["stalls", "--duration", "2", "--period-ms", "2", "--json",
                 "--out", str(tmp_path)]) == 0
    out = json.loads(capsys.readouterr().out)
    cpus = sorted(os.sched_getaffinity(0))
    assert [c["cpu"] for c in out["cpus"]] == cpus
    for c in out["cpus"]:
        assert 500 <= c["wakes"] <= 1000, c  # 2 s at 2 ms; stalls start the grid again
        late = c["late_us"]
        assert 0 < late["p50"] <= late["p99"] <= late["p99.9"] <= late["max"] + 10.0, c
        assert 1.9e9 <= c["t1_ns"] - c["t0_ns"] <= 2.5e9, c
        assert 0.0 <= c["steal_ms"] <= 2000.0, c  # the host's share of those 2 s
        assert c["host"]["count"] + c["guest"]["count"] == sum(
            1 for line in (tmp_path / f"stalls-cpu{c['cpu']}.jsonl").read_text().splitlines()
            if "stall" in json.loads(line))
    assert [s.cpu for s in stalls.read_all(tmp_path)] == cpus


@pytest.mark.parametrize("args", [["--period-ms", "4"], ["--period-ms", "0"],
                                  ["--duration", "-1"], ["--cpu", "4096", "--out", "."],
                                  ["--priority", "99"]])
def test_bad_arguments_are_refused(args: list[str], capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["stalls", *args]) == 2
    assert "handarm: error:" in capsys.readouterr().err


def _probe(tmp_path: Path, cpu: int, seconds: float) -> Process:
    p = Process(["stalls", "--cpu", str(cpu), "--duration", repr(seconds), "--out",
                 str(tmp_path)], tmp_path / "probe.log")
    end = time.monotonic() + 10.0
    while "SCHED_FIFO" not in p.log_tail() and time.monotonic() < end:
        time.sleep(0.05)  # up: at FIFO 98
    assert "SCHED_FIFO priority 98" in p.log_tail(), p.log_tail()
    time.sleep(0.3)
    return p


@needs_rt
def test_a_higher_priority_task_on_the_cpu_is_a_guest_stall(tmp_path: Path) -> None:
    cpu = max(os.sched_getaffinity(0))
    p = _probe(tmp_path, cpu, 1.5)
    subprocess.run([sys.executable, "-c", SPINNER, str(cpu), "0.04"], check=True, timeout=10)
    assert p.stop(10.0) == 0
    [s] = [s for s in stalls.read(tmp_path / f"stalls-cpu{cpu}.jsonl").stalls
           if s.late_ns >= 30 * MS]  # (the host may add short ones of its own)
    assert s.kind == "guest" and s.late_ns <= 200 * MS, s
    assert s.run_delay_ns >= 0.5 * s.late_ns, s


@needs_rt
def test_a_probe_not_run_without_waiting_for_the_cpu_is_a_host_stall(tmp_path: Path) -> None:
    cpu = max(os.sched_getaffinity(0))
    p = _probe(tmp_path, cpu, 1.5)
    p.signal(signal.SIGSTOP)
    time.sleep(0.04)
    p.signal(signal.SIGCONT)
    assert p.stop(10.0) == 0
    [s] = [s for s in stalls.read(tmp_path / f"stalls-cpu{cpu}.jsonl").stalls
           if s.late_ns >= 30 * MS]
    assert s.kind == "host" and s.late_ns <= 200 * MS and s.run_delay_ns < MS, s
