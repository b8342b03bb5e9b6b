"""How a message schema is declared: named, typed, unit-carrying fields with ranges.

Every message is a msgpack map with the common header fields first (`HEADER`), then the
schema's own fields. Arrays are msgpack arrays; their length is fixed by the schema, or, for a
per-controller array, by the controller's joint count (`size="joints"`), or, for a block of
samples, `size` items per sample times the message's sample count (`rows`: the name of the int
field that counts them).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

# Every reason code a ProtocolError can carry.
REASONS = (
    "not_bytes",        # the payload is not bytes-like
    "too_large",        # more than schema.max_bytes: refused before unpacking
    "not_msgpack",      # not exactly one well-formed msgpack object
    "ext_type",         # a msgpack ext type (including the timestamp ext, -1)
    "not_a_map",        # the top level is not a map
    "duplicate_field",  # the map holds one key twice
    "missing_field",
    "unknown_field",
    "wrong_type",       # exact types: bool is not int, float is not int
    "wrong_size",       # array length
    "not_finite",       # NaN or +-Inf
    "out_of_range",
    "bad_choice",       # a string outside the field's choices, or too long
    "bad_version",      # header v differs from the schema's version
    "bad_checksum",     # the CRC-32 trailer does not match: corrupted
)

KINDS = ("int", "float", "str", "bool", "floats", "ints")
FLOAT_MAX = 1.7976931348623157e308  # largest finite float: NaN and +-Inf fail `lo <= x <= hi`
I64_LO, I64_HI = -(2**63), 2**63 - 1  # every integer on the wire is an int64


@dataclass(frozen=True)
class Field:
    name: str
    kind: str  # one of KINDS; "floats"/"ints" are arrays
    unit: str = ""
    doc: str = ""
    size: int | str | None = None  # arrays: exact length, "joints" (per controller) or None
    rows: str | None = None  # a block's arrays: `size` items per row, rows = this int field
    max_size: int = 64  # arrays of variable length: at most this many items
    lo: float | None = None  # inclusive range of a number or of every array item
    hi: float | None = None
    choices: tuple[str, ...] | None = None  # strings: the allowed values
    max_len: int = 64  # strings: at most this many characters
    optional: bool = False

    def __post_init__(self) -> None:
        if self.kind not in KINDS:
            raise ValueError(f"field {self.name}: unknown kind {self.kind!r}")
        if self.rows is not None and (self.kind not in ("floats", "ints") or
                                      not isinstance(self.size, int)):
            raise ValueError(f"field {self.name}: rows need an array of a fixed row size")

    @property
    def bounds(self) -> tuple[float, float]:
        """The inclusive range a number (or every item of an array) must lie in: an integer
        within int64 whatever lo and hi say, a float finite."""
        if self.kind in ("int", "ints"):
            lo = I64_LO if self.lo is None else max(I64_LO, math.ceil(self.lo))
            hi = I64_HI if self.hi is None else min(I64_HI, math.floor(self.hi))
            return lo, hi
        return (-FLOAT_MAX if self.lo is None else float(self.lo),
                FLOAT_MAX if self.hi is None else float(self.hi))


@dataclass(frozen=True)
class Schema:
    name: str
    version: int
    doc: str
    fields: tuple[Field, ...]
    max_bytes: int = 4096  # a payload larger than this is refused before unpacking

    def __post_init__(self) -> None:
        names = [f.name for f in self.all_fields]
        twice = sorted({n for n in names if names.count(n) > 1})
        if twice:
            raise ValueError(f"schema {self.name}: field(s) {', '.join(twice)} declared twice "
                             "(the header's fields are every message's)")
        for i, f in enumerate(self.fields):
            if f.rows is None:
                continue
            counter = next((g for g in self.fields[:i] if g.name == f.rows), None)
            if counter is None or counter.kind != "int" or counter.optional or \
                    counter.lo is None or counter.lo < 1 or counter.hi is None:
                raise ValueError(f"schema {self.name}: {f.name}'s rows {f.rows!r} must be a "
                                 "required int field declared before it, with a range >= 1")

    @property
    def all_fields(self) -> tuple[Field, ...]:
        return HEADER + self.fields

    def field(self, name: str) -> Field:
        """The field of that name (KeyError if none)."""
        for f in self.all_fields:
            if f.name == name:
                return f
        raise KeyError(f"schema {self.name} has no field {name!r}")


U63 = float(2**63 - 1)

HEADER: tuple[Field, ...] = (
    Field("v", "int", doc="schema version of this message", lo=1, hi=65535),
    Field("sender", "str", doc="sender id: role and instance, e.g. 'emulator/puma'",
          max_len=64),
    Field("epoch", "int", "ns", "boot epoch of the sender: wall-clock time at its start; a new "
          "epoch means the sender restarted and its sequence starts again", lo=0, hi=U63),
    Field("seq", "int", doc="sequence number, +1 per message of this sender on this key",
          lo=0, hi=U63),
    Field("t_ns", "int", "ns", "sender's monotonic clock when the message was sent", lo=0,
          hi=U63),
    Field("origin_ns", "int", "ns", "monotonic time at which the sample this message derives "
          "from was taken (a controller's state sampling, end to end); same host clock only",
          lo=0, hi=U63),
)
