"""The mesh (bus.mesh, deploy/README.md): the processes on the router's host are zenoh peers
that link to each other over owner-only unix sockets, logging in with the credentials file; a
real router (--mesh, secured), real peer sessions."""

from __future__ import annotations

import argparse
import json
import signal
import stat
import subprocess
import sys
import tempfile
import time
from collections.abc import Iterator
from pathlib import Path

import pytest
import zenoh
from test_launch import CI, assert_every_setpoint_applied  # tests/bus is on the path
from test_secure_bus import Counter

from handarm.deploy.system.launch import LaunchError, socket_directory
from handarm.deploy.system.processes import Process
from handarm.protocol import credentials, session
from handarm.runtime.net import free_port, wait_listening

D = "mesh"
SETTLE_S = 1.0  # the declarations reach the peers
N = 50


@pytest.fixture()
def mesh(tmp_path: Path) -> Iterator[tuple[str, Path, Path, Process]]:
    users = credentials.ensure(tmp_path / "cfg" / "users")
    sockets = socket_directory()
    port = free_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    router = Process(["router", "--listen", endpoint, "--users", str(users), "--deployment",
                      D, "--mesh"], tmp_path / "router.log", name="router")
    try:
        wait_listening(port, 30.0)
        yield endpoint, users, sockets, router
    finally:
        router.signal(signal.SIGCONT)
        assert router.stop() == 0, router.log_tail()
        for p in sockets.iterdir():
            p.unlink()
        sockets.rmdir()


def peer(endpoint: str, users: Path, sockets: Path, role: str, *links: str) -> zenoh.Config:
    """A mesh member's session, built as a launched process builds it (config_from_args):
    linked to the router and to the peers `links` (their sockets in `sockets`)."""
    args = _parser().parse_args([
        "--connect", endpoint, "--users", str(users), *session.peer_arguments(
            session.peer_socket(sockets, role, 1),
            [session.peer_socket(sockets, other, 1) for other in links])])
    return session.config_from_args(args, role)


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser()
    session.add_session_arguments(p)
    return p


def test_the_socket_directory_is_private_and_its_length_checked(
        monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> None:
    d = socket_directory()
    try:
        assert stat.S_IMODE(d.stat().st_mode) == 0o700
    finally:
        d.rmdir()
    deep = tmp_path / ("x" * 90)
    deep.mkdir()
    monkeypatch.setenv("TMPDIR", str(deep))
    monkeypatch.setattr("tempfile.tempdir", None)  # gettempdir() reads TMPDIR again
    with pytest.raises(LaunchError, match="too long for a unix socket"):
        socket_directory()
    assert list(deep.iterdir()) == []  # nothing left behind


def test_a_peer_must_say_where_it_listens() -> None:
    args = _parser().parse_args(["--mode", "peer", "--connect", "tcp/127.0.0.1:7447"])
    with pytest.raises(ValueError, match="a peer needs --listen"):
        session.config_from_args(args)


def test_peers_link_directly_the_router_stopped(
        mesh: tuple[str, Path, Path, Process]) -> None:
    """servo_comm's set-points reach the emulator with the router stopped (SIGSTOP): their
    link is their own unix socket, not the router."""
    endpoint, users, sockets, router = mesh
    key = f"handarm/{D}/ctrl/puma/setpoint"
    with session.open_session(peer(endpoint, users, sockets, "emulator")) as emu, \
            session.open_session(peer(endpoint, users, sockets, "servo_comm", "emulator")) as sc:
        got = Counter()
        sub = emu.declare_subscriber(key, got)
        time.sleep(SETTLE_S)
        for _ in range(N):
            sc.put(key, b"x")
        time.sleep(0.3)
        assert got.n == N
        router.signal(signal.SIGSTOP)
        try:
            for _ in range(N):
                sc.put(key, b"x")
            time.sleep(0.3)
            assert got.n == 2 * N
        finally:
            router.signal(signal.SIGCONT)
        sub.undeclare()


def test_a_peer_s_socket_requires_a_login_of_the_file(
        mesh: tuple[str, Path, Path, Process]) -> None:
    """Whoever links to a peer's socket directly, around the router, must log in as the
    router requires: a wrong password, an unknown user and no login are refused."""
    endpoint, users, sockets, _ = mesh
    with session.open_session(peer(endpoint, users, sockets, "emulator")):
        target = [f"unixsock-stream/{session.peer_socket(sockets, 'emulator', 1)}"]
        for login in ({"user": "servo_comm", "password": "wrong"},
                      {"user": "intruder", "password": "x" * 32}, {}):
            with pytest.raises(session.SessionError), session.open_session(
                    session.make_config("client", target, **login)):
                pass
        with session.open_session(session.make_config(
                "client", target, user="monitor",
                password=credentials.password(users, "monitor"))):
            pass  # a login of the file gets in: inside the mesh the boundary is the file


def test_the_whole_system_runs_in_the_mesh(tmp_path: Path) -> None:
    """The launch with bus.mesh on, secured: the line runs as through the router, every
    set-point applied, and the sockets' directory is gone afterwards."""
    before = set(Path(tempfile.gettempdir()).glob("handarm-bus-*"))
    proc = subprocess.run([sys.executable, "-m", "handarm.cli", "launch", "--scenario",
                           "puma-finger-line", "--out", str(tmp_path / "run"), "--json",
                           "--no-plots", "--secure", "--users", str(tmp_path / "users"), *CI,
                           "--set", "bus.mesh=true",
                           "--set", "scenarios.puma_finger_line.duration_s=2.0",
                           "--set", "scenarios.puma_finger_line.hold_s=0.2"],
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-3000:]
    s = json.loads(proc.stdout)
    assert s["tracking"]["max_error_m"] < 2e-3
    assert_every_setpoint_applied(s["controllers"])
    assert s["recording"]["messages"] > 5000
    logs = tmp_path / "run" / "logs"
    assert "a mesh: never forwarding between its peers" in (logs / "router.log").read_text()
    assert set(Path(tempfile.gettempdir()).glob("handarm-bus-*")) == before
