"""The key table: concrete keys, and the per-role lists the ACL and recorder derive from."""

from __future__ import annotations

import pytest

from handarm.protocol import keys
from handarm.protocol import messages as msg


def test_every_message_schema_has_one_stream_and_every_role_is_known() -> None:
    schemas = [s.schema for s in keys.STREAMS if s.schema is not None]
    assert sorted(x.name for x in schemas) == sorted(x.name for x in msg.ALL)
    for s in keys.STREAMS:
        assert s.publisher == "*" or set(s.publisher if isinstance(s.publisher, tuple)
                                          else (s.publisher,)) <= set(keys.ROLES)
        assert set(s.subscribers) <= set(keys.ROLES)


def test_concrete_keys_and_wildcards() -> None:
    st = keys.stream("ctrl/{controller}/setpoint")
    assert keys.key("lab", st, "hand_b") == "handarm/lab/ctrl/hand_b/setpoint"
    assert keys.wildcard("lab", st) == "handarm/lab/ctrl/*/setpoint"
    with pytest.raises(ValueError, match="controller"):
        keys.key("lab", st, "hand_c")
    with pytest.raises(ValueError, match="deployment"):
        keys.prefix("Lab 1")


def test_only_servo_comm_publishes_controller_setpoints() -> None:
    setpoints = "handarm/d/ctrl/*/setpoint"
    owners = [r for r in keys.ROLES if setpoints in keys.publications("d", r)]
    assert owners == ["servo_comm"]
    assert keys.publications("d", "monitor") == ("handarm/d/proc/monitor/alive",)
    assert "handarm/d/sys/setpoint" in keys.publications("d", "kinematics")
    assert "handarm/d/sys/forces" in keys.publications("d", "force_acq")
    # each board answers operator commands on its own key; the operator only asks
    assert "handarm/d/ops/reply/kinematics" in keys.publications("d", "kinematics")
    assert not any("ops/reply" in k for k in keys.publications("d", "operator"))


def test_the_recorder_hears_every_message_stream_and_the_supervisor_no_truth() -> None:
    recorded = set(keys.subscriptions("d", "recorder"))
    for s in keys.STREAMS:
        if s.schema is not None and s.key != "clock/tick":
            assert keys.wildcard("d", s) in recorded, s.key
    for role in ("servo_comm", "force_acq", "kinematics"):
        assert "handarm/d/truth" not in keys.subscriptions("d", role)


def test_every_row_has_its_constant() -> None:
    """keys.CTRL_STATE etc. are the table's rows, one constant each, named after the key."""
    constants = {name: v for name, v in vars(keys).items() if isinstance(v, keys.Stream)}
    assert sorted(id(v) for v in constants.values()) == sorted(id(s) for s in keys.STREAMS)
    for name, s in constants.items():
        assert keys.stream(s.key) is s
        words = s.key.replace("{controller}/", "").replace("/{role}", "").replace("{role}/", "")
        assert name == words.replace("ctrl/", "ctrl_").replace("/", "_").upper(), (name, s.key)
