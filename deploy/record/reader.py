"""Reading `handarm record` files: the messages, and the stats the recorder wrote at its stop.

A recording is an MCAP file: one channel per concrete key (topic = the key, e.g.
handarm/default/ctrl/puma/state), each message the compact JSON of its msgpack map, each
channel with the JSON Schema of its message schema (`protocol.jsonschema`). The recorder's
counts are in a metadata record named `METADATA` (encoded by `to_metadata`: MCAP metadata
values are strings) and, as plain JSON, in the sidecar FILE.mcap.json. The robot's 3D scene
(scene.py) has channels of its own, of Foxglove's schemas (`foxglove.*`): `messages` leaves
them out, `scene_messages` reads them.
"""

from __future__ import annotations

import json
import struct
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from mcap.exceptions import McapError
from mcap.reader import make_reader

METADATA = "handarm.recording"
_TOP = ("deployment", "totals", "scene")  # the metadata's keys that are not a channel's topic
FOXGLOVE = "foxglove."  # the scene's schema names begin with it, no bus schema's does
# what mcap's reader raises on a file cut short: a bad record, or too few bytes to unpack or
# to seek back from the end for the footer
_BROKEN = (McapError, struct.error, OSError)


def to_metadata(stats: dict[str, Any]) -> dict[str, str]:
    """The recorder's stats as MCAP metadata (values must be strings): one JSON value per
    top-level entry and one per channel, keyed by its topic (readable in Foxglove)."""
    out = {k: json.dumps(stats[k]) for k in _TOP if k in stats}
    out.update((topic, json.dumps(ch)) for topic, ch in stats["channels"].items())
    return out


def from_metadata(metadata: dict[str, str]) -> dict[str, Any]:
    """The inverse of `to_metadata`."""
    out: dict[str, Any] = {k: json.loads(metadata[k]) for k in _TOP if k in metadata}
    out["channels"] = {k: json.loads(v) for k, v in metadata.items() if k not in _TOP}
    return out


def _cut_short(path: Path | str, error: Exception) -> ValueError:
    detail = f"{type(error).__name__}: {error}" if str(error) else type(error).__name__
    return ValueError(f"{path}: not a complete MCAP file: cut short (the recorder did not stop "
                      f"cleanly) or not a recording ({detail})")


HEADER_KEYS = frozenset(("v", "sender", "epoch", "seq", "t_ns", "origin_ns"))


def has_header(m: dict[str, Any]) -> bool:
    """Whether a recorded message carries the header every valid message has: not a
    liveliness token's record, nor a map the codec refused for want of it (the recorder writes
    what the wire carried)."""
    return m.keys() >= HEADER_KEYS


def messages(path: Path | str) -> Iterator[tuple[str, int, dict[str, Any]]]:
    """(topic, log_time_ns, message) of every bus message, in the order they were received."""
    for schema, topic, log_ns, _, m in _read(path):
        if not schema.startswith(FOXGLOVE):
            yield topic, log_ns, m


def scene_messages(path: Path | str) -> Iterator[tuple[str, int, int, dict[str, Any]]]:
    """(topic, log_time_ns, sequence, message) of every scene message, in the order written;
    sequence is the seq of the system state it was made from."""
    for schema, topic, log_ns, seq, m in _read(path):
        if schema.startswith(FOXGLOVE):
            yield topic, log_ns, seq, m


def _read(path: Path | str) -> Iterator[tuple[str, str, int, int, dict[str, Any]]]:
    with open(path, "rb") as f:
        try:
            for schema, channel, message in make_reader(f).iter_messages(log_time_order=False):
                if channel.message_encoding != "json":
                    raise ValueError(f"{path}: channel {channel.topic} holds "
                                     f"{channel.message_encoding!r} messages, not json: not a "
                                     "handarm recording")
                yield (schema.name if schema else "", channel.topic, message.log_time,
                       message.sequence, json.loads(message.data))
        except _BROKEN as e:
            raise _cut_short(path, e) from None


def stats(path: Path | str) -> dict[str, Any]:
    """The recorder's stats: {"deployment", "totals", "channels": {topic: counts}}.

    ValueError if the file has none: the recorder did not stop cleanly (the file was cut
    short) or the file is not a handarm recording.
    """
    with open(path, "rb") as f:
        try:
            for record in make_reader(f).iter_metadata():
                if record.name == METADATA:
                    return from_metadata(record.metadata)
        except _BROKEN as e:
            raise _cut_short(path, e) from None
    raise ValueError(f"{path}: no {METADATA!r} metadata: the recorder did not stop cleanly "
                     "or this is not a handarm recording")
