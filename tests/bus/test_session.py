"""Session setup against REAL zenoh: a router in the test process, two clients through it."""

from __future__ import annotations

import argparse
import json
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import zenoh

from handarm.deploy.system.processes import Process
from handarm.protocol import codec, keys
from handarm.protocol import messages as m
from handarm.protocol import session as zs
from handarm.runtime.net import free_port, wait_listening
from handarm.servo_emulator.lockstep import START_TIMEOUT_S, LockstepClient, client_config

DEPLOYMENT = "bustest"
STATE = keys.CTRL_STATE


@pytest.fixture
def router() -> Iterator[str]:
    """A router session listening on a free localhost port; yields its endpoint."""
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    with zs.open_session(zs.make_config("router", listen=[endpoint])) as r:
        assert not r.is_closed()
        yield endpoint
    assert r.is_closed()


@pytest.fixture
def clients(router: str) -> Iterator[tuple[zenoh.Session, zenoh.Session]]:
    sessions: list[zenoh.Session] = []
    try:
        for _ in range(2):
            cfg = zs.make_config("client", connect=[router])
            s = zenoh.open(cfg)
            sessions.append(s)
        yield sessions[0], sessions[1]
    finally:
        for s in sessions:
            s.close()
        assert all(s.is_closed() for s in sessions)


def state_fields(i: int) -> dict[str, Any]:
    q = np.linspace(-1.0, 1.0, 6) + 1e-3 * i
    return dict(controller="puma", tick=i, mode="RUNNING", q=q, qdot=np.full(6, 1e-3),
                q_cmd=q, tau=np.zeros(6), setpoint_seq=max(i - 1, 0),
                setpoint_origin_ns=0, setpoint_rx_ns=0)


def test_100_states_through_the_router_in_order(
        clients: tuple[zenoh.Session, zenoh.Session]) -> None:
    a, b = clients
    key = keys.key(DEPLOYMENT, STATE, controller="puma")
    sub = zs.declare_subscriber(b, STATE, keys.wildcard(DEPLOYMENT, STATE))
    pub = zs.declare_publisher(a, STATE, key)
    deadline = time.monotonic() + 5.0
    while not pub.matching_status:
        assert time.monotonic() < deadline, "the subscriber never matched the publisher"
        time.sleep(0.005)

    received: list[zenoh.Sample] = []
    done = threading.Event()

    def reader() -> None:
        try:
            while len(received) < 100:
                received.append(sub.recv())
        except zenoh.ZError:  # the session closed under us: the assertions below say why
            pass
        done.set()

    thread = threading.Thread(target=reader, daemon=True)
    thread.start()
    enc = codec.Encoder(m.CONTROLLER_STATE, "emulator/puma", joints=6, validate=True)
    t_sent = []
    for i in range(100):
        t_sent.append(time.monotonic_ns())
        pub.put(enc.encode(state_fields(i), origin_ns=t_sent[-1]))
        time.sleep(0.0005)  # about the real 1 kHz rate
    # a DROP stream (HARDWARE): on a loaded machine a put may be dropped (seen once in a full
    # `make test`: 99 of 100), never reordered, duplicated or altered
    done.wait(5.0)
    got = list(received)
    assert len(got) >= 95, f"only {len(got)} of 100 states arrived"

    stats, seqs = codec.DecodeStats(), codec.SeqTracker()
    for sample in got:
        assert str(sample.key_expr) == key
        msg = stats.decode(m.CONTROLLER_STATE, sample.payload.to_bytes(),
                           m.CONTROLLER_JOINTS["puma"])
        assert msg is not None, stats.last_error
        assert seqs.check(msg) == "ok"  # in order, no duplicate
        i = msg["tick"]
        assert (msg["seq"], msg["origin_ns"]) == (i + 1, t_sent[i])
        np.testing.assert_array_equal(msg["q"], state_fields(i)["q"])
        # the table's QoS travelled with the samples; the router stamped them (HLC)
        qos = keys.CTRL_STATE.qos
        assert sample.priority == getattr(zenoh.Priority, qos.priority)
        assert sample.congestion_control == getattr(zenoh.CongestionControl, qos.congestion)
        assert sample.express is qos.express
        assert sample.timestamp is not None
    assert stats.accepted == len(got) and stats.total_rejected == 0
    assert len(got) + seqs.lost <= 100 and seqs.stale == 0


def test_a_client_with_nobody_listening_fails_at_once() -> None:
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    t0 = time.monotonic()
    with pytest.raises(zs.SessionError) as info, \
            zs.open_session(zs.make_config("client", connect=[endpoint])):
        pass
    assert time.monotonic() - t0 < 5.0
    text = str(info.value)
    assert "Unable to connect" in text and endpoint in text and "mode client" in text
    assert isinstance(info.value.__cause__, zenoh.ZError)


def test_a_peer_fails_too_when_asked_to() -> None:
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    cfg = zs.make_config("peer", connect=[endpoint], listen=["tcp/127.0.0.1:0"],
                         exit_on_failure=True, connect_timeout_ms=300)
    t0 = time.monotonic()
    with pytest.raises(zs.SessionError, match="Unable to connect"), zs.open_session(cfg):
        pass
    assert time.monotonic() - t0 < 5.0


def test_open_session_closes_on_an_exception(router: str) -> None:
    seen: list[zenoh.Session] = []
    with pytest.raises(KeyError), zs.open_session(zs.make_config("client", [router])) as s:
        seen.append(s)
        raise KeyError("boom")
    assert seen and seen[0].is_closed()


def test_liveliness_token(clients: tuple[zenoh.Session, zenoh.Session]) -> None:
    a, b = clients
    key = keys.key(DEPLOYMENT, keys.CTRL_ALIVE, controller="hand_b")
    token = zs.declare_token(a, key)
    try:
        # The declaration reaches the router asynchronously: ask until it answers (<= 10 s).
        deadline, found = time.monotonic() + 10.0, []
        while not found and time.monotonic() < deadline:
            replies = b.liveliness().get(key, timeout=1.0)
            found = [str(r.ok.key_expr) for r in replies if r.ok is not None]
        assert found == [key]
    finally:
        token.undeclare()
    with pytest.raises(ValueError, match="liveliness"):
        zs.declare_publisher(a, keys.CTRL_ALIVE, key)


def cfg_json(cfg: zenoh.Config, path: str) -> Any:
    return json.loads(cfg.get_json(path))


def test_make_config() -> None:
    cfg = zs.make_config("client", ["tcp/127.0.0.1:7447", "tcp/10.0.0.2:7447"],
                         user="kinematics", password="secret", timestamping=True)
    assert cfg_json(cfg, "mode") == "client"
    assert cfg_json(cfg, "connect/endpoints") == ["tcp/127.0.0.1:7447", "tcp/10.0.0.2:7447"]
    assert cfg_json(cfg, "scouting/multicast/enabled") is False
    assert cfg_json(cfg, "scouting/gossip/enabled") is False
    assert cfg_json(cfg, "transport/auth/usrpwd/user") == "kinematics"
    assert cfg_json(cfg, "transport/auth/usrpwd/password") == "secret"
    assert cfg_json(cfg, "timestamping/enabled") is True
    cfg = zs.make_config("router", listen=["tcp/127.0.0.1:7447"], multicast_scouting=True,
                         gossip=True, extra={"transport/link/tx/lease": 500})
    assert cfg_json(cfg, "listen/endpoints") == ["tcp/127.0.0.1:7447"]
    assert cfg_json(cfg, "scouting/multicast/enabled") is True
    assert cfg_json(cfg, "transport/link/tx/lease") == 500
    for bad in (dict(mode="server"), dict(connect=["127.0.0.1:7447"]),
                dict(connect=["tpc/127.0.0.1:7447"]), dict(user="u")):
        with pytest.raises((ValueError, TypeError)):
            zs.make_config(**bad)
    with pytest.raises(TypeError):
        zs.make_config("client", "tcp/127.0.0.1:7447")


def test_qos_helpers() -> None:
    assert zs.publisher_options(keys.REALTIME) == {
        "priority": zenoh.Priority.REAL_TIME, "congestion_control": zenoh.CongestionControl.DROP,
        "express": True}
    assert zs.publisher_options(keys.BULK)["priority"] == zenoh.Priority.DATA_LOW
    assert isinstance(zs.receive_handler(keys.REALTIME), zenoh.handlers.RingChannel)
    assert isinstance(zs.receive_handler(keys.CONTROL), zenoh.handlers.FifoChannel)
    for s in keys.STREAMS:  # every QoS of the table is one zenoh knows
        zs.publisher_options(s.qos)
        zs.receive_handler(s.qos)


def test_session_arguments() -> None:
    parser = argparse.ArgumentParser()
    zs.add_session_arguments(parser)
    args = parser.parse_args([])
    cfg = zs.config_from_args(args)
    assert cfg_json(cfg, "mode") == "client"
    assert cfg_json(cfg, "connect/endpoints") == [zs.DEFAULT_ROUTER]
    args = parser.parse_args(["--mode", "peer", "--connect", "tcp/10.0.0.1:7447",
                              "-e", "tcp/10.0.0.2:7447", "--listen", "tcp/127.0.0.1:0"])
    assert (args.mode, args.connect, args.listen) == (
        "peer", ["tcp/10.0.0.1:7447", "tcp/10.0.0.2:7447"], ["tcp/127.0.0.1:0"])
    cfg = zs.config_from_args(args, timestamping=True)
    assert cfg_json(cfg, "connect/endpoints") == ["tcp/10.0.0.1:7447", "tcp/10.0.0.2:7447"]
    assert cfg_json(cfg, "listen/endpoints") == ["tcp/127.0.0.1:0"]
    assert cfg_json(cfg, "timestamping/enabled") is True
    with pytest.raises(SystemExit):
        parser.parse_args(["--mode", "server"])


def test_an_emulator_given_listen_alone_is_a_peer_a_client_reaches(tmp_path: Path) -> None:
    """`handarm emulator --listen E` (no --mode, no router): a peer listening on E; a client
    session connected to E alone sees its token and drives it in lockstep."""
    port = free_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    deployment = f"listen{port}"
    emulator = Process(["emulator", "--listen", endpoint, "--clock", "lockstep",
                        "--set", f"bus.deployment={deployment}"], tmp_path / "emulator.log")
    try:
        try:
            wait_listening(port, START_TIMEOUT_S)
        except RuntimeError as e:
            raise AssertionError(f"{e}\n{emulator.log_tail()}") from None
        with zs.open_session(client_config(endpoint)) as client:
            bus = LockstepClient(client, deployment, emulator)
            bus.wait_emulator()  # its liveliness token, then its answer to Tick{1}
            states = bus.tick(3)
        assert sorted(states) == sorted(m.CONTROLLERS) and bus.ticks == 4
        assert all(s["tick"] == 4 for s in states.values())
        assert not bus.decode_errors
    finally:
        code = emulator.stop()
    assert code == 0, emulator.log_tail()
