"""`handarm record`: every message on the system's keys into an MCAP file that Foxglove plots.

Reception is a FIFO channel per subscription (no Python callback on zenoh's side); the main loop
moves what they hold into a queue (key, payload bytes, wall-clock ns of that move: the receive
time, to the writer's polling) and drains the queue: it finds the key's row of the key table,
decodes the message into its msgspec Struct (protocol/structs.py: what the codec accepts,
checked in C) and writes its compact JSON on the key's channel (message encoding json, schema
encoding jsonschema: Foxglove does not decode msgpack), with log
and publish time = receive time and sequence = the header's seq (modulo 2^32: MCAP's field is
32 bits). It records what was on the wire: a map the codec refuses is written and counted
`invalid` (with the codec's reason); a payload that is not a msgpack map is counted
`undecodable` and not written. Per channel and per sender it counts sequence gaps,
stale/duplicate and new-epoch messages
(`codec.SeqTracker`). Beside them, the writer adds the robot's 3D scene (scene.py: Foxglove's
frame transforms and scene entities, from the system states, forces, diagnostics and tasks it
writes) on channels of their own, at `record.scene_hz`: its work is the writer's, never the
reception's (docs/measurements.md, "CPU per process"). On every exit path it drains what is
queued, writes the counts (metadata
record `reader.METADATA` and the sidecar FILE.mcap.json), finishes the file (summary and
indexes) and closes the session.
"""

from __future__ import annotations

import argparse
import collections
import contextlib
import dataclasses
import json
import logging
import math
import os
import re
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Any

import msgpack
import msgspec
import zenoh
from mcap.writer import CompressionType, Writer

from handarm import config
from handarm.config import add_config_options
from handarm.protocol import codec, keys, session, structs
from handarm.protocol import messages as msg
from handarm.protocol.jsonschema import json_schema
from handarm.protocol.schema import Schema
from handarm.runtime import log, realtime
from handarm.runtime.signals import StopFlag

from . import reader
from .scene import CHANNELS as SCENE_CHANNELS
from .scene import Scene, SceneMessage
from .scene import from_config as scene_from_config
from .scene import json_schema as scene_json_schema
from .scene import topic as scene_topic

ROLE = "recorder"
# zstd (mcap's default): about half lz4's file for about 1 % of a core at the system's rate
COMPRESSION = CompressionType.ZSTD
BATCH = 4096  # messages written between two looks at the stop flag
# At a stop, what is still queued is written for at most this long, the rest counted
# `unwritten`, and the file finished: a writer far behind is never killed mid-file. Well under
# the launch's stop timeout (launch.STOP_TIMEOUT_S, 60 s).
DRAIN_AT_STOP_S = 20.0
# While the writer is behind, the queue holds at most this many messages (~400 B each: ~0.2 GB,
# ~80 s of the system's rate); beyond, the oldest are dropped and counted `overflowed`. Dropped
# from the old end, the recording goes on to the newest, so each drop is also a sequence gap
# between written messages (the judge's `messages_lost`).
MAX_QUEUE = 500_000
OVERFLOW_LOG_S = 5.0  # at most one warning this often while the queue overflows
# What a subscription holds for the writer: a channel, not a Python callback (less Python on
# zenoh's receive path; the channels fill in Rust, whatever the writer's Python does).
CHANNEL = 1 << 17
# Scheduling, set once the session and its subscriptions exist: reception below the loops
# (zenoh's threads at SCHED_FIFO CAPTURE_PRIORITY when the loops run above it), writer at
# normal scheduling with the launch's nice: the recorder never takes a loop's CPU, and takes
# all of it from normal tasks. With the loops at normal scheduling the whole recorder stays
# there and the writer drops to WRITER_NICE, to yield to them (docs/decisions.md).
CAPTURE_PRIORITY = 1
WRITER_NICE = 5
_U32 = 0xFFFFFFFF
_json = json.JSONEncoder(separators=(",", ":"), allow_nan=False, check_circular=False).encode
_json_struct = msgspec.json.Encoder().encode


@dataclass
class _Sender:
    messages: int = 0
    sequence_gaps: int = 0
    stale: int = 0
    new_epochs: int = 0


@dataclass
class _Channel:
    """One concrete key: its stream's schema, its MCAP channel (0: not registered yet), counts."""

    schema: Schema
    joints: int | None  # per-controller arrays: the key's controller's joint count
    channel_id: int = 0
    messages: int = 0
    bytes: int = 0  # on the wire, of the messages written
    undecodable: int = 0
    tracker: codec.SeqTracker = field(default_factory=codec.SeqTracker)
    decoded: codec.DecodeStats = field(default_factory=codec.DecodeStats)
    new_epochs: int = 0
    senders: dict[str, _Sender] = field(default_factory=dict)
    scene_input: Callable[[Any, int], None] | None = None  # what the scene takes from it

    def stats(self) -> dict[str, Any]:
        return {"schema": self.schema.name, "messages": self.messages, "bytes": self.bytes,
                "undecodable": self.undecodable, "invalid": self.decoded.total_rejected,
                "invalid_reasons": dict(sorted(self.decoded.rejected.items())),
                "sequence_gaps": self.tracker.lost, "stale": self.tracker.stale,
                "new_epochs": self.new_epochs,
                "senders": {s: dataclasses.asdict(c) for s, c in sorted(self.senders.items())}}


def _pattern(key_expr: str) -> re.Pattern[str]:
    """A regex of a key expression whose `*` is one path segment (keys.wildcard's)."""
    return re.compile("/".join("[^/]+" if part == "*" else re.escape(part)
                               for part in key_expr.split("/")) + r"\Z")


def _jsonable(x: Any) -> Any:
    """What the wire carried, made JSON: non-finite floats as the strings "NaN", "Infinity",
    "-Infinity", bytes as hex, ext types as their repr, map keys as strings. Only for maps the
    fast path refuses (the codec refuses all of these)."""
    if isinstance(x, dict):
        return {k if isinstance(k, str) else repr(k): _jsonable(v) for k, v in x.items()}
    if isinstance(x, list):
        return [_jsonable(v) for v in x]
    if isinstance(x, float) and not math.isfinite(x):
        return "NaN" if x != x else ("Infinity" if x > 0 else "-Infinity")
    if isinstance(x, bytes):
        return x.hex()
    if isinstance(x, msgpack.ExtType | msgpack.Timestamp):
        return repr(x)
    return x


class Recorder:
    """Queues what the subscriptions receive; `drain` writes it to the MCAP writer."""

    def __init__(self, deployment: str, writer: Writer, max_queue: int = MAX_QUEUE,
                 scene: Scene | None = None) -> None:
        self.deployment = deployment
        self.writer = writer
        self.queue: collections.deque[tuple[str, bytes, int]] = collections.deque(
            maxlen=max_queue)
        self.max_backlog = 0
        self.overflowed = 0  # dropped from the full queue's old end
        self.unwritten = 0  # queued at the stop, not written within DRAIN_AT_STOP_S
        self._streams = [(_pattern(k), s) for k, s in self.key_expressions()]
        self._channels: dict[str, _Channel] = {}
        self._schema_ids: dict[str, int] = {}
        self.scene = scene
        self._scene_channels: dict[str, list[int]] = {}  # name -> [channel id, messages, bytes]
        self._scene_inputs: dict[str, Callable[[Any, int], None]] = {} if scene is None else {
            msg.SYSTEM_STATE.name: self._scene_state,
            msg.FILTERED_FORCES.name: lambda m, _: scene.forces(m.tips),
            msg.SOLVER_DIAGNOSTICS.name: lambda m, _: scene.diag(m.task, m.x_d),
            msg.OPERATOR_COMMAND.name: lambda m, _: scene.command(m.command, m.argument)}

    def key_expressions(self) -> list[tuple[str, keys.Stream]]:
        """(key expression, stream) of every message stream the recorder subscribes to."""
        by_expr = {keys.wildcard(self.deployment, s): s for s in keys.STREAMS}
        return [(k, by_expr[k]) for k in keys.subscriptions(self.deployment, ROLE)
                if by_expr[k].schema is not None]  # tokens carry no messages

    def pull(self, subs: list[zenoh.Subscriber[Any]]) -> int:
        """Move what the subscriptions' channels hold into the queue (a full one drops its
        oldest: `overflowed`); returns how many were moved."""
        n, now, q = 0, time.time_ns(), self.queue
        before = len(q)
        for sub in subs:
            while (sample := sub.try_recv()) is not None:
                q.append((str(sample.key_expr), sample.payload.to_bytes(), now))
                n += 1
        self.overflowed += before + n - len(q)
        return n

    def drain(self) -> int:
        """Write up to BATCH queued messages; returns how many."""
        q = self.queue
        n = min(len(q), BATCH)
        self.max_backlog = max(self.max_backlog, len(q))
        for _ in range(n):
            self._record(*q.popleft())
        return n

    def drain_for(self, seconds: float) -> int:
        """Write what is queued for at most `seconds`; the rest is dropped and counted
        `unwritten`. Returns how many were dropped."""
        end = time.monotonic() + seconds
        while self.drain() and time.monotonic() < end:
            pass
        dropped = len(self.queue)
        self.unwritten += dropped
        self.queue.clear()
        return dropped

    def _channel(self, key: str) -> _Channel:
        for pattern, stream in self._streams:
            if pattern.match(key):
                assert stream.schema is not None  # key_expressions leaves tokens out
                # handarm/<deployment>/ctrl/<controller>/...: the deployment is one segment
                controller = key.split("/")[3] if stream.per_controller else None
                return _Channel(stream.schema, msg.CONTROLLER_JOINTS.get(controller or ""),
                                scene_input=self._scene_inputs.get(stream.schema.name))
        raise KeyError(f"{key}: received, but matches no subscribed key of the table")

    def _register(self, key: str, ch: _Channel) -> None:
        """The key's MCAP channel (and its schema's, once per schema), at its first message."""
        schema_id = self._schema_ids.get(ch.schema.name)
        if schema_id is None:
            schema_id = self.writer.register_schema(
                ch.schema.name, "jsonschema", json.dumps(json_schema(ch.schema)).encode())
            self._schema_ids[ch.schema.name] = schema_id
        ch.channel_id = self.writer.register_channel(key, "json", schema_id)

    def _record(self, key: str, payload: bytes, t_ns: int) -> None:
        ch = self._channels.get(key)
        if ch is None:
            ch = self._channels[key] = self._channel(key)
        fast = structs.decode(ch.schema, payload, ch.joints)
        if fast is not None:  # valid: msgspec checked it as the codec would, and writes JSON
            ch.decoded.accepted += 1
            data = _json_struct(fast)
            seq = fast.seq
            self._track(ch, fast.sender, fast.epoch, seq)
        else:  # refused: the codec says why; written anyway, as the wire carried it
            try:
                codec.decode(ch.schema, payload, ch.joints)
            except codec.ProtocolError as error:
                try:
                    obj = msgpack.unpackb(codec.unseal(payload), raw=False,
                                          strict_map_key=False)
                except Exception:  # any malformed input: truncated, extra data, bad utf-8
                    obj = None
                if type(obj) is not dict:
                    ch.undecodable += 1
                    return
                ch.decoded.record(error)  # `invalid`
            else:
                raise AssertionError(f"{key}: msgspec refused what the codec accepts")
            data = _json(_jsonable(obj)).encode()
            sender, epoch, seq = obj.get("sender"), obj.get("epoch"), obj.get("seq")
            if type(sender) is str and type(epoch) is int and type(seq) is int:
                self._track(ch, sender, epoch, seq)
            else:
                seq = 0
        if not ch.channel_id:
            self._register(key, ch)
        ch.messages += 1
        ch.bytes += len(payload)
        self.writer.add_message(ch.channel_id, t_ns, data, t_ns, seq & _U32)
        if fast is not None and ch.scene_input is not None:
            ch.scene_input(fast, t_ns)

    def _scene_state(self, state: Any, t_ns: int) -> None:
        assert self.scene is not None
        for m in self.scene.state(state.q, state.t_ns, t_ns, state.seq):
            self._write_scene(m)

    def _write_scene(self, m: SceneMessage) -> None:
        ch = self._scene_channels.get(m.channel)
        if ch is None:
            schema = SCENE_CHANNELS[m.channel]
            schema_id = self._schema_ids.get(schema)
            if schema_id is None:
                schema_id = self._schema_ids[schema] = self.writer.register_schema(
                    schema, "jsonschema", scene_json_schema(schema))
            ch = self._scene_channels[m.channel] = [self.writer.register_channel(
                scene_topic(self.deployment, m.channel), "json", schema_id), 0, 0]
        ch[1] += 1
        ch[2] += len(m.data)
        self.writer.add_message(ch[0], m.log_ns, m.data, m.log_ns, m.seq & _U32)

    @staticmethod
    def _track(ch: _Channel, sender: str, epoch: int, seq: int) -> None:
        s = ch.senders.get(sender)
        if s is None:
            s = ch.senders[sender] = _Sender()
        lost, tracker = ch.tracker.lost, ch.tracker
        verdict = tracker.check_header(sender, epoch, seq)
        s.messages += 1
        if verdict == "ok":
            s.sequence_gaps += tracker.lost - lost
        elif verdict == "stale":
            s.stale += 1
        else:
            s.new_epochs += 1
            ch.new_epochs += 1

    def stats(self) -> dict[str, Any]:
        """{"deployment", "totals", "channels": {topic: counts}} (reader.py's format)."""
        channels = {k: ch.stats() for k, ch in sorted(self._channels.items())}
        totals = {name: sum(c[name] for c in channels.values()) for name in (
            "messages", "bytes", "sequence_gaps", "stale", "new_epochs", "undecodable", "invalid")}
        totals["overflowed"] = self.overflowed
        totals["unwritten"] = self.unwritten
        out = {"deployment": self.deployment, "totals": totals, "channels": channels}
        if self.scene is not None:
            out["scene"] = {"rate_hz": self.scene.rate_hz, "channels": {
                scene_topic(self.deployment, name): {"messages": n, "bytes": b}
                for name, (_, n, b) in sorted(self._scene_channels.items())}}
        return out


def sidecar(out: Path) -> Path:
    """FILE.mcap -> FILE.mcap.json (the stats, for readers without an MCAP library)."""
    return out.with_name(out.name + ".json")


def check_out(out: Path) -> Path:
    """A clear error for an --out the recorder cannot create (before connecting anywhere)."""
    if out.suffix != ".mcap":
        raise ValueError(f"--out {out}: the recording's name must end in .mcap")
    if not out.parent.is_dir():
        raise ValueError(f"--out {out}: directory {out.parent} does not exist")
    if out.exists():
        raise ValueError(f"--out {out}: already exists (a recording is never overwritten)")
    return out


def _create(out: Path) -> IO[bytes]:
    try:
        return open(out, "xb")
    except OSError as e:
        raise ValueError(f"--out {out}: {e.strerror}") from None


def _close(rec: Recorder, writer: Writer, out: Path) -> dict[str, Any]:
    """The counts into the file (metadata) and the sidecar; the file's summary and indexes."""
    stats = rec.stats()
    writer.add_metadata(reader.METADATA, reader.to_metadata(stats))
    writer.finish()
    sidecar(out).write_text(json.dumps(stats, indent=2) + "\n", encoding="utf-8")
    return stats


def capture_priority(loop_priority: int) -> int:
    """The reception's SCHED_FIFO priority beside loops at `loop_priority`: CAPTURE_PRIORITY
    when that is below them, else 0 (normal scheduling, never level with a loop)."""
    return CAPTURE_PRIORITY if loop_priority > CAPTURE_PRIORITY else 0


def _schedule(capture: int, logger: logging.Logger) -> None:
    """zenoh's threads (every one so far but this) at SCHED_FIFO `capture` and this thread,
    the writer, back at normal scheduling; without `capture` (0, or refused) the writer at
    nice WRITER_NICE."""
    me = threading.get_native_id()
    if realtime.promote(capture, logger):
        os.sched_setscheduler(me, os.SCHED_OTHER, os.sched_param(0))
        return
    with contextlib.suppress(PermissionError):  # a higher nice is always allowed
        os.setpriority(os.PRIO_PROCESS, me, WRITER_NICE)


def run(deployment: str, zconfig: zenoh.Config, out: Path, stop: StopFlag,
        logger: logging.Logger, capture: int = 0, scene: Scene | None = None) -> int:
    """Record until `stop` is set (with the 3D scene `scene`, if any); the file is complete
    (counts, summary) on every exit path."""
    with session.open_session(zconfig) as zs, _create(out) as f:
        writer = Writer(f, compression=COMPRESSION)
        writer.start(profile="", library="handarm record")
        rec = Recorder(deployment, writer, scene=scene)
        t0 = time.monotonic()
        subs: list[zenoh.Subscriber[Any]] = []
        try:
            subs = [zs.declare_subscriber(k, zenoh.handlers.FifoChannel(CHANNEL))
                    for k, _ in rec.key_expressions()]
            # Declared after the subscriptions: whoever waits for it knows recording has begun.
            # Held until the session closes, after the file is complete: its end means that too.
            _alive = session.declare_token(
                zs, keys.key(deployment, keys.PROC_ALIVE, role=ROLE))
            _schedule(capture, logger)
            logger.info("recording %d key expressions of deployment %s into %s", len(subs),
                        deployment, out)
            warned_at, warned = 0.0, 0
            while not stop.is_set():
                if not rec.pull(subs) + rec.drain():
                    stop.wait(0.005)
                if rec.overflowed > warned and time.monotonic() - warned_at > OVERFLOW_LOG_S:
                    logger.warning("the writer is %d messages behind: %d of the oldest dropped "
                                   "(counted `overflowed`)", len(rec.queue),
                                   rec.overflowed - warned)
                    warned_at, warned = time.monotonic(), rec.overflowed
        finally:
            try:
                rec.pull(subs)
                for sub in subs:
                    sub.undeclare()
                if rec.queue:
                    logger.info("writing the %d messages still queued", len(rec.queue))
                if dropped := rec.drain_for(DRAIN_AT_STOP_S):
                    logger.warning("%d messages still queued after %.0f s of writing: not "
                                   "written (counted `unwritten`)", dropped, DRAIN_AT_STOP_S)
            finally:
                stats = _close(rec, writer, out)
                t = stats["totals"]
                logger.info("stopping (signal %s) after %.1f s: %d messages on %d keys, %d seq "
                            "gaps, %d stale, %d invalid, %d undecodable; max backlog %d, %d "
                            "overflowed; %s (%.1f MB)", stop.signal, time.monotonic() - t0,
                            t["messages"], len(stats["channels"]), t["sequence_gaps"],
                            t["stale"], t["invalid"], t["undecodable"], rec.max_backlog,
                            t["overflowed"], out, f.tell() / 1e6)
    return 0


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("record", help="record every message of a deployment into an MCAP file",
                       description="Record every message on the system's keys into an MCAP "
                       "file (JSON with a JSON Schema per channel: Foxglove opens and plots "
                       "it); the counts go into the file and into FILE.mcap.json.")
    p.add_argument("--out", type=Path, required=True, metavar="FILE.mcap",
                   help="the recording to create (never overwritten)")
    add_config_options(p)
    session.add_session_arguments(p)
    p.add_argument("--log-level", default="INFO", choices=("DEBUG", "INFO", "WARNING"),
                   help="the least severe log record written")
    p.set_defaults(func=cmd_record)


def cmd_record(args: argparse.Namespace) -> int:
    cfg = config.load(args.config, args.overrides)
    out = check_out(args.out)
    zconfig = session.config_from_args(args, ROLE)  # its errors before the logs start
    logger = log.setup(ROLE, args.log_level)
    stop = StopFlag().install()
    return run(cfg.bus.deployment, zconfig, out, stop, logger,
               capture_priority(cfg.realtime.priority), scene_from_config(cfg))
