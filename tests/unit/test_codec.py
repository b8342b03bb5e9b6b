"""The codec: round trips of every schema, every failure reason, and a fuzz of every decoder."""

from __future__ import annotations

import math
import time
from typing import Any

import msgpack
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from handarm.protocol import codec, structs
from handarm.protocol import messages as m
from handarm.protocol.codec import DecodeStats, Encoder, Header, ProtocolError, SeqTracker
from handarm.protocol.schema import HEADER, Field, Schema

EPOCH = 1_765_000_000_000_000_000  # a wall-clock ns epoch (Dec 2025)
PI = math.pi


def q_puma() -> list[float]:
    return [0.0, PI / 4, -PI, 0.0, PI / 4, 0.0]


def q_hand(n: int) -> list[float]:
    return [0.0, 0.3, 1.4] * (n // 3)


def sample(schema: Schema, controller: str = "puma") -> dict[str, Any]:
    """Realistic own fields of one message of `schema`."""
    n = m.CONTROLLER_JOINTS[controller]
    q = q_puma() if controller == "puma" else q_hand(n)
    now = 3_068_656_164_287
    if schema is m.CONTROLLER_STATE:
        return dict(controller=controller, tick=123_456, mode="RUNNING", q=np.array(q),
                    qdot=np.full(n, 0.012), q_cmd=np.array(q) + 1e-4,
                    tau=np.linspace(-40.0, 40.0, n), setpoint_seq=123_400,
                    setpoint_origin_ns=now - 2_100_000, setpoint_rx_ns=now - 900_000)
    if schema is m.SETPOINT:
        return dict(controller=controller, q=q, qdot=[0.05] * n)
    if schema is m.CONTROLLER_STATUS:
        return dict(controller=controller, mode="SAFE_HOLD", fault="watchdog", standstill=True,
                    hold_q=q, tick=98_765, watchdog_ms=20.0, setpoint_period_ms=1.0,
                    received=98_000, applied=97_990, rejected_stale=3, rejected_foreign=0,
                    owner="servo_comm", owner_epoch=1_766_400_000_000_000_000,
                    rejected_invalid=2, rejected_limits=1, rejected_mode=4, missed_periods=12,
                    overruns=0,
                    setpoint_tick=98_745, fault_tick=98_765)
    if schema is m.CONTROLLER_COMMAND:
        return dict(controller=controller, command="reset", reason="operator: resume")
    if schema is m.SENSOR_SAMPLE:
        return dict(tick=5000, period_ticks=1, sample=4999, samples=1,
                    tips=np.array([0.1, -0.2, 2.5] * 3),
                    palm=[0.0, 0.0, -1.25], saturated=np.array([0, 0, 1, 0]))
    if schema is m.TRUTH:
        return dict(tick=5000, ticks=2, q=(q_puma() + q_hand(9)) * 2, qdot=[0.0] * 30,
                    tips=[0.5] * 18, palm=[0.0, 0.0, 0.0, 0.0, 0.0, -0.1])
    if schema is m.TICK:
        return dict(tick=42)
    if schema is m.SYSTEM_STATE:
        return dict(tick=5000, q=np.array(q_puma() + q_hand(9)), qdot=np.zeros(15),
                    q_cmd=np.array(q_puma() + q_hand(9)), modes="RUNNING,RUNNING,READY",
                    mode="READY")
    if schema is m.FILTERED_FORCES:
        return dict(tick=5000, tips=[0.0, 0.0, -10.0] * 3, palm=[0.0] * 3,
                    contact=[1, 1, 1, 0], faults=[0, 0, 3, 0])
    if schema is m.JOINT_SETPOINT:
        return dict(tick=5000, q=q_puma() + q_hand(9), qdot=[0.01] * 15)
    if schema is m.SOLVER_DIAGNOSTICS:
        return dict(tick=5000, task="puma-finger-line", behaviour="finger-first", task_t=1.25,
                    done=False, x_d=[0.7, -0.1, 0.6], x=[0.7, -0.1, 0.6001],
                    x_meas=[0.7, -0.1, 0.6002], e=[1e-4, -2e-4, 3e-5, 0.0, 0.0, 1e-3],
                    e_norm=1.1e-3, alpha=[0.9, 0.1, 0.0], lam=2.5e3, latched=False, stuck=False,
                    damped=True, velocity_scale=1.0, late=3, cycles=1250)
    if schema is m.SYSTEM_STATUS:
        return dict(mode="SAFE_HOLD", fault="operator estop", modes="RUNNING,RUNNING,RUNNING",
                    forwarded=10, rejected=0, reset_nonce=2**62 + 12345)
    if schema is m.OPERATOR_COMMAND:
        return dict(command="task", argument='[task]\nkind = "line"\nlength = 0.15\n', nonce=0)
    if schema is m.INPUT_STATUS:
        rejected = [0] * len(m.REJECT_REASONS)
        rejected[m.REJECT_REASONS.index("wrong_size")] = 28
        return dict(accepted=120_000, rejected=rejected,
                    last_reject="setpoint: JointSetpoint.q: 14 items, 15 expected (wrong_size)")
    if schema is m.OPERATOR_REPLY:
        return dict(to="operator/ctl-4242", command_seq=3, command="reset", accepted=False,
                    detail="cannot reset: controller puma silent for 300 ms")
    if schema is m.HEARTBEAT:
        return dict(period_ms=50.0)
    if schema is m.FAULT_REPORT:
        return dict(tick=1234, fault="force reflex: tip1 |F| 21.3 N above 18 N")
    if schema is m.FAULT_COMMAND:
        return dict(spec='{"kind": "message", "action": "drop", "stream": "sys/setpoint"}')
    if schema is m.FAULT_REPLY:
        return dict(to="injector/cli-1", command_seq=1, accepted=True, detail="drop sys/setpoint")
    raise AssertionError(f"no sample for {schema.name}")


def header(seq: int = 7) -> Header:
    return Header("test/client", EPOCH, seq, t_ns=1_000_000, origin_ns=999_000)


def joints_of(schema: Schema, controller: str = "puma") -> int | None:
    return m.CONTROLLER_JOINTS[controller] if any(f.size == "joints" for f in schema.fields) \
        else None


def valid_dict(schema: Schema, controller: str = "puma") -> dict[str, Any]:
    """The wire dict of a valid message (header + fields, lists not arrays)."""
    payload = codec.encode(schema, sample(schema, controller), header())
    return msgpack.unpackb(codec.unseal(payload))


def pack(d: Any) -> bytes:
    """A map as the wire carries it: msgpack, then its CRC-32 (codec.seal)."""
    return codec.seal(msgpack.packb(d, use_bin_type=True))


def reason_of(schema: Schema, payload: Any, joints: int | None = None) -> str:
    """Why the codec refuses `payload`; its checks in Python say the same, and msgspec's
    decoder (structs.decode) refuses it too."""
    with pytest.raises(ProtocolError) as info:
        codec.decode(schema, payload, joints)
    with pytest.raises(ProtocolError) as checked:
        codec.checked_decode(schema, payload, joints)
    assert checked.value.reason == info.value.reason
    if isinstance(payload, bytes):
        assert structs.decode(schema, payload, joints) is None, info.value.reason
    return info.value.reason


def assert_equal(decoded: dict[str, Any], schema: Schema, fields: dict[str, Any]) -> None:
    for f in schema.fields:
        got, want = decoded[f.name], fields[f.name]
        if f.kind == "floats":
            assert isinstance(got, np.ndarray) and got.dtype == np.float64
            np.testing.assert_array_equal(got, np.asarray(want, dtype=float))
        elif f.kind == "ints":
            assert isinstance(got, np.ndarray) and got.dtype == np.int64
            np.testing.assert_array_equal(got, np.asarray(want))
        else:
            assert got == want and type(got) is type(want), f.name


# ------------------------------------------------------------------------------ round trips

SCHEMA_IDS = [s.name for s in m.ALL]
CASES = [(s, "puma") for s in m.ALL] + [(m.CONTROLLER_STATE, "hand_a"),
                                         (m.CONTROLLER_STATE, "hand_b"),
                                         (m.SETPOINT, "hand_b"), (m.CONTROLLER_STATUS, "hand_b")]


@pytest.mark.parametrize(("schema", "controller"), CASES,
                         ids=[f"{s.name}-{c}" for s, c in CASES])
def test_round_trip(schema: Schema, controller: str) -> None:
    fields = sample(schema, controller)
    payload = codec.encode(schema, fields, header(), joints=joints_of(schema, controller))
    assert len(payload) <= schema.max_bytes
    out = codec.decode(schema, payload, joints_of(schema, controller))
    assert list(out) == [f.name for f in schema.all_fields]  # schema order
    assert out["v"] == schema.version
    assert (out["sender"], out["epoch"], out["seq"]) == ("test/client", EPOCH, 7)
    assert (out["t_ns"], out["origin_ns"]) == (1_000_000, 999_000)
    assert_equal(out, schema, fields)
    # without `joints` the length follows from the message's own controller field
    assert_equal(codec.decode(schema, payload), schema, fields)
    # msgspec's decoder: the same fields, in the same order, with the same values
    for joints in (joints_of(schema, controller), None):
        fast = structs.decode(schema, payload, joints)
        assert fast is not None and fast.__struct_fields__ == tuple(out)
        for name, value in out.items():
            np.testing.assert_array_equal(np.asarray(getattr(fast, name)), value)


def test_every_schema_has_a_sample() -> None:
    assert {s.name for s in m.ALL} == {s.name for s, _ in CASES}
    assert len(m.ALL) == 19


def test_a_schema_cannot_redeclare_a_header_field() -> None:
    with pytest.raises(ValueError, match="seq declared twice"):
        Schema("Reply", 1, "", (Field("seq", "int"),))


@pytest.mark.parametrize(("fields", "match"), [
    ((Field("q", "floats", size=3, rows="n"),), "must be a required int field declared before"),
    ((Field("q", "floats", size=3, rows="n"), Field("n", "int", lo=1, hi=4)), "declared before"),
    ((Field("n", "float", lo=1, hi=4), Field("q", "floats", size=3, rows="n")), "int field"),
    ((Field("n", "int", lo=0, hi=4), Field("q", "floats", size=3, rows="n")), "range >= 1"),
    ((Field("n", "int", lo=1), Field("q", "floats", size=3, rows="n")), "range >= 1"),
    ((Field("n", "int", lo=1, hi=4, optional=True), Field("q", "floats", size=3, rows="n")),
     "required"),
])
def test_a_block_array_needs_its_row_count_declared_before_it(fields: tuple[Field, ...],
                                                              match: str) -> None:
    with pytest.raises(ValueError, match=match):
        Schema("Block", 1, "", fields)


@pytest.mark.parametrize("size", [None, "joints"])
def test_a_block_array_has_a_fixed_row_size(size: str | None) -> None:
    with pytest.raises(ValueError, match="fixed row size"):
        Field("q", "floats", size=size, rows="n")


def truth_block(ticks: int, rows: int | None = None) -> dict[str, Any]:
    """A GroundTruth wire dict of `ticks` ticks whose arrays hold `rows` rows."""
    n = ticks if rows is None else rows
    return {"v": m.TRUTH.version, "sender": "emulator", "epoch": EPOCH, "seq": 1, "t_ns": 1,
            "origin_ns": 1, "tick": 100, "ticks": ticks, "q": [0.1] * 15 * n,
            "qdot": [0.0] * 15 * n, "tips": [0.0] * 9 * n, "palm": [0.0] * 3 * n}


@pytest.mark.parametrize(("ticks", "rows", "reason", "field"), [
    (2, 3, "wrong_size", "q"), (3, 2, "wrong_size", "q"), (0, 0, "out_of_range", "ticks"),
    (m.TRUTH_BLOCK_MAX + 1, m.TRUTH_BLOCK_MAX + 1, "out_of_range", "ticks"),
])
def test_a_block_is_refused_unless_every_array_holds_its_rows(ticks: int, rows: int,
                                                              reason: str, field: str) -> None:
    with pytest.raises(ProtocolError) as info:
        codec.decode(m.TRUTH, pack(truth_block(ticks, rows)))
    assert (info.value.reason, info.value.field) == (reason, field)


def test_a_block_of_the_most_ticks_fits_the_schema_and_splits_into_rows() -> None:
    d = truth_block(m.TRUTH_BLOCK_MAX)
    d["q"] = [i / 100 for i in range(15 * m.TRUTH_BLOCK_MAX)]
    payload = pack(d)
    assert len(payload) <= m.TRUTH.max_bytes
    rows = m.truth_rows(codec.decode(m.TRUTH, payload))
    assert [r["tick"] for r in rows] == list(range(100, 100 + m.TRUTH_BLOCK_MAX))
    assert [r["q"][0] for r in rows] == [15 * i / 100 for i in range(m.TRUTH_BLOCK_MAX)]
    assert all(len(r["q"]) == 15 and len(r["tips"]) == 9 and len(r["palm"]) == 3 for r in rows)
    assert m.truth_rows(d)[1]["q"] == d["q"][15:30]  # a recording's JSON (lists) too


def test_encoder_counts_seq_and_takes_numpy() -> None:
    enc = Encoder(m.CONTROLLER_STATE, "emulator/puma", epoch=EPOCH, joints=6, validate=True)
    fields = sample(m.CONTROLLER_STATE)
    fields["tick"] = np.int64(5)  # numpy scalars are fine too
    before = time.monotonic_ns()
    msgs = [codec.decode(m.CONTROLLER_STATE, enc.encode(fields), 6) for _ in range(3)]
    assert [x["seq"] for x in msgs] == [1, 2, 3] and enc.seq == 3
    assert all(x["epoch"] == EPOCH and x["sender"] == "emulator/puma" for x in msgs)
    assert all(x["tick"] == 5 and type(x["tick"]) is int for x in msgs)
    assert before <= msgs[0]["t_ns"] <= msgs[1]["t_ns"] <= time.monotonic_ns()
    assert msgs[0]["origin_ns"] == msgs[0]["t_ns"]  # default: origin = send time
    x = codec.decode(m.CONTROLLER_STATE, enc.encode(fields, origin_ns=17, t_ns=20), 6)
    assert (x["seq"], x["origin_ns"], x["t_ns"]) == (4, 17, 20)


def test_encoder_default_epoch_is_wall_clock_and_first_seq() -> None:
    t0 = time.time_ns()
    enc = Encoder(m.TICK, "clock", first_seq=10)
    assert t0 <= enc.epoch <= time.time_ns()
    assert codec.decode(m.TICK, enc.encode({"tick": 1}))["seq"] == 10


def test_encode_refuses_what_a_receiver_would_refuse() -> None:
    fields = sample(m.CONTROLLER_STATE)
    bad = dict(fields, q=np.array([0.0, np.nan, 0, 0, 0, 0]))
    with pytest.raises(ProtocolError) as info:
        codec.encode(m.CONTROLLER_STATE, bad, header(), joints=6)
    assert info.value.reason == "not_finite" and info.value.field == "q"
    # the hot-loop encoder does not validate unless asked to: the receiver still refuses
    payload = Encoder(m.CONTROLLER_STATE, "x", epoch=1).encode(bad)
    assert reason_of(m.CONTROLLER_STATE, payload, 6) == "not_finite"
    with pytest.raises(ProtocolError, match="missing") as info:
        codec.encode(m.TICK, {}, header())
    assert info.value.reason == "missing_field"
    with pytest.raises(ProtocolError) as info:
        codec.encode(m.TICK, {"tick": 1, "seq": 5}, header())
    assert info.value.reason == "unknown_field" and info.value.field == "seq"
    with pytest.raises(ProtocolError) as info:
        Encoder(m.TICK, "clock", epoch=1).encode({"tick": 1, "extra": 2})
    assert info.value.reason == "unknown_field"
    with pytest.raises(ProtocolError) as info:
        codec.encode(m.TICK, {"tick": object()}, header(), validate=False)
    assert info.value.reason == "wrong_type"


# ------------------------------------------------------------------------- every failure


def state_dict(**changes: Any) -> dict[str, Any]:
    d = valid_dict(m.CONTROLLER_STATE)
    d.update(changes)
    return d


def state_reason(d: dict[str, Any], joints: int | None = 6) -> str:
    return reason_of(m.CONTROLLER_STATE, pack(d), joints)


def test_too_large_is_checked_before_unpacking() -> None:
    limit = m.CONTROLLER_STATE.max_bytes  # 4096
    assert limit == 4096
    assert reason_of(m.CONTROLLER_STATE, b"\xc1" * (limit + 1)) == "too_large"  # not msgpack
    assert reason_of(m.CONTROLLER_STATE, b"\xc1" * limit) == "bad_checksum"  # size passed
    assert reason_of(m.CONTROLLER_STATE, codec.seal(b"\xc1" * (limit - 4))) == "not_msgpack"
    big = state_dict(sender="x" * 5000)
    assert state_reason(big) == "too_large"
    assert reason_of(m.OPERATOR_COMMAND, b"\x80" * 16385) == "too_large"  # its own 16384
    # an 8192-character argument fits; 8193 is too long
    cmd = codec.encode(m.OPERATOR_COMMAND, {"command": "task", "argument": "a" * 8192,
                                            "nonce": 0}, header())
    assert len(cmd) < 16384
    d = msgpack.unpackb(codec.unseal(cmd))
    d["argument"] += "a"
    assert reason_of(m.OPERATOR_COMMAND, pack(d)) == "bad_choice"


@pytest.mark.parametrize("payload", [
    b"", b"\xc1", b"\x81", b"\xa5abc", b"\x82\xa1v\x01",  # empty, never used, truncated
    b"\xa2\xff\xfe",  # invalid UTF-8 str
    b"\x80\x80",  # extra data after one object
    b"\x91" * 2000,  # nested 2000 deep: beyond the unpacker's stack
    b"\x81\x01\x02",  # an int map key (strict_map_key)
])
def test_not_msgpack(payload: bytes) -> None:
    assert reason_of(m.TICK, codec.seal(payload)) == "not_msgpack"


def test_truncated_and_extended_messages_are_not_msgpack() -> None:
    body = codec.unseal(codec.encode(m.CONTROLLER_STATE, sample(m.CONTROLLER_STATE), header()))
    assert reason_of(m.CONTROLLER_STATE, codec.seal(body[:-1])) == "not_msgpack"
    assert reason_of(m.CONTROLLER_STATE, codec.seal(body[:37])) == "not_msgpack"
    assert reason_of(m.CONTROLLER_STATE, codec.seal(body + b"\x00")) == "not_msgpack"


def test_a_message_corrupted_in_transit_is_refused_by_its_checksum() -> None:
    good = codec.encode(m.SETPOINT, sample(m.SETPOINT), header())
    assert codec.decode(m.SETPOINT, good, 6)["seq"] == 7
    refused = 0
    for i in range(len(good)):  # every single-byte change, among them seq's and q's bytes
        for flip in (0x01, 0x80, 0xFF):
            bad = good[:i] + bytes([good[i] ^ flip]) + good[i + 1:]
            refused += reason_of(m.SETPOINT, bad, 6) == "bad_checksum"
    assert refused == 3 * len(good)
    assert reason_of(m.SETPOINT, good[:-1], 6) == "bad_checksum"
    assert reason_of(m.SETPOINT, good + b"\x00", 6) == "bad_checksum"
    assert reason_of(m.SETPOINT, good[:4], 6) == "not_msgpack"  # no room for a message


def test_ext_types_are_refused() -> None:
    assert state_reason(state_dict(tick=msgpack.ExtType(5, b"12345678"))) == "ext_type"
    q = [0.0] * 6
    q[3] = msgpack.ExtType(1, b"")  # inside an array
    assert state_reason(state_dict(q=q)) == "ext_type"
    assert reason_of(m.TICK, pack(msgpack.ExtType(42, b"x"))) == "ext_type"
    # the timestamp ext (-1) is decoded by msgpack itself, not by ext_hook: refused too
    assert state_reason(state_dict(tick=msgpack.Timestamp(1, 0))) == "ext_type"
    q[3] = msgpack.Timestamp(1_700_000_000, 5)
    assert state_reason(state_dict(q=q)) == "ext_type"
    assert reason_of(m.TICK, pack(msgpack.Timestamp(0, 0))) == "ext_type"


@pytest.mark.parametrize("obj", [[1, 2], 42, "tick", None, True, 1.5, b"\x81"])
def test_not_a_map(obj: Any) -> None:
    assert reason_of(m.TICK, pack(obj)) == "not_a_map"


def test_duplicate_key() -> None:
    d = valid_dict(m.TICK)  # 7 entries: fixmap 0x87
    body = msgpack.packb(d)[1:]
    seal, raw = codec.seal, msgpack.packb
    dup = bytes([0x88]) + body + raw("tick") + raw(43)
    assert reason_of(m.TICK, seal(dup)) == "duplicate_field"
    # the same in a map16 header
    assert reason_of(m.TICK, seal(b"\xde\x00\x08" + body + raw("seq") + raw(1))) == \
        "duplicate_field"
    assert codec.decode(m.TICK, seal(b"\xde\x00\x07" + body))["tick"] == 42  # map16: fine


@pytest.mark.parametrize("name", [f.name for f in m.CONTROLLER_STATE.all_fields])
def test_missing_field(name: str) -> None:
    d = state_dict()
    del d[name]
    with pytest.raises(ProtocolError) as info:
        codec.decode(m.CONTROLLER_STATE, pack(d), 6)
    assert info.value.reason == "missing_field" and info.value.field == name
    assert f"ControllerState.{name}" in str(info.value)


@pytest.mark.parametrize("key", ["extra", "Tick", "", b"tick"])
def test_unknown_field(key: Any) -> None:
    d: dict[Any, Any] = state_dict()
    d[key] = 1
    assert state_reason(d) == "unknown_field"


@pytest.mark.parametrize(("field", "value"), [
    ("tick", True), ("tick", 1.0), ("tick", "1"), ("tick", None), ("tick", [1]),
    ("seq", 3.0), ("epoch", False), ("controller", b"puma"), ("mode", 1),
    ("q", "0,0,0,0,0,0"), ("q", b"\x00" * 48), ("q", {"a": 1}),
    ("q", [0.0, 0.0, True, 0.0, 0.0, 0.0]), ("q", [0.0, 0.0, "1", 0.0, 0.0, 0.0]),
    ("q", [0.0, 0.0, None, 0.0, 0.0, 0.0]), ("q", [0.0, 0.0, [0.0], 0.0, 0.0, 0.0]),
    ("sender", 5),
])
def test_wrong_type(field: str, value: Any) -> None:
    with pytest.raises(ProtocolError) as info:
        codec.decode(m.CONTROLLER_STATE, pack(state_dict(**{field: value})), 6)
    assert info.value.reason == "wrong_type" and info.value.field == field


def test_bool_int_float_rules() -> None:
    d = valid_dict(m.CONTROLLER_STATUS)
    d["watchdog_ms"] = 20  # an int where a float is expected: accepted, as a float
    out = codec.decode(m.CONTROLLER_STATUS, pack(d), 6)
    assert out["watchdog_ms"] == 20.0 and type(out["watchdog_ms"]) is float
    d["standstill"] = 1  # 1 is not a bool
    assert reason_of(m.CONTROLLER_STATUS, pack(d), 6) == "wrong_type"
    d = valid_dict(m.FILTERED_FORCES)
    d["contact"] = [1, 1, 1.0, 0]  # a float in an int array
    assert reason_of(m.FILTERED_FORCES, pack(d)) == "wrong_type"
    d["contact"] = [1, 1, True, 0]  # a bool in an int array
    assert reason_of(m.FILTERED_FORCES, pack(d)) == "wrong_type"
    d = state_dict(q=[0, 1, 0, 0, 0, 0])  # ints in a float array: accepted
    q = codec.decode(m.CONTROLLER_STATE, pack(d), 6)["q"]
    assert q.dtype == np.float64 and q[1] == 1.0
    # float32 on the wire is a float
    raw = codec.seal(msgpack.packb(state_dict(), use_single_float=True))
    assert codec.decode(m.CONTROLLER_STATE, raw, 6)["q"][1] == pytest.approx(PI / 4, abs=1e-6)


@pytest.mark.parametrize(("schema", "field", "n", "joints"), [
    (m.CONTROLLER_STATE, "q", 5, 6), (m.CONTROLLER_STATE, "q", 7, 6),
    (m.CONTROLLER_STATE, "tau", 0, 6), (m.CONTROLLER_STATE, "q", 6, 3),
    (m.SETPOINT, "qdot", 3, 6), (m.SENSOR_SAMPLE, "tips", 8, None),
    (m.SENSOR_SAMPLE, "saturated", 5, None), (m.JOINT_SETPOINT, "q", 14, None),
    (m.SOLVER_DIAGNOSTICS, "e", 10, None), (m.SOLVER_DIAGNOSTICS, "alpha", 2, None),
])
def test_wrong_size(schema: Schema, field: str, n: int, joints: int | None) -> None:
    d = valid_dict(schema)
    item = d[field][0]
    d[field] = [item] * n
    with pytest.raises(ProtocolError) as info:
        codec.decode(schema, pack(d), joints)
    assert info.value.reason == "wrong_size" and info.value.field == field
    assert f"{n} items" in str(info.value)


def test_joint_count_follows_the_controller() -> None:
    d = valid_dict(m.SETPOINT, "hand_b")  # 3 joints
    assert len(codec.decode(m.SETPOINT, pack(d))["q"]) == 3
    assert reason_of(m.SETPOINT, pack(d), 6) == "wrong_size"  # subscribed to a 6-joint key
    d["controller"] = "hand_a"  # 6 joints, 3 given
    assert reason_of(m.SETPOINT, pack(d)) == "wrong_size"
    d["controller"] = "kuka"
    assert reason_of(m.SETPOINT, pack(d)) == "bad_choice"
    d = valid_dict(m.SOLVER_DIAGNOSTICS)
    d["e"] = []  # a variable-length array may be empty
    assert codec.decode(m.SOLVER_DIAGNOSTICS, pack(d))["e"].shape == (0,)


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
def test_not_finite(bad: float) -> None:
    q = [0.0] * 6
    q[4] = bad
    with pytest.raises(ProtocolError) as info:
        codec.decode(m.CONTROLLER_STATE, pack(state_dict(qdot=q)), 6)
    assert info.value.reason == "not_finite" and "item 4" in str(info.value)
    d = valid_dict(m.CONTROLLER_STATUS)
    d["watchdog_ms"] = bad
    assert reason_of(m.CONTROLLER_STATUS, pack(d)) == "not_finite"
    d = valid_dict(m.SOLVER_DIAGNOSTICS)
    d["lam"] = bad  # no bound is so wide that it lets Inf through
    assert reason_of(m.SOLVER_DIAGNOSTICS, pack(d)) == "not_finite"


@pytest.mark.parametrize(("schema", "field", "value"), [
    (m.CONTROLLER_STATE, "tick", -1), (m.CONTROLLER_STATE, "tick", 2**62 + 1),
    (m.CONTROLLER_STATE, "seq", 2**63), (m.CONTROLLER_STATE, "seq", 2**64 - 1),
    (m.CONTROLLER_STATE, "epoch", -5), (m.CONTROLLER_STATE, "t_ns", -(2**63)),
    (m.CONTROLLER_STATE, "q", [0.0, 0.0, 10.000001, 0.0, 0.0, 0.0]),
    (m.CONTROLLER_STATE, "q", [0.0, 0.0, 0.0, 0.0, 0.0, -11]),
    (m.CONTROLLER_STATE, "tau", [0.0, 0.0, 0.0, 0.0, 0.0, 1e300]),
    (m.SETPOINT, "qdot", [0.0, 0.0, 0.0, 0.0, 0.0, 100.5]),
    (m.CONTROLLER_STATUS, "watchdog_ms", 1000.5), (m.CONTROLLER_STATUS, "watchdog_ms", -0.1),
    (m.SENSOR_SAMPLE, "saturated", [0, 0, 2, 0]), (m.FILTERED_FORCES, "faults", [5, 0, 0, 0]),
    (m.SOLVER_DIAGNOSTICS, "alpha", [1.01, 0.0, 0.0]),
    (m.SOLVER_DIAGNOSTICS, "velocity_scale", 2),
])
def test_out_of_range(schema: Schema, field: str, value: Any) -> None:
    d = valid_dict(schema)
    d[field] = value
    with pytest.raises(ProtocolError) as info:
        codec.decode(schema, pack(d), joints_of(schema))
    assert info.value.reason == "out_of_range" and info.value.field == field


def test_range_bounds_are_inclusive() -> None:
    d = state_dict(q=[-10.0, 10, 0.0, 0.0, 0.0, 0.0], tick=2**62, seq=2**63 - 1, epoch=0)
    out = codec.decode(m.CONTROLLER_STATE, pack(d), 6)
    assert out["seq"] == 2**63 - 1 and out["q"][1] == 10.0


@pytest.mark.parametrize(("schema", "field", "value"), [
    (m.CONTROLLER_STATE, "controller", "kuka"), (m.CONTROLLER_STATE, "mode", "running"),
    (m.CONTROLLER_STATE, "mode", ""), (m.CONTROLLER_STATE, "sender", "s" * 65),
    (m.CONTROLLER_STATUS, "fault", "fire"), (m.CONTROLLER_COMMAND, "command", "RESET"),
    (m.CONTROLLER_COMMAND, "reason", "r" * 201), (m.SYSTEM_STATE, "modes", "m" * 65),
    (m.OPERATOR_COMMAND, "command", "rm -rf"),
])
def test_bad_choice(schema: Schema, field: str, value: str) -> None:
    d = valid_dict(schema)
    d[field] = value
    with pytest.raises(ProtocolError) as info:
        codec.decode(schema, pack(d))
    assert info.value.reason == "bad_choice" and info.value.field == field


def test_bad_version_is_checked_first() -> None:
    assert state_reason(state_dict(v=2)) == "bad_version"
    assert state_reason(state_dict(v=0)) == "bad_version"
    d = state_dict(v=2, extra_v2_field=1)  # a newer version: says so, not "unknown field"
    del d["tick"]
    assert state_reason(d) == "bad_version"
    assert state_reason(state_dict(v=True)) == "wrong_type"
    assert state_reason(state_dict(v=1.0)) == "wrong_type"
    assert state_reason(state_dict(v=None)) == "wrong_type"


def test_payload_types() -> None:
    good = codec.encode(m.TICK, {"tick": 3}, header())
    assert codec.decode(m.TICK, bytearray(good))["tick"] == 3
    assert codec.decode(m.TICK, memoryview(good))["tick"] == 3
    assert reason_of(m.TICK, "not bytes") == "not_bytes"
    assert reason_of(m.TICK, None) == "not_bytes"


def test_error_is_one_typed_value_error() -> None:
    with pytest.raises(ValueError, match=r"Tick\.tick: expected int, got float \(wrong_type\)"):
        codec.decode(m.TICK, pack(dict(valid_dict(m.TICK), tick=1.5)))
    assert set(codec.REASONS) >= {
        "too_large", "not_msgpack", "ext_type", "not_a_map", "missing_field", "unknown_field",
        "wrong_type", "wrong_size", "not_finite", "out_of_range", "bad_choice", "bad_version"}


def test_decode_stats() -> None:
    stats = DecodeStats()
    good = codec.encode(m.TICK, {"tick": 3}, header())
    assert stats.decode(m.TICK, good) is not None
    assert stats.decode(m.TICK, b"\xc1") is None
    assert stats.decode(m.TICK, b"x" * 5000) is None
    assert stats.decode(m.TICK, b"\xc1") is None
    assert stats.accepted == 1 and stats.total_rejected == 3
    assert stats.rejected == {"not_msgpack": 2, "too_large": 1}
    assert stats.last_error is not None and stats.last_error.reason == "not_msgpack"
    assert stats.as_dict() == {"accepted": 1, "not_msgpack": 2, "too_large": 1}


def test_seq_tracker() -> None:
    t = SeqTracker()

    def msg(seq: int, epoch: int = 100, sender: str = "a") -> dict[str, Any]:
        return {"sender": sender, "epoch": epoch, "seq": seq}

    assert t.check(msg(1)) == "ok"
    assert t.check(msg(2)) == "ok"
    assert t.check(msg(2)) == "stale"  # duplicate
    assert t.check(msg(1)) == "stale"  # reordered
    assert t.check(msg(5)) == "ok" and t.lost == 2  # 3 and 4 lost
    assert t.check(msg(1, epoch=200)) == "new_epoch"  # restarted
    assert t.check(msg(9, epoch=100)) == "stale"  # from before the restart
    assert t.check(msg(1, sender="b")) == "ok"  # per sender
    assert t.last("a") == (200, 1) and t.stale == 3


def test_decode_speed() -> None:
    """ControllerState decode well below the budget (30 us median on these machines)."""
    payload = codec.encode(m.CONTROLLER_STATE, sample(m.CONTROLLER_STATE), header())
    runs = []
    for _ in range(7):
        t0 = time.perf_counter()
        for _ in range(1000):
            codec.decode(m.CONTROLLER_STATE, payload, 6)
        runs.append((time.perf_counter() - t0) / 1000)
    assert sorted(runs)[3] < 100e-6  # generous: CI machines are loaded; measured ~15 us


# --------------------------------------------------------------------------------- fuzzing
# Every generated input goes to the decoder of EVERY schema (a message on the wrong key is a
# real case too), with and without `joints`: each hypothesis example is 36 decoder cases.

SETTINGS = dict(derandomize=True, deadline=None, database=None,
                suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large,
                                       HealthCheck.filter_too_much])
# hypothesis examples: 500 byte strings, then per schema 100 msgpack objects and 200 mutated
# messages: 500 + 18 x 300 = 5,900 in all
BYTES_EXAMPLES, MSGPACK_EXAMPLES, MUTATION_EXAMPLES = 500, 100, 200

ints = st.integers(min_value=-(2**63), max_value=2**64 - 1)
floats = st.floats(allow_nan=True, allow_infinity=True) | st.sampled_from(
    [math.nan, math.inf, -math.inf, 1e308, -1e308, 5e-324, 0.0, -0.0, 10.0, 1e6])
exts = st.builds(msgpack.ExtType, st.integers(0, 127), st.binary(max_size=8)) | st.builds(
    msgpack.Timestamp, st.integers(0, 2**32 - 1), st.integers(0, 999_999_999))
leaves = (st.none() | st.booleans() | ints | floats | st.text(max_size=20)
          | st.binary(max_size=20) | exts)
values = st.recursive(
    leaves, lambda children: st.lists(children, max_size=8)
    | st.dictionaries(st.text(max_size=8), children, max_size=5), max_leaves=8)


def check_decode(schema: Schema, payload: bytes, joints: int | None) -> str:
    """decode either returns a valid message or raises ProtocolError: never anything else;
    structs.decode (msgspec) accepts exactly what it accepts, with the same values."""
    fast = structs.decode(schema, payload, joints)
    try:
        out = codec.checked_decode(schema, payload, joints)
    except ProtocolError as e:
        assert e.reason in codec.REASONS
        assert e.schema == schema.name
        assert fast is None, (e.reason, fast)
        with pytest.raises(ProtocolError) as again:
            codec.decode(schema, payload, joints)
        assert (again.value.reason, again.value.field) == (e.reason, e.field)
        return e.reason
    assert fast is not None
    for f in schema.all_fields:
        np.testing.assert_array_equal(np.asarray(getattr(fast, f.name)), out[f.name])
    viewed = codec.decode(schema, payload, joints)  # msgspec's path: the same dict
    assert list(viewed) == list(out)
    for name, x in out.items():
        assert type(viewed[name]) is type(x), name
        np.testing.assert_array_equal(viewed[name], x)
        if isinstance(x, np.ndarray):
            assert viewed[name].dtype == x.dtype, name
    assert set(out) == {f.name for f in schema.all_fields}
    for f in schema.all_fields:
        x = out[f.name]
        if f.kind in ("floats", "ints"):
            assert isinstance(x, np.ndarray) and x.ndim == 1
            assert np.all(np.isfinite(x))
    # what was accepted encodes again, and decodes to the same
    h = Header(out["sender"], out["epoch"], out["seq"], out["t_ns"], out["origin_ns"])
    own = {f.name: out[f.name] for f in schema.fields}
    again = codec.decode(schema, codec.encode(schema, own, h, joints=joints), joints)
    for f in schema.all_fields:
        np.testing.assert_array_equal(again[f.name], out[f.name])
    return "ok"


def check_every_decoder(payload: bytes) -> int:
    """The payload through every schema's decoder (with and without `joints`)."""
    for schema in m.ALL:
        check_decode(schema, payload, joints_of(schema))
        check_decode(schema, payload, None)
    return 2 * len(m.ALL)


big_bytes = st.tuples(st.binary(min_size=1, max_size=64), st.integers(64, 300)).map(
    lambda t: t[0] * t[1])  # up to 19 kB: beyond every max_bytes, cheap to draw


def test_fuzz_arbitrary_bytes() -> None:
    """One test for every schema: arbitrary bytes do not depend on the schema, and with
    derandomize a test per schema (the same source) would draw the same 500 inputs again."""
    examples = 0

    @settings(max_examples=BYTES_EXAMPLES, **SETTINGS)
    @given(st.binary(max_size=300) | big_bytes)
    def run(payload: bytes) -> None:
        nonlocal examples
        examples += 1
        check_every_decoder(payload)

    run()
    assert examples >= BYTES_EXAMPLES


@pytest.mark.parametrize("schema", m.ALL, ids=SCHEMA_IDS)
def test_fuzz_arbitrary_msgpack(schema: Schema) -> None:
    examples = 0
    names = [f.name for f in schema.all_fields]
    top = values | st.dictionaries(st.sampled_from(names) | st.text(max_size=6), values,
                                   max_size=len(names) + 2)

    @settings(max_examples=MSGPACK_EXAMPLES, **SETTINGS)
    @given(top)
    def run(obj: Any) -> None:
        nonlocal examples
        examples += 1
        payload = pack(obj)
        check_decode(schema, payload, joints_of(schema))
        check_every_decoder(payload)

    run()
    assert examples >= MSGPACK_EXAMPLES


MUTATIONS = ("drop", "add", "retype", "nonfinite", "resize", "range", "ext", "bytes")


@st.composite
def mutated(draw: st.DrawFn, schema: Schema) -> tuple[bytes, str | None]:
    """A valid message with 1-3 mutations; the expected reason when it is certain."""
    controller = draw(st.sampled_from(m.CONTROLLERS))
    d = valid_dict(schema, controller)
    names = [f.name for f in schema.all_fields]
    by_name = {f.name: f for f in schema.all_fields}
    count = draw(st.integers(1, 3))
    expected: str | None = None
    raw: bytes | None = None
    for _ in range(count):
        op = draw(st.sampled_from(MUTATIONS))
        name = draw(st.sampled_from(names))
        f = by_name[name]
        arrays = [n for n in names if by_name[n].kind in ("floats", "ints") and d.get(n)]
        expected = None
        if op == "drop":
            d.pop(name, None)
            expected = "missing_field"
        elif op == "add":
            key = draw(st.text(min_size=1, max_size=10).filter(lambda k: k not in names))
            d[key] = draw(st.integers(0, 9) | st.text(max_size=4))
            expected = "unknown_field"
        elif op == "retype":
            d[name] = draw(values)
        elif op == "nonfinite" and arrays:
            a = draw(st.sampled_from(arrays))
            lst = list(d[a])
            lst[draw(st.integers(0, len(lst) - 1))] = draw(
                st.sampled_from([math.nan, math.inf, -math.inf]))
            d[a] = lst
            expected = "not_finite" if by_name[a].kind == "floats" else "wrong_type"
        elif op == "resize" and arrays:
            a = draw(st.sampled_from(arrays))
            lst = list(d[a])
            d[a] = lst[:-1] if draw(st.booleans()) else [*lst, lst[0]]
            expected = "wrong_size" if by_name[a].size is not None else None
        elif op == "range" and f.kind in ("int", "float") and name != "v":
            if f.kind == "float":
                lo = -1e300 if f.lo is None else f.lo
                hi = 1e300 if f.hi is None else f.hi
                d[name] = draw(st.sampled_from([hi * 1.01 + 1, lo * 1.01 - 1, 1e308, -1e308]))
            else:
                lo = -(2**63) if f.lo is None else int(f.lo)
                hi = 2**64 - 1 if f.hi is None else int(f.hi)
                d[name] = draw(st.sampled_from([min(hi + 1, 2**64 - 1), max(lo - 1, -(2**63)),
                                                2**64 - 1]))
        elif op == "ext":
            ext = draw(exts)
            if arrays and draw(st.booleans()):
                a = draw(st.sampled_from(arrays))
                lst = list(d[a])
                lst[0] = ext
                d[a] = lst
            else:
                d[name] = ext
            expected = "ext_type"
        elif op == "bytes":  # bytes-level: truncate, flip a byte, append
            raw = pack(d)
            i = draw(st.integers(0, len(raw) - 1))
            how = draw(st.sampled_from(("truncate", "flip", "append")))
            if how == "truncate":
                raw = raw[:i]
                expected = "not_msgpack" if i <= codec.CHECKSUM_BYTES else "bad_checksum"
            elif how == "flip":
                raw = raw[:i] + bytes([raw[i] ^ draw(st.integers(1, 255))]) + raw[i + 1:]
                expected = "bad_checksum"
            else:
                raw = raw + draw(st.binary(min_size=1, max_size=8))
                expected = "bad_checksum"
            break
    payload = raw if raw is not None else pack(d)
    return payload, (expected if count == 1 else None)


@pytest.mark.parametrize("schema", m.ALL, ids=SCHEMA_IDS)
def test_fuzz_mutated_messages(schema: Schema) -> None:
    examples = 0
    seen: set[str] = set()

    @settings(max_examples=MUTATION_EXAMPLES, **SETTINGS)
    @given(st.data())
    def run(data: st.DataObject) -> None:
        nonlocal examples
        examples += 1
        payload, expected = data.draw(mutated(schema))
        reason = check_decode(schema, payload, None)  # length from the message's controller
        seen.add(reason)
        if expected is not None:
            assert reason == expected, (reason, expected)
        check_every_decoder(payload)

    run()
    assert examples >= MUTATION_EXAMPLES
    assert len(seen) >= 4, seen  # the mutations reach many different checks


def test_fuzz_case_count() -> None:
    """The fuzz tests above run 5,900 hypothesis examples, each of them through all
    36 decoder cases (212,400 decodes)."""
    assert BYTES_EXAMPLES + len(m.ALL) * (MSGPACK_EXAMPLES + MUTATION_EXAMPLES) >= 5_900
    assert HEADER[0].name == "v"
