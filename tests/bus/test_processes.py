"""The router and emulator processes: clean stops on SIGINT/SIGTERM, clear config errors."""

from __future__ import annotations

import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from handarm.deploy.ops.operator import Operator
from handarm.deploy.system.processes import Process
from handarm.protocol import keys, session
from handarm.runtime.net import free_port, wait_listening

HANDARM = [sys.executable, "-m", "handarm.cli"]


def stop(proc: subprocess.Popen, sig: int) -> tuple[int, float]:
    t0 = time.monotonic()
    proc.send_signal(sig)
    try:
        code = proc.wait(15)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    return code, time.monotonic() - t0


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_router_and_emulator_stop_cleanly_on_signals(sig: int) -> None:
    port = free_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    router = subprocess.Popen([*HANDARM, "router", "--listen", endpoint],
                              stderr=subprocess.PIPE, text=True)
    emulator = None
    try:
        wait_listening(port, 30.0)
        emulator = subprocess.Popen([*HANDARM, "emulator", "--connect", endpoint],
                                    stderr=subprocess.PIPE, text=True)
        # Up when its liveliness token is visible on the bus.
        with session.open_session(session.make_config("client", [endpoint])) as zs:
            alive = keys.key("default", keys.CTRL_ALIVE, "puma")
            assert session.wait_token(zs, alive, 60.0), \
                "the emulator's liveliness token never appeared"
        code, took = stop(emulator, sig)
        log = emulator.stderr.read()
        assert code == 0, log
        assert took < 5.0
        assert "stopping after" in log and "Traceback" not in log
        code, took = stop(router, sig)
        assert code == 0 and took < 5.0
    finally:
        for p in (emulator, router):
            if p is not None and p.poll() is None:
                p.kill()
                p.wait()


def test_a_bad_emulator_config_names_the_field() -> None:
    proc = subprocess.run([*HANDARM, "emulator", "--set", "emulator.watchdog_s=0.5"],
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2
    assert "watchdog_s" in proc.stderr and "never be off" in proc.stderr


def test_an_unreachable_router_is_a_clear_error() -> None:
    proc = subprocess.run([*HANDARM, "emulator", "--connect", f"tcp/127.0.0.1:{free_port()}"],
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2
    assert "cannot open the zenoh session" in proc.stderr


def test_servo_comm_refuses_controllers_on_another_set_point_period(tmp_path: Path) -> None:
    """servo_comm takes the set-point period from the configuration; a controller whose
    status reports another one is a safe hold that names both (the two processes were given
    different emulator.setpoint_period_s), never a silent switch to the controller's."""
    port = free_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    alone = ["--set", "supervisor.servo_comm.required=[]"]  # no force_acq, no kinematics
    procs = [Process(["router", "--listen", endpoint], tmp_path / "router.log")]
    try:
        wait_listening(port, 30.0)
        procs.append(Process(["emulator", "--connect", endpoint, "--set",
                              "emulator.setpoint_period_s=0.004"], tmp_path / "emulator.log"))
        procs.append(Process(["board", "servo_comm", "--connect", endpoint, *alone],
                             tmp_path / "servo_comm.log"))
        with session.open_session(session.make_config("client", [endpoint],
                                                      observer=True)) as zs:
            op = Operator(zs, "default", "pytest")
            try:
                op.wait(lambda o: o.mode() == "SAFE_HOLD", 90.0, "a safe hold",
                        check=lambda: None if all(p.alive() for p in procs) else
                        pytest.fail("a process died"))
                fault = str(op.status["fault"]) if op.status else ""
            finally:
                op.close()
        assert "set-point period 4 ticks, configured 1" in fault, fault
    finally:
        for p in reversed(procs):
            p.stop()
