"""Each message schema as a msgspec Struct type that checks what `codec.decode` checks, in C.

`struct_type(schema, joints)` builds, once per schema and joint count, a Struct whose fields are
the schema's in order (header first) with the codec's types, ranges, array lengths, string
lengths and choices as msgspec constraints; unknown fields are refused and `v` must be the
schema's version. What msgspec does not check is done beside it by `decode`: the size and CRC
trailer (`codec.unseal`'s checks), a key given twice (msgspec keeps the last), and a block's
array length (rows times the row size). A payload `decode` accepts is one `codec.decode`
accepts, with the same values (tests/unit/test_codec.py holds them to it on every input of
its fuzzing and bad-input tests); `decode` says only whether, not why: for the reason, ask
the codec. About four times faster than the codec (docs/measurements.md, "The codec").
"""

from __future__ import annotations

import functools
import zlib
from typing import Annotated, Any, Literal

import msgspec

from .messages import CONTROLLER_JOINTS
from .schema import Field, Schema

Struct = msgspec.Struct
UNSET = msgspec.UNSET
CHECKSUM_BYTES = 4  # every payload ends with the CRC-32 of its msgpack map (SPEC.md)


def map_len(body: bytes) -> int:
    """The entry count the top-level map header of `body` declares (-1: not a map): a dict
    collapses a key given twice, the header does not."""
    b = body[0]
    if 0x80 <= b <= 0x8F:
        return b & 0x0F
    if b == 0xDE:
        return int.from_bytes(body[1:3], "big")
    if b == 0xDF:
        return int.from_bytes(body[1:5], "big")
    return -1


def _item(f: Field) -> Any:
    lo, hi = f.bounds
    base = int if f.kind in ("int", "ints") else float
    return Annotated[base, msgspec.Meta(ge=lo, le=hi)]


def _field_type(f: Field, joints: int | None) -> Any:
    if f.kind == "bool":
        return bool
    if f.kind == "str":
        if f.choices:
            return Literal[f.choices]
        return Annotated[str, msgspec.Meta(max_length=f.max_len)]
    if f.kind in ("int", "float"):
        return _item(f)
    # arrays: a fixed length, the controller's joint count, or at most max_size items (a
    # block's length is checked against its rows in `decode`)
    if f.rows is not None:
        length = msgspec.Meta(max_length=f.max_size * int(f.size or 1))
    elif f.size == "joints":
        if joints is None:
            raise ValueError(f"{f.name}: a per-controller array needs the joint count")
        length = msgspec.Meta(min_length=joints, max_length=joints)
    elif isinstance(f.size, int):
        length = msgspec.Meta(min_length=f.size, max_length=f.size)
    else:
        length = msgspec.Meta(max_length=f.max_size)
    return Annotated[list[_item(f)], length]


@functools.cache
def struct_type(schema: Schema, joints: int | None = None) -> type[Struct]:
    """The Struct of `schema` (per-controller arrays of `joints` items)."""
    fields: list[tuple[Any, ...]] = []
    for f in schema.all_fields:
        t = Literal[schema.version] if f.name == "v" else _field_type(f, joints)
        fields.append((f.name, t | msgspec.UnsetType, msgspec.UNSET) if f.optional
                      else (f.name, t))
    return msgspec.defstruct(schema.name, fields, forbid_unknown_fields=True, kw_only=True)


class _Controller(msgspec.Struct):
    controller: str = ""


_CONTROLLER = msgspec.msgpack.Decoder(_Controller)


class _Plan:
    """What `decode` needs of a schema, built once (schemas are looked up by identity: hashing
    a frozen Schema hashes every field, a cost per message)."""

    def __init__(self, schema: Schema) -> None:
        self.schema = schema
        self.decoders: dict[int | None, msgspec.msgpack.Decoder[Any]] = {}
        self.has_joints = any(f.size == "joints" for f in schema.all_fields)
        self.blocks = tuple((f.name, f.rows, int(f.size)) for f in schema.fields
                            if f.rows is not None and isinstance(f.size, int))
        self.optional = tuple(f.name for f in schema.all_fields if f.optional)
        self.required = len(schema.all_fields) - len(self.optional)

    def decoder(self, joints: int | None) -> msgspec.msgpack.Decoder[Any]:
        d = self.decoders.get(joints)
        if d is None:
            d = self.decoders[joints] = msgspec.msgpack.Decoder(struct_type(self.schema, joints))
        return d


_PLANS: dict[int, _Plan] = {}


def _plan(schema: Schema) -> _Plan:
    p = _PLANS.get(id(schema))
    if p is None or p.schema is not schema:
        p = _PLANS[id(schema)] = _Plan(schema)
    return p


def decode(schema: Schema, payload: bytes, joints: int | None = None) -> Struct | None:
    """The message as its Struct if `codec.decode(schema, payload, joints)` would accept it,
    else None (per-controller arrays: `joints` items, or, if None, the message's
    controller's count, as the codec)."""
    n = len(payload)
    if n > schema.max_bytes or n <= CHECKSUM_BYTES:
        return None
    body = payload[:-CHECKSUM_BYTES]
    if zlib.crc32(body) != int.from_bytes(payload[-CHECKSUM_BYTES:], "big"):
        return None
    plan = _plan(schema)
    try:
        if joints is None and plan.has_joints:  # as the codec: the message's controller's
            joints = CONTROLLER_JOINTS.get(_CONTROLLER.decode(body).controller)
            if joints is None:
                return None  # no controller of the system: the codec refuses it too
        m = plan.decoder(joints).decode(body)
    except (msgspec.ValidationError, msgspec.DecodeError):
        return None
    present = plan.required + sum(1 for name in plan.optional
                                  if getattr(m, name) is not msgspec.UNSET)
    if map_len(body) != present:
        return None  # a key given twice: the map declares more entries than it has fields
    for name, rows, size in plan.blocks:
        if len(getattr(m, name)) != getattr(m, rows) * size:
            return None
    return m
