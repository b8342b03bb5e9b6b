"""zenoh's threads in a handarm process: two (protocol/session.py LEAN_RUNTIME) unless the
user sets ZENOH_RUNTIME. Read from the running router's thread names (/proc), while a
client's messages go through it: tokio names its threads after their runtime (rx-0, tx-0,
...), and creates them as links need them."""

from __future__ import annotations

import time
from collections import Counter
from pathlib import Path

import pytest

from handarm.deploy.system.processes import Process
from handarm.protocol import keys, session
from handarm.runtime.net import free_port, wait_listening

ZENOH_RUNTIMES = ("app", "rx", "tx", "acc", "net")
N = 200


def zenoh_threads(pid: int) -> Counter[str]:
    """How many threads of each zenoh runtime the process has (by thread name)."""
    names = (p.read_text().strip() for p in Path(f"/proc/{pid}/task").glob("*/comm"))
    return Counter(n.split("-")[0] for n in names if n.split("-")[0] in ZENOH_RUNTIMES)


def router_threads(tmp_path: Path) -> tuple[Counter[str], int]:
    """The zenoh threads of a `handarm router` after N messages went through it to a
    subscriber; and how many the subscriber received."""
    port = free_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    router = Process(["router", "--listen", endpoint], tmp_path / "router.log", name="router")
    try:
        wait_listening(port, 30.0)
        stream = keys.SYS_SETPOINT
        key = keys.key("rt", stream)
        with session.open_session(session.make_config("client", connect=[endpoint])) as zs:
            sub = session.declare_subscriber(zs, stream, key)
            pub = session.declare_publisher(zs, stream, key)
            time.sleep(0.5)  # the declarations reach the router
            received = 0
            for i in range(N):
                pub.put(b"%d" % i)
                time.sleep(0.001)
                while sub.try_recv() is not None:
                    received += 1
            time.sleep(0.2)
            while sub.try_recv() is not None:
                received += 1
            return zenoh_threads(router.pid), received
    finally:
        assert router.stop() == 0, router.log_tail()


def test_a_handarm_process_runs_zenoh_on_two_threads(tmp_path: Path,
                                                     monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.delenv(session.ZENOH_RUNTIME, raising=False)
    threads, received = router_threads(tmp_path)
    assert received >= 0.9 * N  # a DROP stream: nearly all
    # no rx, acc or net runtime was ever started: the app's worker (and a blocking-task
    # thread of its pool) read and routed, tx wrote
    assert set(threads) == {"app", "tx"} and threads["app"] <= 2 and threads["tx"] == 1


def test_a_runtime_the_user_sets_is_kept(tmp_path: Path,
                                         monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv(session.ZENOH_RUNTIME, "(rx: (worker_threads: 3))")  # else: defaults
    threads, received = router_threads(tmp_path)
    assert received >= 0.9 * N
    assert threads["rx"] == 3 and threads["tx"] == 1 and threads["app"] >= 1


def test_the_lean_runtime_is_set_unless_one_is() -> None:
    environ: dict[str, str] = {}
    assert session.use_lean_runtime(environ) == session.LEAN_RUNTIME
    assert environ == {session.ZENOH_RUNTIME: session.LEAN_RUNTIME}
    mine = {session.ZENOH_RUNTIME: "(app: (worker_threads: 2))"}
    assert session.use_lean_runtime(mine) == "(app: (worker_threads: 2))"
