"""The router's access control is the key table's, nothing more (protocol/acl.py)."""

from __future__ import annotations

from pathlib import Path

import pytest

from handarm.cli import main
from handarm.protocol import acl, keys


def _allowed(a: dict, role: str, flow: str, message: str) -> set[str]:
    policy = next(p for p in a["policies"] if p["subjects"] == [role])
    rules = [r for r in a["rules"] if r["id"] in policy["rules"]]
    return {k for r in rules if flow in r["flows"] and message in r["messages"]
            for k in r["key_exprs"]}


def test_default_deny_one_user_per_role() -> None:
    a = acl.access_control("d")
    assert a["enabled"] is True and a["default_permission"] == "deny"
    assert [s["usernames"] for s in a["subjects"]] == [[r] for r in keys.ROLES]
    assert {r["permission"] for r in a["rules"]} == {"allow"}


def test_each_role_may_publish_exactly_its_streams() -> None:
    a = acl.access_control("d")
    assert _allowed(a, "kinematics", "ingress", "put") == {
        "handarm/d/sys/setpoint", "handarm/d/sys/diag", "handarm/d/ops/reply/kinematics",
        "handarm/d/proc/kinematics/heartbeat", "handarm/d/proc/kinematics/inputs",
        "handarm/d/sys/fault/kinematics", "handarm/d/fault/reply/kinematics"}
    # only the injector injects faults, and it moves nothing
    assert _allowed(a, "injector", "ingress", "put") == {"handarm/d/fault/*"}
    assert _allowed(a, "servo_comm", "ingress", "put") >= {"handarm/d/ctrl/*/setpoint"}
    assert "handarm/d/ctrl/*/setpoint" not in _allowed(a, "kinematics", "ingress", "put")
    assert _allowed(a, "monitor", "ingress", "put") == set()  # it only listens
    assert _allowed(a, "monitor", "ingress", "liveliness_token") == {
        "handarm/d/proc/monitor/alive"}  # its own token, no other
    # a subscriber is allowed what the table lists, and receives it
    assert _allowed(a, "monitor", "ingress", "declare_subscriber") == _allowed(
        a, "monitor", "egress", "put") == set(keys.subscriptions("d", "monitor")) - {
        "handarm/d/proc/*/alive", "handarm/d/ctrl/*/alive"}


def test_router_refuses_a_bad_credentials_file(tmp_path: Path,
                                               capsys: pytest.CaptureFixture[str]) -> None:
    users = tmp_path / "users"
    users.write_text("kinematics:secret\n")
    users.chmod(0o644)
    assert main(["router", "--users", str(users)]) == 2
    assert "readable by others" in capsys.readouterr().err
    users.chmod(0o600)
    users.write_text("robot:secret\n")
    assert main(["router", "--users", str(users)]) == 2
    assert "unknown role(s) robot" in capsys.readouterr().err
