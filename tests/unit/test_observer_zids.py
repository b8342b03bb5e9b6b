"""The observers' zids (protocol/session.py): one per role and slot, and nothing else is one."""

from __future__ import annotations

import json

import pytest

from handarm.protocol import keys, session


def test_every_observer_slot_has_its_own_zid_and_reads_back() -> None:
    zids = {session.observer_zid(r, s): (r, s) for r in keys.OBSERVER_ROLES
            for s in range(session.OBSERVER_SLOTS)}
    assert len(zids) == len(keys.OBSERVER_ROLES) * session.OBSERVER_SLOTS
    for zid, role_slot in zids.items():
        assert session.observer_of(zid) == role_slot
        assert len(zid) <= 32 and zid[0] != "0" and zid == zid.lower()  # zenoh's spelling
    rule, = session.OBSERVERS_NEVER_BLOCK
    assert sorted(rule["zids"]) == sorted(zids) and rule["flows"] == ["egress"]
    assert rule["overwrite"] == {"congestion_control": "drop"}


@pytest.mark.parametrize("zid", ["", "xyz", "68616e6461726d", "1234567890abcdef",
                                 "68616e6461726d0000000000000000",  # the emulator's role
                                 "68616e6461726d0000000000040010",  # slot 16
                                 "68616e6461726d0000000100040000"])  # stray bits
def test_other_zids_are_no_observers(zid: str) -> None:
    assert session.observer_of(zid) is None


def test_no_loop_role_is_an_observer() -> None:
    for role in (*keys.HARDWARE_ROLES, "clock", "baseline"):
        with pytest.raises(ValueError, match="not an observer role"):
            session.observer_zid(role, 0)
    with pytest.raises(ValueError, match="slot 16"):
        session.observer_zid("recorder", session.OBSERVER_SLOTS)
    assert [session.observer_role(r) for r in (*keys.HARDWARE_ROLES, None)] == \
        [None] * (len(keys.HARDWARE_ROLES) + 1)
    assert [session.observer_role(r) for r in keys.OBSERVER_ROLES] == list(keys.OBSERVER_ROLES)


def test_every_config_carries_the_rule_and_an_observer_its_first_zid() -> None:
    loop = session.make_config("client", ["tcp/127.0.0.1:7447"])
    tool = session.make_config("client", ["tcp/127.0.0.1:7447"], observer="operator")
    for conf in (loop, tool, session.make_config("router")):
        assert json.loads(conf.get_json("qos/network"))[0]["id"] == "observers-never-block"
    assert json.loads(loop.get_json("id")) is None
    assert json.loads(tool.get_json("id")) == session.observer_zid("operator", 0)
    # an observer's link holds seconds of the system's traffic while it is not read
    rcvbuf = "transport/link/tcp/so_rcvbuf"
    assert json.loads(tool.get_json(rcvbuf)) == 4 << 20
    assert json.loads(loop.get_json(rcvbuf)) is None
