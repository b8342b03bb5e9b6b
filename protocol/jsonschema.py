"""JSON Schema (draft 2020-12) of a message schema, for recordings that tools like Foxglove read.

Foxglove does not decode msgpack, so the recorder stores each message as the JSON of its
msgpack map and gives every channel the JSON Schema made here: the header fields of
`schema.HEADER`, then the schema's own fields, with the codec's types, ranges, array sizes,
string lengths and choices, so that every message `codec.decode` accepts conforms to it.
"""

from __future__ import annotations

from typing import Any

from .messages import SYSTEM_JOINTS
from .schema import Field, Schema

DIALECT = "https://json-schema.org/draft/2020-12/schema"
# A per-controller array's length is the controller's joint count, which a schema does not
# know: bounded by the system's, never more.
MAX_JOINTS = SYSTEM_JOINTS
_JSON_TYPE = {"int": "integer", "ints": "integer", "float": "number", "floats": "number",
              "bool": "boolean", "str": "string"}


def _number(f: Field) -> dict[str, Any]:
    """The type and range of a number (or of every item of an array of numbers)."""
    out: dict[str, Any] = {"type": _JSON_TYPE[f.kind]}
    if out["type"] == "integer":  # every integer on the wire is an int64: always bounded
        out["minimum"], out["maximum"] = f.bounds
    else:
        if f.lo is not None:
            out["minimum"] = float(f.lo)
        if f.hi is not None:
            out["maximum"] = float(f.hi)
    return out


def _property(f: Field, schema: Schema) -> dict[str, Any]:
    if f.kind in ("floats", "ints"):
        out: dict[str, Any] = {"type": "array", "items": _number(f)}
        if f.rows is not None:  # rows x size: the product is beyond JSON Schema
            rows = schema.field(f.rows)
            assert isinstance(f.size, int) and rows.lo is not None and rows.hi is not None
            out["minItems"] = f.size * int(rows.lo)
            out["maxItems"] = f.size * int(rows.hi)
        elif isinstance(f.size, int):
            out["minItems"] = out["maxItems"] = f.size
        else:
            out["maxItems"] = MAX_JOINTS if f.size == "joints" else f.max_size
    elif f.kind == "str":
        out = {"type": "string", "maxLength": f.max_len}
        if f.choices:
            out["enum"] = list(f.choices)
    elif f.kind == "bool":
        out = {"type": "boolean"}
    else:
        out = _number(f)
    text = " ".join(p for p in (f.doc, f"[{f.unit}]" if f.unit else "") if p)
    if text:
        out["description"] = text
    return out


def json_schema(schema: Schema) -> dict[str, Any]:
    """The JSON Schema of one message of `schema` (header included), as a JSON-ready dict."""
    props = {f.name: _property(f, schema) for f in schema.all_fields}
    props["v"]["const"] = schema.version  # the codec refuses any other version
    return {
        "$schema": DIALECT,
        "title": schema.name,
        "description": schema.doc,
        "type": "object",
        "properties": props,
        "required": [f.name for f in schema.all_fields if not f.optional],
        "additionalProperties": False,
    }
