"""The router's bound on network writers (protocol/rate_limits.py): every loop input has its
ceiling or is named unlimited, one rule per concrete key, never on the loop's own links."""

from __future__ import annotations

import pytest

from handarm.protocol import keys, rate_limits, session

RATES = rate_limits.Rates(loop_hz=250.0, heartbeat_hz=20.0)


def test_every_loop_input_is_bounded_or_named_unlimited() -> None:
    inputs = rate_limits.loop_inputs()
    assert keys.CTRL_SETPOINT in inputs and keys.SYS_STATE in inputs
    assert keys.TRUTH not in inputs  # only the recorder reads the ground truth
    for s in inputs:
        hz = rate_limits.ceiling_hz(s, RATES)
        assert (hz is None) == (s in rate_limits.UNLIMITED), s.key
    assert rate_limits.ceiling_hz(keys.CTRL_SETPOINT, RATES) == 500.0
    assert rate_limits.ceiling_hz(keys.PROC_HEARTBEAT, RATES) == 40.0
    # a reset and the task sent right after it must both arrive: events are never downsampled
    assert rate_limits.ceiling_hz(keys.OPS_COMMAND, RATES) is None


def test_a_stream_without_a_ceiling_is_an_error_not_a_silent_pass() -> None:
    with pytest.raises(KeyError, match="truth: a loop input without a rate ceiling"):
        rate_limits.ceiling_hz(keys.TRUTH, RATES)


def test_one_rule_per_concrete_key_on_every_link_but_the_loops() -> None:
    item, = rate_limits.downsampling(RATES)
    assert session.LOOP_PROTOCOL not in item["link_protocols"]
    assert set(item["link_protocols"]) == set(session.PROTOCOLS) - {session.LOOP_PROTOCOL}
    assert item["flows"] == ["ingress"]
    rules = {r["key_expr"]: r["freq"] for r in item["rules"]}
    assert rules["handarm/*/ctrl/hand_a/setpoint"] == 500.0  # each controller its own budget
    assert rules["handarm/*/proc/kinematics/heartbeat"] == 40.0
    assert not any("*/ctrl/*" in k or "/ops/" in k for k in rules)
    per_controller = [k for k in rules if k.endswith("/setpoint") and "/ctrl/" in k]
    assert len(per_controller) == 3
