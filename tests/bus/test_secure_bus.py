"""The secured bus: a real router with usrpwd authentication and the key table's access
control (protocol/acl.py, default deny), real client sessions, one user per role."""

from __future__ import annotations

import json
import os
import shutil
import stat
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import pytest
import zenoh
from test_launch import CI, assert_every_setpoint_applied  # tests/bus is on the path

from handarm.deploy.system.processes import Process
from handarm.protocol import credentials, keys, session
from handarm.runtime.net import free_port, wait_listening

D = "sec"
SETTLE_S = 0.5  # declarations reach the router and back
N = 20
PACE_S = 0.01  # between two puts: a burst on a loop key is cut to its ceiling (rate_limits)


@pytest.fixture()
def bus(tmp_path: Path) -> Iterator[tuple[str, Path]]:
    users = credentials.ensure(tmp_path / "cfg" / "users")
    port = free_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    router = Process(["router", "--listen", endpoint, "--users", str(users), "--deployment",
                      D], tmp_path / "router.log", name="router")
    try:
        wait_listening(port, 30.0)
        yield endpoint, users
    finally:
        assert router.stop() == 0, router.log_tail()


def connect(endpoint: str, users: Path, role: str, password: str | None = None
            ) -> zenoh.Config:
    return session.make_config("client", [endpoint], user=role,
                               password=password or credentials.password(users, role))


class Counter:
    def __init__(self) -> None:
        self.n = 0
        self.lock = threading.Lock()

    def __call__(self, sample: zenoh.Sample) -> None:
        with self.lock:
            self.n += 1


def _test_certificates(d: Path) -> tuple[Path, Path, Path]:
    """A throw-away CA and a router certificate for localhost, made with openssl."""
    if shutil.which("openssl") is None:
        pytest.skip("no openssl on this machine to make test certificates")
    d.mkdir()

    def run(*args: str) -> None:
        subprocess.run(["openssl", *args], cwd=d, check=True, capture_output=True)

    run("req", "-x509", "-newkey", "rsa:2048", "-nodes", "-keyout", "ca.key", "-out",
        "ca.pem", "-days", "1", "-subj", "/CN=handarm test CA")
    run("req", "-newkey", "rsa:2048", "-nodes", "-keyout", "router.key", "-out", "router.csr",
        "-subj", "/CN=localhost")
    (d / "san.cnf").write_text("subjectAltName=DNS:localhost,IP:127.0.0.1\n")
    run("x509", "-req", "-in", "router.csr", "-CA", "ca.pem", "-CAkey", "ca.key",
        "-CAcreateserial", "-out", "router.pem", "-days", "1", "-extfile", "san.cnf")
    return d / "ca.pem", d / "router.pem", d / "router.key"


def test_credentials_are_private_and_complete(tmp_path: Path) -> None:
    path = credentials.ensure(tmp_path / "a" / "users")
    assert stat.S_IMODE(path.stat().st_mode) == 0o600
    assert stat.S_IMODE(path.parent.stat().st_mode) == 0o700
    users = credentials.read(path)
    assert len(users) == len(keys.ROLES) == 9 and len(set(users.values())) == 9
    assert credentials.ensure(path) == path and credentials.read(path) == users  # kept
    os.chmod(path, 0o644)
    with pytest.raises(credentials.CredentialsError, match="readable by others"):
        credentials.read(path)


def test_wrong_password_and_unknown_user_are_refused(bus: tuple[str, Path]) -> None:
    endpoint, users = bus
    for role, password in (("kinematics", "wrong"), ("intruder", "x" * 32)):
        with pytest.raises(session.SessionError), session.open_session(
                connect(endpoint, users, role, password)):
            pass
    with session.open_session(connect(endpoint, users, "kinematics")):
        pass  # the right one gets in


def test_only_the_table_s_publishers_are_heard(bus: tuple[str, Path]) -> None:
    """servo_comm hears kinematics' set-points, not the monitor's; a controller hears
    servo_comm's, not kinematics'; the monitor hears the system state but moves nothing."""
    endpoint, users = bus
    with session.open_session(connect(endpoint, users, "servo_comm")) as sc, \
            session.open_session(connect(endpoint, users, "kinematics")) as kin, \
            session.open_session(connect(endpoint, users, "monitor")) as mon, \
            session.open_session(connect(endpoint, users, "emulator")) as emu:
        sys_setpoints, puma_setpoints, states = Counter(), Counter(), Counter()
        alive: list[str] = []
        subs = [sc.declare_subscriber(f"handarm/{D}/sys/setpoint", sys_setpoints),
                emu.declare_subscriber(f"handarm/{D}/ctrl/puma/setpoint", puma_setpoints),
                mon.declare_subscriber(f"handarm/{D}/sys/state", states),
                sc.liveliness().declare_subscriber(
                    f"handarm/{D}/proc/*/alive",
                    lambda s: alive.append(str(s.key_expr).split("/")[-2])
                    if s.kind == zenoh.SampleKind.PUT else None)]
        time.sleep(SETTLE_S)
        tokens = [kin.liveliness().declare_token(f"handarm/{D}/proc/kinematics/alive"),
                  mon.liveliness().declare_token(f"handarm/{D}/proc/force_acq/alive")]
        for who, key in ((kin, "sys/setpoint"), (mon, "sys/setpoint"),
                         (sc, "ctrl/puma/setpoint"), (kin, "ctrl/puma/setpoint"),
                         (mon, "ctrl/puma/setpoint"), (sc, "sys/state")):
            for _ in range(N):  # at 100 Hz: under the router's bound on network writers
                who.put(f"handarm/{D}/{key}", b"x")
                time.sleep(PACE_S)
        time.sleep(SETTLE_S)
        for t in tokens:
            t.undeclare()
        for s in subs:
            s.undeclare()
    assert sys_setpoints.n == N  # kinematics' only: the monitor's were not delivered
    assert puma_setpoints.n == N  # servo_comm's only
    assert states.n == N  # the monitor may listen
    assert alive == ["kinematics"]  # a token on another role's key is refused


def test_the_whole_system_runs_on_the_secured_bus(tmp_path: Path) -> None:
    """Every process logs in as its role over TLS and does only what the table allows it:
    the line runs as on the open bus, and the recorder (which may only listen) records it."""
    users = tmp_path / "cfg" / "users"
    ca, cert, key = _test_certificates(tmp_path / "tls")
    proc = subprocess.run([sys.executable, "-m", "handarm.cli", "launch", "--scenario",
                           "puma-finger-line", "--out", str(tmp_path / "run"), "--json",
                           "--no-plots", "--secure", "--users", str(users),
                           "--tls", str(cert), str(key), str(ca),
                           *CI,
                           "--set", "scenarios.puma_finger_line.duration_s=2.0",
                           "--set", "scenarios.puma_finger_line.hold_s=0.2"],
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-3000:]
    s = json.loads(proc.stdout)
    assert stat.S_IMODE(users.stat().st_mode) == 0o600  # created at first launch
    assert s["tracking"]["max_error_m"] < 2e-3
    r = s["recording"]
    # the access control checks every message in the router: under CI's load a DROP stream
    # may lose a few (the open bus's test asks for none)
    assert r["messages"] > 5000 and r["sequence_gaps"] <= 1e-3 * r["messages"]
    assert_every_setpoint_applied(s["controllers"])
    router_log = (tmp_path / "run" / "logs" / "router.log").read_text()
    assert "default deny" in router_log and "TLS certificate" in router_log
    assert "listening on tls/localhost:" in router_log


def test_tls_endpoints_with_logins(tmp_path: Path) -> None:
    """TLS and usrpwd together: the CA's sessions talk; no CA, or plain TCP, gets nothing."""
    ca, cert, key = _test_certificates(tmp_path / "tls")
    users = credentials.ensure(tmp_path / "cfg" / "users")
    port = free_port()
    endpoint = f"tls/localhost:{port}"
    router = Process(["router", "--listen", endpoint, "--users", str(users), "--deployment", D,
                      "--tls-cert", str(cert), "--tls-key", str(key)], tmp_path / "router.log",
                     name="router")
    try:
        wait_listening(port, 30.0)
        trusted = session.tls_options(root_ca=ca)

        def login(role: str, at: str = endpoint, extra: dict[str, str] = trusted
                  ) -> zenoh.Config:
            return session.make_config("client", [at], user=role, extra=extra,
                                       password=credentials.password(users, role))

        got = Counter()
        with session.open_session(login("servo_comm")) as sc, \
                session.open_session(login("kinematics")) as kin:
            sub = sc.declare_subscriber(f"handarm/{D}/sys/setpoint", got)
            time.sleep(SETTLE_S)
            for _ in range(N):
                kin.put(f"handarm/{D}/sys/setpoint", b"x")
                time.sleep(PACE_S)
            time.sleep(SETTLE_S)
            sub.undeclare()
        assert got.n == N
        for refused in (login("kinematics", extra={}),  # zenoh's default roots only
                        login("kinematics", at=f"tcp/127.0.0.1:{port}")):
            with pytest.raises(session.SessionError), session.open_session(refused):
                pass
    finally:
        assert router.stop() == 0, router.log_tail()
    assert "TLS certificate" in (tmp_path / "router.log").read_text()
