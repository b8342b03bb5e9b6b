"""The command line's conventions: `--help` of every command names each default, and an option
combination that cannot work is a one-line error (`handarm: error: ...`, exit 2) naming the
fix, found before anything starts."""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path

import pytest

from handarm.cli import BENCHES, COMMANDS, main, parser
from handarm.protocol import session
from handarm.runtime.net import free_port

FULL = [[name] for name in COMMANDS] + [["bench", name] for name in BENCHES]


Parsers = Iterator[tuple[str, argparse.ArgumentParser]]


def _parsers(p: argparse.ArgumentParser, where: str = "handarm") -> Parsers:
    """The parser and those of its subcommands, at any depth, each with its command line."""
    yield where, p
    for action in p._actions:
        if isinstance(action, argparse._SubParsersAction):
            for name, sub in action.choices.items():
                yield from _parsers(sub, f"{where} {name}")


def _says_something(default: object) -> bool:
    return not (default is None or default is False or default is argparse.SUPPRESS
                or default in ("", [], ()))


def _spellings(default: object) -> tuple[str, ...]:
    return (str(default), f"{default:g}") if isinstance(default, float) else (str(default),)


@pytest.mark.parametrize("argv", FULL, ids=" ".join)
def test_help_names_every_default(argv: list[str]) -> None:
    """Each option (and optional positional) whose default is not None, False or empty says
    "default: VALUE" in the help `--help` prints."""
    for where, p in _parsers(parser(argv)):
        printed = "".join(p.format_help().split())
        for a in p._actions:
            if isinstance(a, argparse._HelpAction | argparse._SubParsersAction) or not (
                    a.option_strings or a.nargs in ("?", "*")) or not _says_something(a.default):
                continue
            name = "/".join(a.option_strings) or a.dest
            assert a.help, f"{where} {name}: no help, so its default {a.default!r} is not shown"
            text = p._get_formatter()._expand_help(a)
            assert any(f"default: {s}" in text for s in _spellings(a.default)), \
                f"{where} {name}: its help does not name its default {a.default!r}: {text!r}"
            assert "".join(text.split()) in printed, (where, name)


def test_the_walk_reaches_every_subcommand() -> None:
    assert {w for w, _ in _parsers(parser(["ctl"]))} >= {
        "handarm", "handarm ctl", "handarm ctl status", "handarm ctl estop", "handarm bench"}
    assert "handarm inject message" in {w for w, _ in _parsers(parser(["inject"]))}
    assert "handarm bench solver" in {w for w, _ in _parsers(parser(["bench", "solver"]))}


def _error(capsys: pytest.CaptureFixture[str], argv: list[str]) -> str:
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert err.startswith("handarm: error: ") and err.count("\n") == 1, err
    return err


# ------------------------------------------------------------------ --listen and the zenoh mode


def test_listen_with_mode_client_is_refused_by_the_process() -> None:
    """The real command line: a client listens nowhere, so --mode client --listen cannot work."""
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    proc = subprocess.run([sys.executable, "-m", "handarm.cli", "emulator", "--mode", "client",
                           "--listen", endpoint], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2, proc.stderr
    assert proc.stderr == ("handarm: error: --listen with --mode client: a client listens "
                           "nowhere; drop --mode client (--listen alone makes a peer) or drop "
                           "--listen\n")


@pytest.mark.parametrize("argv", [["emulator"], ["board", "servo_comm"],
                                  ["record", "--out", "x.mcap"], ["relay", "servo_comm"]],
                         ids=" ".join)
def test_every_session_command_refuses_listen_with_mode_client(
        argv: list[str], capsys: pytest.CaptureFixture[str], tmp_path: Path,
        monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.chdir(tmp_path)
    assert "a client listens nowhere" in _error(
        capsys, [*argv, "-m", "client", "-l", f"tcp/127.0.0.1:{free_port()}"])


def test_listen_alone_makes_a_peer_that_listens_there() -> None:
    """`handarm emulator --listen E` opens a peer listening on E: a client session that
    connects to E reaches it (a liveliness token of the peer's is seen)."""
    port = free_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    args = parser(["emulator"]).parse_args(["emulator", "--listen", endpoint])
    assert session.session_mode(args) == "peer"
    config = session.config_from_args(args, "emulator")
    assert json.loads(config.get_json("mode")) == "peer"
    assert json.loads(config.get_json("listen/endpoints")) == [endpoint]
    with session.open_session(config) as peer, session.open_session(
            session.make_config("client", [endpoint])) as client:
        token = peer.liveliness().declare_token("handarm/cli-test/peer")
        try:
            assert session.wait_token(client, "handarm/cli-test/peer", 10.0)
        finally:
            token.undeclare()
    assert session.session_mode(parser(["emulator"]).parse_args(["emulator"])) == "client"


def test_a_peer_without_listen_names_the_fix(capsys: pytest.CaptureFixture[str]) -> None:
    assert "a peer needs --listen ENDPOINT" in _error(capsys, ["emulator", "--mode", "peer"])


def test_a_relay_given_users_names_the_fix(tmp_path: Path,
                                           capsys: pytest.CaptureFixture[str]) -> None:
    """The relays of the latency baseline have no role of the key table to log in as."""
    assert "has no role to log in as (it runs on an open bus): drop --users" in _error(
        capsys, ["relay", "servo_comm", "--users", str(tmp_path / "users")])


# ------------------------------------------------------------------ other commands


def test_launch_refuses_what_cannot_work(tmp_path: Path,
                                         capsys: pytest.CaptureFixture[str]) -> None:
    """A 28 ms set-point period at the 250 Hz kinematics rate (the controllers' states pace
    the kinematics board; 4 ms is what the launch sets), and --users without --secure."""
    for command in (["launch"], ["faults", "--soak", "1"]):
        err = _error(capsys, [*command, "--set", "emulator.setpoint_period_s=0.028", "--set",
                              "emulator.watchdog_s=0.2", "--out", str(tmp_path / "run")])
        assert "longer than the kinematics period 0.004 s" in err
    assert "--users is the credentials file of a secured bus: add --secure" in _error(
        capsys, ["launch", "--users", str(tmp_path / "users"), "--out", str(tmp_path / "run")])
    assert not (tmp_path / "run").exists() and not (tmp_path / "users").exists()


def test_router_refuses_what_cannot_work(tmp_path: Path,
                                         capsys: pytest.CaptureFixture[str]) -> None:
    port = free_port()
    assert "add --users FILE, or drop --deployment" in _error(
        capsys, ["router", "--listen", f"tcp/127.0.0.1:{port}", "--deployment", "d"])
    assert f"--listen tls/127.0.0.1:{port}: a TLS listener needs --tls-cert FILE and " \
        "--tls-key FILE" in _error(capsys, ["router", "--listen", f"tls/127.0.0.1:{port}"])
    pem = tmp_path / "x.pem"
    pem.write_text("")
    assert "serve TLS listeners: add --listen tls/HOST:PORT" in _error(
        capsys, ["router", "--listen", f"tcp/127.0.0.1:{port}", "--tls-cert", str(pem),
                 "--tls-key", str(pem)])


def test_faults_refuses_what_cannot_work(tmp_path: Path,
                                         capsys: pytest.CaptureFixture[str]) -> None:
    assert "--judge reads a finished run and runs nothing: drop --only, --soak" in _error(
        capsys, ["faults", "--judge", str(tmp_path), "--only", "loss", "--soak", "5"])
    assert "--soak runs the no-fault scenario alone: drop --only" in _error(
        capsys, ["faults", "--soak", "5", "--only", "loss", "--out", str(tmp_path / "run")])
    assert "--only rogue-sessions needs the secured bus: drop --insecure" in _error(
        capsys, ["faults", "--insecure", "--only", "loss,rogue-sessions",
                 "--out", str(tmp_path / "run")])
    assert not (tmp_path / "run").exists()


def test_inject_refuses_options_its_action_does_not_take(
        capsys: pytest.CaptureFixture[str]) -> None:
    where = ["inject", "--connect", f"tcp/127.0.0.1:{free_port()}"]
    assert "--delay-ms/--jitter-ms are the delay action's: drop them, or inject delay rather " \
        "than drop" in _error(capsys, [*where, "message", "sys/setpoint", "drop",
                                       "--delay-ms", "5"])
    assert "--magnitude: frozen takes none" in _error(
        capsys, [*where, "sensor", "frozen", "--magnitude", "2"])
    assert "--magnitude: freeze takes none" in _error(
        capsys, [*where, "controller", "puma", "freeze", "--magnitude", "0.1"])

