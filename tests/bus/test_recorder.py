"""`handarm record` as a black box: a real router and recorder process, a client publishing.

The client publishes known messages (2000 ControllerStates, SensorSamples with a gap of 5, a
duplicate and a payload that is not msgpack, one ControllerState holding a NaN), SIGTERMs the
recorder and reads the MCAP file back with mcap's own reader: exactly what was published,
in order, as strict JSON with a JSON Schema per channel, and the counts of the recorder.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import subprocess
import sys
import time
import uuid
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import msgpack
import numpy as np
import pytest
import zenoh
from mcap.reader import make_reader
from mcap.writer import Writer

from handarm.deploy.faults import judge
from handarm.deploy.record import reader
from handarm.deploy.record import recorder as recorder_mod
from handarm.deploy.system.processes import Process
from handarm.protocol import codec, keys, session
from handarm.protocol import messages as msg
from handarm.protocol.jsonschema import json_schema
from handarm.runtime.net import free_port

START_TIMEOUT_S = 30.0
SETTLE_S = 1.0  # after the last put, for the recorder to receive it (it takes ~0.1 s)
# Between two puts: about the system's own rate (2,000 messages/s). Sent as fast as Python
# can, the burst fills the router's queue toward the recorder, an observer, which the router
# drops toward rather than wait (docs/decisions.md, "Observers never hold the bus").
PACE_S = 0.0005
STATE = keys.CTRL_STATE
SENSORS = keys.SENSORS_RAW
N_STATES = 2000
GAP = 5
NOT_MSGPACK = b"\xc1 is never valid msgpack"


@dataclasses.dataclass
class Recorder:
    deployment: str
    out: Path
    process: Process


@pytest.fixture
def recorder(router: str, tmp_path: Path) -> Iterator[Recorder]:
    """A `handarm record` process on a fresh deployment, recording into tmp_path."""
    deployment = f"rec{os.getpid() % 10000}-{uuid.uuid4().hex[:6]}"
    out = tmp_path / "run.mcap"
    proc = Process(["record", "--out", str(out), "--connect", router, "--set",
                    f"bus.deployment={deployment}"], tmp_path / "recorder.log")
    try:
        yield Recorder(deployment, out, proc)
    finally:
        proc.stop()


def wait_token(zs: zenoh.Session, rec: Recorder) -> None:
    """Until the recorder's proc/recorder/alive token is seen: its subscriptions exist."""
    token = keys.key(rec.deployment, keys.PROC_ALIVE, role="recorder")
    assert session.wait_token(zs, token, START_TIMEOUT_S, rec.process.alive), \
        "no recorder token\n" + rec.process.log_tail()


def publisher(zs: zenoh.Session, stream: keys.Stream, key_expr: str) -> zenoh.Publisher:
    """The stream's QoS but congestion BLOCK: the test counts on every message arriving."""
    qos = dataclasses.replace(stream.qos, congestion="BLOCK")
    return session.declare_publisher(zs, dataclasses.replace(stream, qos=qos), key_expr)


def state_fields(controller: str, i: int) -> dict[str, Any]:
    n = msg.CONTROLLER_JOINTS[controller]
    q = np.sin(np.arange(n) + i * 1e-3)
    return {"controller": controller, "tick": i, "mode": "RUNNING", "q": q, "qdot": q / 3,
            "q_cmd": q, "tau": q * 7, "setpoint_seq": i, "setpoint_origin_ns": 10**12 + i,
            "setpoint_rx_ns": 10**12 + i}


def sensor_fields(i: int) -> dict[str, Any]:
    return {"tick": i, "period_ticks": 1, "sample": i, "samples": 1,
            "tips": np.linspace(-1.0, 1.0, 9) * i, "palm": [0.0, 0.5, i],
            "saturated": [0, 0, 0, 1]}


def strict_json(data: bytes) -> Any:
    """json.loads that refuses NaN/Infinity tokens (not JSON: a browser's JSON.parse fails)."""
    def refuse(token: str) -> None:
        raise ValueError(f"{token} is not JSON")
    return json.loads(data, parse_constant=refuse)


def test_records_what_was_published_with_counts(router: str, recorder: Recorder) -> None:
    d = recorder.deployment
    state_key, hand_b_key = keys.key(d, STATE, "puma"), keys.key(d, STATE, "hand_b")
    sensors_key = keys.key(d, SENSORS)
    sent: dict[str, list[bytes]] = {state_key: [], sensors_key: [], hand_b_key: []}
    t0 = time.time_ns()
    with session.open_session(session.make_config("client", [router])) as zs:
        wait_token(zs, recorder)
        pubs = {k: publisher(zs, SENSORS if k == sensors_key else STATE, k) for k in sent}

        def put(key: str, payload: bytes) -> None:
            pubs[key].put(payload)
            sent[key].append(payload)
            time.sleep(PACE_S)

        states = codec.Encoder(msg.CONTROLLER_STATE, "emulator/puma", joints=6, validate=True)
        sensors = codec.Encoder(msg.SENSOR_SAMPLE, "emulator", validate=True)
        for i in range(1, N_STATES + 1):
            put(state_key, states.encode(state_fields("puma", i)))
            if i <= 200:
                if i == 101:
                    sensors.seq += GAP  # seq 101..105 never sent
                put(sensors_key, sensors.encode(sensor_fields(i)))
        put(sensors_key, sent[sensors_key][-1])  # a duplicate: stale
        pubs[sensors_key].put(NOT_MSGPACK)  # undecodable: counted, never written
        nan = state_fields("hand_b", 1)
        nan["q"] = [math.nan, 0.0, 0.0]
        put(hand_b_key, codec.Encoder(msg.CONTROLLER_STATE, "emulator/hand_b").encode(nan))
        time.sleep(SETTLE_S)
    assert recorder.process.stop() == 0, recorder.process.log_tail()
    t1 = time.time_ns()
    log = recorder.process.log_tail()
    assert "stopping" in log and "Traceback" not in log, log

    # mcap's reader: one json channel per key, each with its schema's JSON Schema
    with open(recorder.out, "rb") as f:
        mcap_file = make_reader(f)
        summary = mcap_file.get_summary()
        assert summary is not None and summary.statistics is not None
        assert {c.topic for c in summary.channels.values()} == set(sent)
        for c in summary.channels.values():
            schema = summary.schemas[c.schema_id]
            assert (c.message_encoding, schema.encoding) == ("json", "jsonschema")
            stream = SENSORS if c.topic == sensors_key else STATE
            assert stream.schema is not None and schema.name == stream.schema.name
            assert json.loads(schema.data) == json_schema(stream.schema)
        got: dict[str, list[dict[str, Any]]] = {k: [] for k in sent}
        for _, channel, m in mcap_file.iter_messages(log_time_order=False):
            data = strict_json(m.data) if channel.topic != hand_b_key else json.loads(m.data)
            got[channel.topic].append(data)
            assert m.log_time == m.publish_time and t0 <= m.log_time <= t1
            assert m.sequence == data["seq"]
        assert summary.statistics.message_count == sum(len(v) for v in sent.values()) == 2202

    # exactly what was published, in order: the JSON of each msgpack map
    assert {k: len(v) for k, v in got.items()} == {state_key: 2000, sensors_key: 201,
                                                    hand_b_key: 1}
    for k in (state_key, sensors_key):
        assert got[k] == [msgpack.unpackb(codec.unseal(p)) for p in sent[k]], k
    assert [m["seq"] for m in got[state_key]] == list(range(1, N_STATES + 1))
    assert [m["seq"] for m in got[sensors_key]] == [*range(1, 101), *range(106, 206), 205]
    assert got[hand_b_key][0]["q"] == ["NaN", 0.0, 0.0]  # the wire's NaN, as strict JSON
    strict_json(json.dumps(got[hand_b_key][0]).encode())

    # the counts: in the file's metadata and the sidecar, the same
    stats = reader.stats(recorder.out)
    assert json.loads((recorder.out.parent / "run.mcap.json").read_text()) == stats
    assert stats["deployment"] == d
    wire = {k: sum(len(p) for p in v) for k, v in sent.items()}  # what was written, as sent
    assert stats["totals"] == {"messages": 2202, "bytes": sum(wire.values()),
                               "sequence_gaps": GAP, "stale": 1, "new_epochs": 0,
                               "undecodable": 1, "invalid": 1, "overflowed": 0, "unwritten": 0}
    ch = stats["channels"]
    assert {k: c["bytes"] for k, c in ch.items()} == wire
    assert (ch[sensors_key]["messages"], ch[sensors_key]["undecodable"]) == (201, 1)
    assert ch[sensors_key]["senders"] == {"emulator": {
        "messages": 201, "sequence_gaps": GAP, "stale": 1, "new_epochs": 0}}
    assert ch[state_key]["sequence_gaps"] == ch[state_key]["invalid"] == 0
    assert ch[hand_b_key]["invalid_reasons"] == {"not_finite": 1}

    # the reading helper gives the same messages
    read = list(reader.messages(recorder.out))
    assert [(t, m) for t, _, m in read if t == state_key] == [(state_key, m)
                                                               for m in got[state_key]]


def test_a_recording_cut_short_has_no_stats(router: str, recorder: Recorder,
                                            tmp_path: Path) -> None:
    with session.open_session(session.make_config("client", [router])) as zs:
        wait_token(zs, recorder)
    assert recorder.process.stop() == 0, recorder.process.log_tail()
    assert reader.stats(recorder.out)["totals"]["messages"] == 0
    cut = tmp_path / "cut.mcap"
    data = recorder.out.read_bytes()
    cut.write_bytes(data[: len(data) // 2])
    with pytest.raises(ValueError, match="cut short"):
        reader.stats(cut)
    assert list(reader.messages(recorder.out)) == []


def handarm(*args: str, cwd: Path) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "handarm.cli", *args], capture_output=True,
                          text=True, cwd=cwd, timeout=60)


def test_bad_out_and_unreachable_router_are_one_line_errors(tmp_path: Path) -> None:
    (tmp_path / "old.mcap").write_bytes(b"keep me")
    for out, words in (("missing/run.mcap", "does not exist"), ("old.mcap", "already exists"),
                       ("run.json", "must end in .mcap")):
        proc = handarm("record", "--out", out, cwd=tmp_path)
        lines = proc.stderr.strip().splitlines()
        assert proc.returncode == 2 and len(lines) == 1, proc.stderr
        assert lines[0].startswith("handarm: error: --out") and words in lines[0], lines[0]
    assert (tmp_path / "old.mcap").read_bytes() == b"keep me"
    proc = handarm("record", "--out", "run.mcap", "--connect",
                   f"tcp/127.0.0.1:{free_port()}", cwd=tmp_path)
    assert proc.returncode == 2 and "cannot open the zenoh session" in proc.stderr
    assert sorted(p.name for p in tmp_path.iterdir()) == ["old.mcap"]  # nothing created


def test_a_full_queue_drops_its_oldest_and_each_drop_is_a_gap_the_judge_counts(
        router: str, tmp_path: Path) -> None:
    """The Recorder in this process, on a real session: 50 written, then 300 received while
    the writer is stopped into a queue of 100. The oldest 200 are dropped and counted; what is
    written goes on to the newest, so the drop is a gap between written messages."""
    d = f"ovf{os.getpid() % 10000}-{uuid.uuid4().hex[:6]}"
    key = keys.key(d, STATE, "puma")
    states = codec.Encoder(msg.CONTROLLER_STATE, "emulator/puma", joints=6)
    path = tmp_path / "recording.mcap"
    with open(path, "wb") as f, \
            session.open_session(session.make_config("client", [router])) as zs:
        writer = Writer(f)
        writer.start()
        rec = recorder_mod.Recorder(d, writer, max_queue=100)
        subs = [zs.declare_subscriber(k, zenoh.handlers.FifoChannel(1000))
                for k, _ in rec.key_expressions()]
        pub = publisher(zs, STATE, key)
        time.sleep(0.2)  # the subscriptions reach the router

        def send_and_pull(first: int, n: int) -> None:
            pulled, end = 0, time.monotonic() + START_TIMEOUT_S
            for i in range(first, first + n):
                pub.put(states.encode(state_fields("puma", i), t_ns=10**9 + i))
            while pulled < n:
                assert time.monotonic() < end, f"{pulled} of {n} received"
                pulled += rec.pull(subs)
                time.sleep(0.01)

        send_and_pull(1, 50)
        assert rec.drain() == 50 and rec.overflowed == 0
        send_and_pull(51, 300)
        assert (rec.overflowed, len(rec.queue)) == (200, 100)
        assert rec.drain() == 100
        for sub in subs:
            sub.undeclare()
        writer.add_metadata(reader.METADATA, reader.to_metadata(rec.stats()))
        writer.finish()
    totals = reader.stats(path)["totals"]
    assert (totals["messages"], totals["overflowed"], totals["sequence_gaps"]) == (150, 200, 200)
    seqs = [m["seq"] for _, _, m in reader.messages(path)]
    assert seqs == list(range(1, 51)) + list(range(251, 351))
    mark = judge.Mark("no fault", "nothing", 10**9, 10**9, 2 * 10**9)
    (tmp_path / "marks.json").write_text(json.dumps({
        "config": None, "overrides": [], "unexpected": [],
        "marks": [dataclasses.asdict(mark)]}))
    no_fault, _between = judge.judge_run(tmp_path)
    assert no_fault.messages_lost == 200
