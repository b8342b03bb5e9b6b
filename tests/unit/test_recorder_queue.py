"""The recorder's queue at a stop (deploy/record/recorder.py): written for a bounded time, the rest
counted, the file always finished."""

from __future__ import annotations

import dataclasses
import io
import json
from pathlib import Path

from mcap.reader import make_reader
from mcap.writer import Writer

from handarm.deploy.faults import judge
from handarm.deploy.record import reader, recorder
from handarm.protocol import codec, keys
from handarm.protocol import messages as msg

DEPLOYMENT = "unit"


def queued(n: int, out: io.BytesIO | None = None) -> recorder.Recorder:
    rec = recorder.Recorder(DEPLOYMENT, Writer(out or io.BytesIO()))
    rec.writer.start()
    key = keys.key(DEPLOYMENT, keys.PROC_HEARTBEAT, role="kinematics")
    enc = codec.Encoder(msg.HEARTBEAT, "kinematics")
    rec.queue.extend((key, enc.encode({"period_ms": 50.0}), 10**9 + i) for i in range(n))
    return rec


def test_what_is_not_written_in_time_is_counted_unwritten() -> None:
    rec = queued(recorder.BATCH + 10)
    assert rec.drain_for(0.0) == 10  # one batch is always written
    stats = rec.stats()
    assert (stats["totals"]["messages"], stats["totals"]["unwritten"]) == (recorder.BATCH, 10)
    assert not rec.queue


def test_a_queue_written_in_time_loses_nothing_and_the_file_reads_back() -> None:
    out = io.BytesIO()
    rec = queued(3 * recorder.BATCH, out)
    assert rec.drain_for(60.0) == 0
    rec.writer.finish()
    assert rec.stats()["totals"]["unwritten"] == 0
    seqs = [m.sequence for _, _, m in make_reader(io.BytesIO(out.getvalue())).iter_messages()]
    assert seqs == list(range(1, 3 * recorder.BATCH + 1))


def test_the_judge_counts_the_unwritten_as_lost_in_the_last_window(tmp_path: Path) -> None:
    with open(tmp_path / "recording.mcap", "wb") as f:
        writer = Writer(f)
        rec = recorder.Recorder(DEPLOYMENT, writer)
        writer.start()
        key = keys.key(DEPLOYMENT, keys.PROC_HEARTBEAT, role="kinematics")
        enc = codec.Encoder(msg.HEARTBEAT, "kinematics")
        rec.queue.extend((key, enc.encode({"period_ms": 50.0}, t_ns=10**9 + i), 10**9 + i)
                         for i in range(recorder.BATCH + 7))
        assert rec.drain_for(0.0) == 7
        writer.add_metadata(reader.METADATA, reader.to_metadata(rec.stats()))
        writer.finish()
    marks = [judge.Mark("first", "nothing", 0, 0, 10**9 + 10),
             judge.Mark("no fault", "nothing", 10**9 + 10, 10**9 + 10, 2 * 10**9)]
    (tmp_path / "marks.json").write_text(json.dumps({
        "config": None, "overrides": [], "unexpected": [],
        "marks": [dataclasses.asdict(m) for m in marks]}))
    first, last, between = judge.judge_run(tmp_path)
    assert (first.messages_lost, last.messages_lost, between.messages_lost) == (0, 7, 0)
    assert last.detail.startswith("the recorder's last 7 messages not written")
