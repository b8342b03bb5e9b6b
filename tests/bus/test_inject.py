"""`handarm inject` against a launched system, and the refusals: a process without fault
injection enabled, a bad fault, a bad stream.

The CLI runs in this process (`handarm.cli.main`): a Python interpreter starting beside the
loop on CI's two shared cores stalls the boards (test_ctl.py).
"""

from __future__ import annotations

import json
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
from test_launch import CI, TIMEOUT_S, wait_for_hold_task  # tests/bus is on the path

from handarm.cli import main
from handarm.deploy.faults.injector import InjectError, Injector
from handarm.protocol import session
from handarm.protocol.fault_spec import FaultSpec

LAUNCH = [sys.executable, "-m", "handarm.cli", "launch", "--scenario", "hold", "--faults",
          "--no-plots", "--json"]


@pytest.fixture(scope="module")
def run(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Path]:
    out = tmp_path_factory.mktemp("inject") / "run"
    proc = subprocess.Popen([*LAUNCH, "--out", str(out), *CI], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    try:
        wait_for_hold_task(proc, out)
        time.sleep(1.0)
        yield out
    finally:
        proc.terminate()
        proc.communicate(timeout=TIMEOUT_S)


def _ctl(out: Path, capsys: pytest.CaptureFixture[str], *args: str) -> dict:
    capsys.readouterr()
    main(["ctl", "--run", str(out), "--json", *args])
    return json.loads(capsys.readouterr().out)


def _wait_mode(out: Path, capsys: pytest.CaptureFixture[str], *modes: str) -> dict:
    end = time.monotonic() + 10.0
    while (status := _ctl(out, capsys, "status"))["mode"] not in modes:
        assert time.monotonic() < end, status
    return status


def test_a_sensor_spike_holds_the_system_and_a_reset_recovers(
        run: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["inject", "--run", str(run), "sensor", "spike", "--sensor", "tip1",
                 "--magnitude", "40", "--count", "1"]) == 0
    assert "spike sensor tip1" in capsys.readouterr().out
    status = _wait_mode(run, capsys, "SAFE_HOLD")
    assert status["fault"].startswith("force_acq: force reflex: tip1")
    assert _ctl(run, capsys, "reset")["ok"]
    _wait_mode(run, capsys, "READY", "RUNNING")  # the hold task goes on


def test_kill_and_restart_through_the_launch(run: Path,
                                             capsys: pytest.CaptureFixture[str]) -> None:
    pid = json.loads((run / "processes.json").read_text())["force_acq"]
    assert main(["inject", "--run", str(run), "kill", "force_acq"]) == 0
    assert "board force_acq lost" in _wait_mode(run, capsys, "SAFE_HOLD")["fault"]
    assert main(["inject", "--run", str(run), "restart", "force_acq"]) == 0
    new = json.loads((run / "processes.json").read_text())["force_acq"]
    assert new != pid and "restarted" in capsys.readouterr().out
    end = time.monotonic() + 60.0
    while "force_acq" not in _ctl(run, capsys, "status")["alive"]:
        assert time.monotonic() < end
    assert _ctl(run, capsys, "status")["mode"] == "SAFE_HOLD"  # awaits its reset
    assert _ctl(run, capsys, "reset")["ok"]
    _wait_mode(run, capsys, "READY", "RUNNING")  # the hold task goes on


def test_a_task_waits_for_fresh_forces_instead_of_faulting(
        run: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """The forces cut off (force_acq's sys/forces dropped for 4 s, its heartbeat on): a
    stale-forces hold; a reset meanwhile leaves the system READY, the task waiting, not held
    again; once the forces flow it runs."""
    assert main(["inject", "--run", str(run), "message", "sys/forces", "drop",
                 "--duration", "4"]) == 0
    assert "forces stale" in _wait_mode(run, capsys, "SAFE_HOLD")["fault"]
    end = time.monotonic() + 3.0
    while not _ctl(run, capsys, "reset")["ok"]:  # once at standstill
        assert time.monotonic() < end
    _wait_mode(run, capsys, "READY")
    modes = set()
    while time.monotonic() < end:  # the forces still cut off
        modes.add(_ctl(run, capsys, "status")["mode"])
    assert modes == {"READY"}, modes
    _wait_mode(run, capsys, "RUNNING")
    log = (run / "logs" / "kinematics.log").read_text(encoding="utf-8")
    assert "the task waits for fresh forces" in log


def test_bad_faults_are_refused_with_a_clear_error(run: Path,
                                                   capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["inject", "--run", str(run), "message", "no/such/key", "drop"]) == 2
    assert "not a key of the key table" in capsys.readouterr().err
    assert main(["inject", "--run", str(run), "message", "sys/setpoint", "delay"]) == 2
    assert "a delay needs delay_ms" in capsys.readouterr().err
    with pytest.raises(SystemExit):  # not a choice: argparse's usage error
        main(["inject", "--run", str(run), "kill", "router"])
    assert main(["inject", "--run", str(run), "clear"]) == 0
    assert "cleared every fault" in capsys.readouterr().out


def test_a_process_without_fault_injection_refuses(router: str, emulator: Any) -> None:
    bus = emulator("emulator.held_object=false")  # fault injection not enabled
    with session.open_session(session.make_config("client", [router])) as zs:
        injector = Injector(zs, bus.deployment)
        try:
            with pytest.raises(InjectError, match="fault injection is not enabled"):
                injector.inject(FaultSpec(kind="sensor", action="nan"), timeout=10.0)
        finally:
            injector.close()
