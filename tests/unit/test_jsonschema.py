"""The JSON Schema of every message schema against the codec: what the codec accepts conforms,
what it refuses for a reason JSON can express does not.

`conforms` is a small checker of exactly the JSON Schema subset `json_schema` emits; a keyword
it does not know fails the test, so no constraint can be silently ignored.
"""

from __future__ import annotations

import json
import operator
from collections.abc import Iterator
from typing import Any

import msgpack
import pytest

from handarm.protocol import codec, jsonschema
from handarm.protocol import messages as msg
from handarm.protocol.schema import Field, Schema

ANNOTATIONS = {"$schema", "title", "description"}
JSON_TYPES: dict[str, Any] = {
    "object": lambda x: isinstance(x, dict), "array": lambda x: isinstance(x, list),
    "string": lambda x: isinstance(x, str), "boolean": lambda x: isinstance(x, bool),
    "integer": lambda x: isinstance(x, int) and not isinstance(x, bool),
    "number": lambda x: isinstance(x, int | float) and not isinstance(x, bool)}
LIMITS = {"minimum": (operator.ge, False), "maximum": (operator.le, False),  # (holds, of length)
          "minItems": (operator.ge, True), "maxItems": (operator.le, True),
          "maxLength": (operator.le, True)}


def violations(node: dict[str, Any], x: Any, path: str = "$") -> Iterator[str]:
    """Every way `x` breaks `node` (a JSON Schema of json_schema's subset)."""
    for kw, want in node.items():
        if kw in ANNOTATIONS:
            continue
        if kw == "type":
            if not JSON_TYPES[want](x):
                yield f"{path}: {type(x).__name__} is not {want}"
                return  # the other keywords assume the type
        elif kw == "properties":
            for name, sub in want.items():
                if name in x:
                    yield from violations(sub, x[name], f"{path}.{name}")
        elif kw == "required":
            yield from (f"{path}: {name} missing" for name in want if name not in x)
        elif kw == "additionalProperties":
            assert want is False
            yield from (f"{path}: {k} unknown" for k in x if k not in node["properties"])
        elif kw == "items":
            for i, item in enumerate(x):
                yield from violations(want, item, f"{path}[{i}]")
        elif kw in ("enum", "const"):
            if x not in (want if kw == "enum" else [want]):
                yield f"{path}: {x!r} not in {want!r}"
        else:
            holds, of_length = LIMITS[kw]  # KeyError: an unknown keyword
            if not holds(len(x) if of_length else x, want):
                yield f"{path}: {kw} {want} broken by {x!r}"


def conforms(schema: Schema, message: dict[str, Any]) -> list[str]:
    return list(violations(jsonschema.json_schema(schema), message))


def value(f: Field, controller: str) -> Any:
    """A value of field `f` that the codec accepts."""
    lo = f.lo if f.lo is not None else -1.0
    hi = f.hi if f.hi is not None else 1.0
    if f.kind in ("floats", "ints"):
        n = (f.size if isinstance(f.size, int) else msg.CONTROLLER_JOINTS[controller]
             if f.size == "joints" else min(3, f.max_size))
        one = (lo + hi) / 2 if f.kind == "floats" else int(lo)
        return [one] * n
    if f.kind == "float":
        return (lo + hi) / 2
    if f.kind == "int":
        return int(max(lo, 0))
    if f.kind == "bool":
        return True
    return f.choices[0] if f.choices else "x" * min(5, f.max_len)


def example(schema: Schema) -> dict[str, Any]:
    """An encoded (and codec-validated) message of `schema`, as the JSON the recorder writes."""
    controller = msg.CONTROLLERS[0]  # the joint count of per-controller arrays
    fields = {f.name: (controller if f.name == "controller" else value(f, controller))
              for f in schema.fields}
    payload = codec.encode(schema, fields, codec.Header("unit/test", epoch=10**18, seq=7))
    return json.loads(json.dumps(msgpack.unpackb(codec.unseal(payload))))


@pytest.mark.parametrize("schema", msg.ALL, ids=lambda s: s.name)
def test_an_encoded_message_conforms(schema: Schema) -> None:
    js = jsonschema.json_schema(schema)
    assert js["$schema"] == "https://json-schema.org/draft/2020-12/schema"
    assert (js["title"], js["type"], js["additionalProperties"]) == (schema.name, "object", False)
    assert list(js["properties"]) == [f.name for f in schema.all_fields]
    assert js["required"] == [f.name for f in schema.all_fields if not f.optional]
    for f in schema.all_fields:
        if f.unit:
            assert js["properties"][f.name]["description"].endswith(f"[{f.unit}]")
    json.dumps(js)  # JSON-ready as it is
    assert conforms(schema, example(schema)) == []


def mutations(schema: Schema) -> Iterator[tuple[str, dict[str, Any]]]:
    """(what, message) that the codec refuses, each for a reason JSON can express."""
    base = example(schema)
    yield "missing field", {k: v for k, v in base.items() if k != schema.fields[0].name}
    yield "unknown field", {**base, "extra": 1}
    yield "other version", {**base, "v": schema.version + 1}
    for f in schema.all_fields:
        wrong = "a string" if f.kind != "str" else 3
        yield f"{f.name}: wrong type", {**base, f.name: wrong}
        if f.kind in ("floats", "ints"):
            if f.rows is not None:  # a block's array: its row size times the most rows
                rows = schema.field(f.rows)
                assert rows.hi is not None and isinstance(f.size, int)
                max_items = int(rows.hi) * f.size
            else:
                max_items = jsonschema.MAX_JOINTS if f.size == "joints" else (
                    f.size if isinstance(f.size, int) else f.max_size)
            yield f"{f.name}: too many items", {**base, f.name: base[f.name][:1] * (max_items + 1)}
            yield f"{f.name}: wrong item type", {**base, f.name: [True, *base[f.name][1:]]}
        if f.kind in ("int", "float", "floats", "ints") and f.hi is not None and f.hi < 1e300:
            over = int(f.hi) + 1 if f.kind in ("int", "ints") else f.hi * 2 + 1
            if f.kind in ("floats", "ints"):
                yield f"{f.name}: item above range", {**base, f.name: [over] * len(base[f.name])}
            elif f.name != "v":
                yield f"{f.name}: above range", {**base, f.name: over}
        if f.kind == "str":
            yield f"{f.name}: too long", {**base, f.name: "x" * (f.max_len + 1)}
            if f.choices:
                yield f"{f.name}: not a choice", {**base, f.name: "nonsense"}


@pytest.mark.parametrize("schema", msg.ALL, ids=lambda s: s.name)
def test_what_the_codec_refuses_does_not_conform(schema: Schema) -> None:
    n = 0
    for what, m in mutations(schema):
        with pytest.raises(codec.ProtocolError):
            codec.decode(schema, codec.seal(msgpack.packb(m)))
        assert conforms(schema, m), f"{schema.name}: {what} conforms"
        n += 1
    assert n >= 3 + len(schema.all_fields)  # at least a wrong type per field


def test_the_checker_itself() -> None:
    assert list(violations({"type": "integer"}, True)) != []  # bool is not an integer
    assert list(violations({"type": "number", "minimum": 0.0}, -0.5)) != []
    assert list(violations({"type": "number"}, 2)) == []  # an int is a number
    with pytest.raises(KeyError):
        list(violations({"pattern": "^a"}, "b"))  # unknown keyword: never ignored
