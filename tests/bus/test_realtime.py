"""Real-time scheduling (handarm/runtime/realtime.py), read back from the kernel of real processes:
every thread at SCHED_FIFO once promoted, threads created later too; a refusal is a WARNING
that names what is missing, or with `required` an error. Promotion needs root, CAP_SYS_NICE
or an rtprio limit: those tests say so and skip without it."""

from __future__ import annotations

import json
import os
import resource
import shutil
import subprocess
import sys
import time
from pathlib import Path

import pytest

from handarm import config
from handarm.cli import main
from handarm.deploy.record import recorder
from handarm.deploy.system.processes import Process
from handarm.runtime import realtime
from handarm.runtime.net import free_port, wait_listening

PRIORITY = 7
SETPRIV = shutil.which("setpriv")  # util-linux: runs a command without a capability
# a child that starts a thread, promotes itself, starts another, and prints each thread's
# (policy, priority) as the kernel has them
CHILD = """
import json, logging, os, sys, threading
from handarm.runtime import realtime
logging.basicConfig(level=logging.INFO, format="%(levelname)s %(message)s")
stop = threading.Event()
before = threading.Thread(target=stop.wait); before.start()
try:
    n = realtime.promote(int(sys.argv[1]), logging.getLogger("t"), sys.argv[2] == "required")
except realtime.RealtimeError as e:
    print("ERROR", e, file=sys.stderr); stop.set(); sys.exit(3)
after = threading.Thread(target=stop.wait); after.start()
tids = sorted(int(t) for t in os.listdir("/proc/self/task"))
print(json.dumps({"promoted": n, "threads": [
    [os.sched_getscheduler(t), os.sched_getparam(t).sched_priority] for t in tids]}))
stop.set()
"""


def can_promote() -> bool:
    """Whether this process may use SCHED_FIFO at PRIORITY (tried, then put back)."""
    if not hasattr(os, "sched_setscheduler"):
        return False
    policy, param = os.sched_getscheduler(0), os.sched_getparam(0)
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(PRIORITY))
    except PermissionError:
        return False
    os.sched_setscheduler(0, policy, param)
    return True


needs_rt = pytest.mark.skipif(not can_promote(), reason="needs root, CAP_SYS_NICE or an "
                              f"rtprio limit >= {PRIORITY} (ulimit -r)")


def child(priority: int, mode: str = "", without_sys_nice: bool = False
          ) -> subprocess.CompletedProcess[str]:
    prefix = [SETPRIV, "--bounding-set=-sys_nice"] if without_sys_nice and SETPRIV else []
    return subprocess.run([*prefix, sys.executable, "-c", CHILD, str(priority), mode],
                          capture_output=True, text=True, timeout=60)


@needs_rt
def test_every_thread_runs_fifo_once_promoted_and_so_do_later_ones() -> None:
    done = child(PRIORITY)
    assert done.returncode == 0, done.stderr
    result = json.loads(done.stdout)
    # main, the thread from before and the one from after: all FIFO at the priority (a
    # SCHED_RESET_ON_FORK promotion leaves the later one at SCHED_OTHER: this fails then)
    assert len(result["threads"]) == 3
    assert result["threads"] == [[os.SCHED_FIFO, PRIORITY]] * 3
    assert result["promoted"] == 2
    assert f"SCHED_FIFO priority {PRIORITY} on 2 threads" in done.stderr


def test_priority_zero_leaves_normal_scheduling() -> None:
    done = child(0)
    assert done.returncode == 0, done.stderr
    result = json.loads(done.stdout)
    assert result["promoted"] == 0
    assert result["threads"] == [[os.SCHED_OTHER, 0]] * 3


def refusable() -> bool:
    """Whether a child can be refused real-time here: this user may not use it, or it runs
    without CAP_SYS_NICE (setpriv) and the rtprio limit is below the priority."""
    if not can_promote():
        return True
    soft, _ = resource.getrlimit(resource.RLIMIT_RTPRIO)
    return SETPRIV is not None and soft != resource.RLIM_INFINITY and soft < PRIORITY


@pytest.mark.skipif(not refusable(), reason="a child cannot be refused real-time here "
                    "(no setpriv, or an rtprio limit that allows it)")
@pytest.mark.parametrize("mode", ["", "required"])
def test_a_refusal_is_a_warning_or_with_required_an_error(mode: str) -> None:
    done = child(PRIORITY, mode, without_sys_nice=can_promote())
    if mode == "required":
        assert done.returncode == 3
        assert "ERROR" in done.stderr and "refused" in done.stderr
        assert "ulimit -r" in done.stderr
        return
    assert done.returncode == 0, done.stderr
    result = json.loads(done.stdout)
    assert result["promoted"] == 0
    assert result["threads"] == [[os.SCHED_OTHER, 0]] * 3
    warning = [line for line in done.stderr.splitlines() if line.startswith("WARNING")]
    assert len(warning) == 1 and "refused" in warning[0] and "ulimit -r" in warning[0]
    assert "running at normal scheduling" in warning[0]


@needs_rt
def test_the_router_runs_fifo_at_the_priority_it_is_given(tmp_path: Path) -> None:
    port = free_port()
    router = Process(["router", "--listen", f"tcp/127.0.0.1:{port}", "--realtime",
                      str(PRIORITY)], tmp_path / "router.log", name="router")
    try:
        wait_listening(port, 30.0)
        deadline = time.monotonic() + 10.0
        while "SCHED_FIFO" not in router.log_path.read_text() and time.monotonic() < deadline:
            time.sleep(0.05)
        tids = [int(t) for t in os.listdir(f"/proc/{router.pid}/task")]
        policies = {(os.sched_getscheduler(t), os.sched_getparam(t).sched_priority)
                    for t in tids}
    finally:
        assert router.stop() == 0, router.log_tail()
    assert len(tids) >= 3  # Python's, zenoh's app and tx
    assert policies == {(os.SCHED_FIFO, PRIORITY)}


@pytest.mark.parametrize("priority", [-1, 99, 120])
def test_a_priority_out_of_range_is_refused_with_its_name(priority: int) -> None:
    with pytest.raises(ValueError, match="real-time priority must be 0"):
        realtime.check_priority(priority)
    with pytest.raises(config.ConfigError, match="realtime"):
        config.load(None, [f"realtime.priority={priority}"])
    assert main(["router", "--realtime", str(priority)]) == 2


@needs_rt
def test_the_recorder_receives_below_the_loops_and_writes_at_normal_scheduling(
        tmp_path: Path) -> None:
    """zenoh's threads of `handarm record` at SCHED_FIFO 1 beside loops at PRIORITY, its
    writing thread (the main one) at normal scheduling with the nice it started with (0
    here). Loops at priority 1 or at normal scheduling: the whole recorder at normal
    scheduling, its writer at nice 5 (it yields to the loops)."""
    port = free_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    router = Process(["router", "--listen", endpoint], tmp_path / "router.log", name="router")
    try:
        wait_listening(port, 30.0)
        for loops, capture in ((PRIORITY, 1), (1, 0), (0, 0)):
            rec = Process(["record", "--out", str(tmp_path / f"r{loops}.mcap"), "--connect",
                           endpoint, "--set", f"realtime.priority={loops}"],
                          tmp_path / f"recorder{loops}.log", name="recorder")
            try:
                deadline = time.monotonic() + 30.0
                while "recording" not in rec.log_path.read_text():  # scheduling set
                    assert rec.alive() and time.monotonic() < deadline, rec.log_tail()
                    time.sleep(0.05)
                tids = sorted(int(t) for t in os.listdir(f"/proc/{rec.pid}/task"))
                main_tid, others = tids[0], tids[1:]
                policies = {(os.sched_getscheduler(t), os.sched_getparam(t).sched_priority)
                            for t in others}
                writer = (os.sched_getscheduler(main_tid),
                          os.getpriority(os.PRIO_PROCESS, main_tid))
            finally:
                assert rec.stop() == 0, rec.log_tail()
            assert len(others) >= 2, others  # zenoh's app and tx
            if capture:
                assert policies == {(os.SCHED_FIFO, capture)}, (loops, policies)
            else:
                assert {p for p, _ in policies} == {os.SCHED_OTHER}, (loops, policies)
            nice = 0 if capture else recorder.WRITER_NICE
            assert writer == (os.SCHED_OTHER, nice), (loops, writer)
    finally:
        assert router.stop() == 0, router.log_tail()
