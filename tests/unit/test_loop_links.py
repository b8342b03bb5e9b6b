"""Only the loop holds the bus (protocol/session.py, ONLY_LOOPS_HOLD): who sends DROP where."""

from __future__ import annotations

import json

from handarm.protocol import session


def test_only_the_loops_unix_socket_links_may_hold_a_sender() -> None:
    rule, = session.ONLY_LOOPS_HOLD
    assert set(rule["link_protocols"]) == set(session.PROTOCOLS) - {"unixsock-stream"}
    assert session.LOOP_PROTOCOL == "unixsock-stream"
    assert rule["flows"] == ["egress"] and rule["messages"] == ["put", "delete"]
    assert rule["overwrite"] == {"congestion_control": "drop"}


def test_routers_and_peers_carry_the_rule_a_client_sends_only_to_its_router() -> None:
    router = session.make_config("router", listen=["tcp/127.0.0.1:0"])
    peer = session.make_config("peer", listen=["unixsock-stream//tmp/x.sock"])
    client = session.make_config("client", ["tcp/127.0.0.1:7447"])
    for conf in (router, peer):
        rule, = json.loads(conf.get_json("qos/network"))  # as zenoh read it (its nulls added)
        assert {k: v for k, v in rule.items() if v is not None} | {
            "overwrite": {k: v for k, v in rule["overwrite"].items() if v is not None}} == \
            session.ONLY_LOOPS_HOLD[0]
    assert json.loads(client.get_json("qos/network")) in (None, [])


def test_an_observers_link_holds_seconds_of_traffic_while_it_is_not_read() -> None:
    rcvbuf = "transport/link/tcp/so_rcvbuf"
    tool = session.make_config("client", ["tcp/127.0.0.1:7447"], observer=True)
    loop = session.make_config("client", ["tcp/127.0.0.1:7447"])
    assert json.loads(tool.get_json(rcvbuf)) == 4 << 20
    assert json.loads(loop.get_json(rcvbuf)) is None
