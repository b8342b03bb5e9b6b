"""Encode and decode the system's messages: msgpack maps, validated against `schema.Schema`.

Wire format (SPEC.md, "Encoding"): one flat msgpack map per message, string keys, the header
fields of `schema.HEADER` (v, sender, epoch, seq, t_ns, origin_ns) first, then the schema's own
fields. Arrays are msgpack arrays of numbers. The map is followed by its CRC-32 (4 bytes, big
endian, zlib's): a message corrupted in transit (a flipped bit in a seq would poison the
receiver's ordering; one in a position would move a joint) is refused, never applied.

`decode` is written for UNTRUSTED bytes: the size is checked before unpacking, ext types are
refused, every field is checked (presence, exact type, array length, finiteness, range, choices)
and every failure, whatever the input bytes, raises the one typed error `ProtocolError` with a
short `reason` code. Receivers count rejects with `DecodeStats`.

`Encoder` is the hot-loop path: one per (key, sender); it keeps the sender and epoch, increments
seq itself, stamps t_ns and takes numpy arrays.
"""

from __future__ import annotations

import math
import time
import zlib
from collections import Counter
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any

import msgpack
import numpy as np

from . import structs
from .messages import CONTROLLER_JOINTS
from .schema import HEADER, Field, Schema
from .schema import REASONS as REASONS  # every reason a ProtocolError can carry
from .structs import CHECKSUM_BYTES, map_len


def seal(body: bytes) -> bytes:
    """A msgpack map's bytes with their CRC-32 trailer: a message as it goes on the wire."""
    return body + zlib.crc32(body).to_bytes(CHECKSUM_BYTES, "big")


def unseal(payload: bytes) -> bytes:
    """The msgpack bytes of a payload (its trailer cut off, not checked)."""
    return payload[:-CHECKSUM_BYTES]



class ProtocolError(ValueError):
    """A message that does not follow its schema. `reason` is one of `REASONS`."""

    def __init__(self, reason: str, schema: str, field: str | None, detail: str) -> None:
        self.reason = reason
        self.schema = schema
        self.field = field
        self.detail = detail
        where = f"{schema}.{field}" if field else schema
        super().__init__(f"{where}: {detail} ({reason})")


class _Fail(Exception):
    """Internal: a field check failed (turned into ProtocolError with the schema's name)."""

    def __init__(self, reason: str, detail: str) -> None:
        super().__init__(reason, detail)
        self.reason = reason
        self.detail = detail


class _ExtRefused(Exception):
    pass


def _refuse_ext(code: int, data: bytes) -> Any:
    raise _ExtRefused(code)


def _type_name(x: object) -> str:
    return type(x).__name__


def _wrong_type(x: object, expected: str) -> _Fail:
    if isinstance(x, msgpack.Timestamp | msgpack.ExtType):
        return _Fail("ext_type", "msgpack ext types are refused")
    return _Fail("wrong_type", f"expected {expected}, got {_type_name(x)}")


# ---------------------------------------------------------------------------------------------
# Per-field checks. Each takes the wire value (and for arrays the expected length) and returns
# the decoded value, or raises _Fail.


def _range_fail(x: float, lo: float, hi: float, what: str = "") -> _Fail:
    if isinstance(x, float) and not math.isfinite(x):
        return _Fail("not_finite", f"{what}{x!r} is not finite")
    return _Fail("out_of_range", f"{what}{x!r} outside [{lo:g}, {hi:g}]")


def _int_check(f: Field) -> Callable[[Any], Any]:
    lo, hi = f.bounds

    def check(x: Any) -> int:
        if type(x) is not int:
            raise _wrong_type(x, "int")
        if not lo <= x <= hi:
            raise _range_fail(x, lo, hi)
        return x

    return check


def _float_check(f: Field) -> Callable[[Any], Any]:
    lo, hi = f.bounds

    def check(x: Any) -> float:
        t = type(x)
        if t is not float and t is not int:
            raise _wrong_type(x, "float (or int)")
        if not lo <= x <= hi:
            raise _range_fail(x, lo, hi)
        return float(x)

    return check


def _bool_check(f: Field) -> Callable[[Any], Any]:
    def check(x: Any) -> bool:
        if type(x) is not bool:
            raise _wrong_type(x, "bool")
        return x

    return check


def _str_check(f: Field) -> Callable[[Any], Any]:
    max_len, choices = f.max_len, f.choices
    allowed = frozenset(choices) if choices else None

    def check(x: Any) -> str:
        if type(x) is not str:
            raise _wrong_type(x, "str")
        if len(x) > max_len:
            raise _Fail("bad_choice", f"{len(x)} characters, more than {max_len}")
        if allowed is not None and x not in allowed:
            raise _Fail("bad_choice", f"{x[:40]!r} is not one of {', '.join(choices or ())}")
        return x

    return check


def _size_fail(n: int, size: int | None, max_size: int) -> _Fail:
    if size is None:
        return _Fail("wrong_size", f"{n} items, more than {max_size}")
    return _Fail("wrong_size", f"{n} items, expected {size}")


def _floats_check(f: Field) -> Callable[[Any, int | None], Any]:
    lo, hi = f.bounds
    max_size = f.max_size
    asarray = np.array
    f64 = np.float64

    def check(v: Any, size: int | None) -> np.ndarray:
        if type(v) is not list:
            raise _wrong_type(v, "array of floats")
        n = len(v)
        if n != size and (size is not None or n > max_size):
            raise _size_fail(n, size, max_size)
        for x in v:
            t = type(x)
            if t is not float and t is not int:
                fail = _wrong_type(x, "float (or int)")
                raise _Fail(fail.reason, f"item {_index(v, x)}: {fail.detail}")
            if not lo <= x <= hi:
                raise _range_fail(x, lo, hi, f"item {_index(v, x)}: ")
        return asarray(v, dtype=f64)

    return check


def _ints_check(f: Field) -> Callable[[Any, int | None], Any]:
    lo, hi = f.bounds
    max_size = f.max_size
    asarray = np.array
    i64 = np.int64

    def check(v: Any, size: int | None) -> np.ndarray:
        if type(v) is not list:
            raise _wrong_type(v, "array of ints")
        n = len(v)
        if n != size and (size is not None or n > max_size):
            raise _size_fail(n, size, max_size)
        for i, x in enumerate(v):
            if type(x) is not int:
                fail = _wrong_type(x, "int")
                raise _Fail(fail.reason, f"item {i}: {fail.detail}")
            if not lo <= x <= hi:
                raise _range_fail(x, lo, hi, f"item {i}: ")
        return asarray(v, dtype=i64)

    return check


def _index(v: list[Any], x: Any) -> int:
    """Index of the item `x` (by identity: NaN != NaN)."""
    for i, y in enumerate(v):
        if y is x:
            return i
    return -1


_MISSING = object()
_SCALAR = {"int": _int_check, "float": _float_check, "bool": _bool_check, "str": _str_check}
_ARRAY = {"floats": _floats_check, "ints": _ints_check}


class _Plan:
    """A schema compiled into a list of checks (built once per schema)."""

    def __init__(self, schema: Schema) -> None:
        self.schema = schema
        self.name = schema.name
        self.version = schema.version
        self.max_bytes = schema.max_bytes
        fields = schema.all_fields
        self.all_names = frozenset(f.name for f in fields)
        self.required = frozenset(f.name for f in fields if not f.optional)
        self.optional = frozenset(f.name for f in fields if f.optional)
        self.order = tuple(f.name for f in fields)
        # (name, check, size) in schema order; size: None scalar, int fixed, "joints", "any",
        # or (rows field, row size): a block's array (its rows field is checked before it)
        self.checks: list[tuple[str, Any, int | str | tuple[str, int] | None]] = []
        for f in fields:
            if f.kind in _SCALAR:
                self.checks.append((f.name, _SCALAR[f.kind](f), None))
            elif f.rows is not None:
                assert isinstance(f.size, int)  # Field checks it
                self.checks.append((f.name, _ARRAY[f.kind](f), (f.rows, f.size)))
            else:
                size: int | str = "any" if f.size is None else f.size
                if isinstance(size, str) and size not in ("joints", "any"):
                    raise ValueError(f"{schema.name}.{f.name}: unknown size {size!r}")
                self.checks.append((f.name, _ARRAY[f.kind](f), size))
        self.has_joints = any(size == "joints" for _, _, size in self.checks)
        self.arrays = tuple((f.name, np.float64 if f.kind == "floats" else np.int64)
                            for f in fields if f.kind in _ARRAY)
        self.controller_field = any(f.name == "controller" for f in fields)
        m = self.max_bytes
        self.unpack_kw: dict[str, Any] = dict(
            raw=False, strict_map_key=True, use_list=True, ext_hook=_refuse_ext,
            max_str_len=m, max_bin_len=m, max_array_len=m, max_map_len=m // 2, max_ext_len=m)

    def as_dict(self, m: structs.Struct) -> dict[str, Any]:
        """A message msgspec accepted as the dict the checks below would return."""
        out = {name: getattr(m, name) for name in self.order}
        for name, dtype in self.arrays:
            if name in out:
                out[name] = np.array(out[name], dtype=dtype)
        for name in self.optional:
            if out[name] is structs.UNSET:
                del out[name]
        return out

    def fail(self, reason: str, field: str | None, detail: str) -> ProtocolError:
        return ProtocolError(reason, self.name, field, detail)

    def unpack(self, payload: Any) -> dict[str, Any]:
        if type(payload) is not bytes:
            if isinstance(payload, bytearray | memoryview):
                payload = bytes(payload)
            else:
                try:
                    payload = bytes(payload)  # zenoh.ZBytes
                except Exception:
                    raise self.fail("not_bytes", None, f"payload is a {_type_name(payload)}, "
                                    "not bytes") from None
        n = len(payload)
        if n > self.max_bytes:
            raise self.fail("too_large", None, f"{n} bytes, more than {self.max_bytes}")
        if n <= CHECKSUM_BYTES:
            raise self.fail("not_msgpack", None, f"{n} bytes: no message and checksum")
        body = payload[:-CHECKSUM_BYTES]
        if zlib.crc32(body) != int.from_bytes(payload[-CHECKSUM_BYTES:], "big"):
            raise self.fail("bad_checksum", None, "CRC-32 mismatch: corrupted in transit")
        try:
            obj = msgpack.unpackb(body, **self.unpack_kw)
        except _ExtRefused as e:
            raise self.fail("ext_type", None, f"msgpack ext type {e.args[0]} refused") from None
        except Exception as e:  # every malformed input: truncated, extra data, bad utf-8, ...
            raise self.fail("not_msgpack", None, f"{_type_name(e)}: {str(e)[:80]}") from None
        if type(obj) is not dict:
            if isinstance(obj, msgpack.Timestamp):
                raise self.fail("ext_type", None, "msgpack timestamp ext refused")
            raise self.fail("not_a_map", None, f"top level is a {_type_name(obj)}, not a map")
        if len(obj) != map_len(body):
            raise self.fail("duplicate_field", None, "a key appears more than once in the map")
        return obj

    def decode(self, payload: Any, joints: int | None) -> dict[str, Any]:
        obj = self.unpack(payload)
        v = obj.get("v", _MISSING)
        if v is _MISSING:
            raise self.fail("missing_field", "v", "missing")
        if type(v) is not int:
            err = _wrong_type(v, "int")
            raise self.fail(err.reason, "v", err.detail)
        if v != self.version:
            raise self.fail("bad_version", "v", f"version {v}, this receiver reads "
                            f"version {self.version}")
        keys = obj.keys()
        if keys != self.required:
            for k in keys:
                if k not in self.all_names:
                    shown = k[:40] if isinstance(k, str) else repr(k)[:40]
                    raise self.fail("unknown_field", shown, f"unknown field {k!r:.40}")
            for name in self.order:
                if name in self.required and name not in obj:
                    raise self.fail("missing_field", name, "missing")
        if self.has_joints and joints is None:
            c = obj.get("controller")
            if type(c) is str and c in CONTROLLER_JOINTS:
                joints = CONTROLLER_JOINTS[c]
        out: dict[str, Any] = {}
        name = ""
        try:
            for name, check, size in self.checks:
                if size is None:
                    if name in obj:
                        out[name] = check(obj[name])
                    continue
                if name not in obj:
                    continue  # optional
                if size == "joints":
                    out[name] = check(obj[name], joints)
                elif size == "any":
                    out[name] = check(obj[name], None)
                elif type(size) is tuple:
                    out[name] = check(obj[name], out[size[0]] * size[1])
                else:
                    out[name] = check(obj[name], size)
        except _Fail as e:
            raise self.fail(e.reason, name, e.detail) from None
        return out


_PLANS: dict[int, _Plan] = {}


def _plan(schema: Schema) -> _Plan:
    p = _PLANS.get(id(schema))
    if p is None or p.schema is not schema:
        p = _PLANS[id(schema)] = _Plan(schema)
    return p


def decode(schema: Schema, payload: bytes, joints: int | None = None) -> dict[str, Any]:
    """Decode and validate one message of `schema` from untrusted bytes.

    `joints`: the length of the schema's per-controller arrays (size "joints"); pass
    `messages.CONTROLLER_JOINTS[c]` for the controller of the key you subscribed to. If None,
    the length follows from the message's own `controller` field. Returns a dict of every
    field (header included) with float arrays as float64 and int arrays as int64 numpy arrays.
    Raises ProtocolError, and nothing else, for any bad input.

    msgspec checks the message first (structs.decode, in C); only a message it refuses goes
    through `checked_decode`, the checks in Python, which name the reason.
    """
    plan = _plan(schema)
    if type(payload) is bytes:
        fast = structs.decode(schema, payload, joints)
        if fast is not None:
            return plan.as_dict(fast)
    return plan.decode(payload, joints)


def checked_decode(schema: Schema, payload: Any, joints: int | None = None) -> dict[str, Any]:
    """`decode` by the checks in Python alone: the reference msgspec's acceptance is tested
    against (tests/unit/test_codec.py), and what names a refusal's reason."""
    return _plan(schema).decode(payload, joints)


# ---------------------------------------------------------------------------------------------
# Encoding


def new_epoch() -> int:
    """A sender's boot epoch: wall-clock ns at its start (a new epoch = the sender restarted)."""
    return time.time_ns()


@dataclass(frozen=True, slots=True)
class Header:
    """The sender's header fields; `v` always comes from the schema."""

    sender: str
    epoch: int
    seq: int
    t_ns: int | None = None  # None: time.monotonic_ns() at encode
    origin_ns: int | None = None  # None: the same as t_ns


def _default(x: Any) -> Any:
    if isinstance(x, np.ndarray):
        return x.tolist()
    if isinstance(x, np.generic):
        return x.item()
    raise TypeError(f"cannot encode a {_type_name(x)}")


def _pack_map(schema: Schema, d: dict[str, Any], fields: Mapping[str, Any],
              names: tuple[str, ...], optional: frozenset[str],
              pack: Callable[[Any], bytes]) -> bytes:
    """Add `fields` (schema order, numpy arrays as lists) to the header dict `d` and pack."""
    n = 0
    for name in names:
        try:
            val = fields[name]
        except KeyError:
            if name in optional:
                continue
            raise ProtocolError("missing_field", schema.name, name, "missing") from None
        if type(val) is np.ndarray:
            val = val.tolist()
        d[name] = val
        n += 1
    if len(fields) != n:
        header = {f.name for f in HEADER}
        for k in fields:
            if k not in d or k in header:
                detail = ("header fields come from the Header/Encoder" if k in header
                          else f"unknown field {k!r}")
                raise ProtocolError("unknown_field", schema.name, str(k), detail)
    try:
        return pack(d)
    except (TypeError, ValueError, OverflowError) as e:
        raise ProtocolError("wrong_type", schema.name, None, f"cannot encode: {e}") from None


def _own_fields(schema: Schema) -> tuple[tuple[str, ...], frozenset[str]]:
    return (tuple(f.name for f in schema.fields),
            frozenset(f.name for f in schema.fields if f.optional))


def encode(schema: Schema, fields: Mapping[str, Any], header: Header, *,
           joints: int | None = None, validate: bool = True) -> bytes:
    """Encode one message. `fields`: the schema's own fields (numpy arrays welcome).

    With `validate` (the default) the result is decoded again, so that nothing leaves that a
    receiver would refuse (ProtocolError otherwise).
    """
    t_ns = time.monotonic_ns() if header.t_ns is None else header.t_ns
    h: dict[str, Any] = {
        "v": schema.version, "sender": header.sender, "epoch": header.epoch, "seq": header.seq,
        "t_ns": t_ns, "origin_ns": t_ns if header.origin_ns is None else header.origin_ns}
    names, optional = _own_fields(schema)
    payload = seal(_pack_map(schema, h, fields, names, optional,
                             lambda d: msgpack.packb(d, default=_default, use_bin_type=True)))
    if validate:
        decode(schema, payload, joints)
    return payload


class Encoder:
    """The hot-loop encoder of one sender on one key: keeps sender and epoch, counts seq.

    The first message has seq `first_seq` (1: a SetPoint's seq 0 means "none yet"), each
    `encode` adds one. Not thread-safe: one Encoder per publishing thread.
    """

    __slots__ = ("_names", "_optional", "_pack", "epoch", "joints", "schema", "sender", "seq",
                 "validate", "version")

    def __init__(self, schema: Schema, sender: str, *, epoch: int | None = None,
                 joints: int | None = None, validate: bool = False, first_seq: int = 1) -> None:
        self.schema = schema
        self.version = schema.version
        self.sender = sender
        self.epoch = new_epoch() if epoch is None else epoch
        self.joints = joints
        self.validate = validate
        self.seq = first_seq - 1  # the seq of the last message encoded
        self._names, self._optional = _own_fields(schema)
        self._pack = msgpack.Packer(default=_default, use_bin_type=True).pack

    def encode(self, fields: Mapping[str, Any], *, origin_ns: int | None = None,
               t_ns: int | None = None) -> bytes:
        """One message: `fields` are the schema's own fields; origin_ns defaults to t_ns."""
        if t_ns is None:
            t_ns = time.monotonic_ns()
        seq = self.seq + 1
        h = {"v": self.version, "sender": self.sender, "epoch": self.epoch, "seq": seq,
             "t_ns": t_ns, "origin_ns": t_ns if origin_ns is None else origin_ns}
        payload = seal(_pack_map(self.schema, h, fields, self._names, self._optional,
                                 self._pack))
        if self.validate:
            decode(self.schema, payload, self.joints)
        self.seq = seq
        return payload


# ---------------------------------------------------------------------------------------------
# Receiver helpers


class DecodeStats:
    """Counts a receiver's accepted messages and rejects per reason; keeps the last error."""

    def __init__(self) -> None:
        self.accepted = 0
        self.rejected: Counter[str] = Counter()
        self.last_error: ProtocolError | None = None
        self.last_detail = ""  # the newest refusal, decoding or not

    def decode(self, schema: Schema, payload: Any, joints: int | None = None
               ) -> dict[str, Any] | None:
        """`decode`, counting: the message, or None if it was rejected."""
        try:
            msg = decode(schema, payload, joints)
        except ProtocolError as e:
            self.record(e)
            return None
        self.accepted += 1
        return msg

    def record(self, error: ProtocolError) -> None:
        self.rejected[error.reason] += 1
        self.last_error = error
        self.last_detail = str(error)

    def refuse(self, reason: str, detail: str) -> None:
        """A decoded message refused all the same (e.g. `stale`: messages.REJECT_REASONS)."""
        self.rejected[reason] += 1
        self.last_detail = detail

    @property
    def total_rejected(self) -> int:
        return sum(self.rejected.values())

    def as_dict(self) -> dict[str, int]:
        return {"accepted": self.accepted, **{r: self.rejected[r] for r in sorted(self.rejected)}}


class SeqTracker:
    """Strictly increasing seq per sender epoch, on one key (SPEC.md, "Encoding").

    `check(msg)` returns "ok" (newer than the last accepted one from this sender), "new_epoch"
    (the sender restarted: its sequence starts again) or "stale" (duplicate, reordered, or from
    an older epoch: never apply it). `lost` counts seq gaps within an epoch.
    """

    def __init__(self) -> None:
        self._last: dict[str, tuple[int, int]] = {}
        self.lost = 0
        self.stale = 0

    def check(self, msg: Mapping[str, Any]) -> str:
        return self.check_header(msg["sender"], msg["epoch"], msg["seq"])

    def check_header(self, sender: str, epoch: int, seq: int) -> str:
        """`check` of a message by its header's fields."""
        last = self._last.get(sender)
        if last is None or epoch > last[0]:
            self._last[sender] = (epoch, seq)
            return "ok" if last is None else "new_epoch"
        if epoch < last[0] or seq <= last[1]:
            self.stale += 1
            return "stale"
        self.lost += seq - last[1] - 1
        self._last[sender] = (epoch, seq)
        return "ok"

    def last(self, sender: str) -> tuple[int, int] | None:
        """(epoch, seq) of the last accepted message of `sender`."""
        return self._last.get(sender)
