"""The emulator's block messages (`RowBlock`): ground truth rows per tick, sensor samples per
sample, in; one message out, that decodes back to the same rows."""

from __future__ import annotations

import numpy as np
import pytest

from handarm.protocol import codec
from handarm.protocol import messages as msg
from handarm.protocol.schema import Schema
from handarm.servo_emulator.blocks import RowBlock


def row(k: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """q, qdot, tips (3, 3) and palm of tick k, each item telling its tick."""
    return (np.full(15, k / 100), np.full(15, -k / 100), np.full((3, 3), float(k)),
            np.full(3, 2.0 * k))


def test_a_block_is_full_after_its_ticks_and_holds_them_in_order() -> None:
    block = RowBlock(msg.TRUTH, 4)
    assert [block.add(k, *row(k)) for k in range(10, 14)] == [False, False, False, True]
    fields = block.take()
    assert (fields["tick"], fields["ticks"], block.rows) == (10, 4, 0)
    payload = codec.encode(msg.TRUTH, fields, codec.Header("emulator", 1, 1, 1, 1))
    rows = msg.truth_rows(codec.decode(msg.TRUTH, payload))
    assert [r["tick"] for r in rows] == [10, 11, 12, 13]
    for k, r in zip(range(10, 14), rows, strict=True):
        q, qdot, tips, palm = row(k)
        assert np.array_equal(r["q"], q) and np.array_equal(r["qdot"], qdot)
        assert np.array_equal(r["tips"], tips.ravel()) and np.array_equal(r["palm"], palm)


def test_a_partial_block_goes_out_as_it_is_and_the_next_starts_afresh() -> None:
    block = RowBlock(msg.TRUTH, 4)
    block.add(7, *row(7))
    block.add(8, *row(8))
    first = block.take()
    assert (first["tick"], first["ticks"], len(first["q"]), len(first["palm"])) == (7, 2, 30, 6)
    assert (first["q"][0], first["q"][15]) == (0.07, 0.08)
    assert not block.add(9, *row(9))
    second = block.take()
    assert (second["tick"], second["ticks"], second["q"].tolist()) == (9, 1, [0.09] * 15)


def test_sensor_samples_two_ticks_apart_decode_to_their_ticks_and_counts() -> None:
    block = RowBlock(msg.SENSOR_SAMPLE, 3)
    for i, k in enumerate((20, 22, 24)):
        tips, palm = np.full((3, 3), float(k)), np.array([0.0, 0.5, -k])
        saturated = np.array([0, 0, 0, i % 2])
        full = block.add(k, tips, palm, saturated)
    assert full
    fields = {**block.take(), "sample": 41, "period_ticks": 2}
    payload = codec.encode(msg.SENSOR_SAMPLE, fields, codec.Header("emulator", 1, 1, 1, 1))
    rows = msg.sensor_rows(codec.decode(msg.SENSOR_SAMPLE, payload))
    assert [(r["tick"], r["sample"]) for r in rows] == [(20, 41), (22, 42), (24, 43)]
    assert [r["tips"][0] for r in rows] == [20.0, 22.0, 24.0]
    assert [r["palm"][2] for r in rows] == [-20.0, -22.0, -24.0]
    assert [r["saturated"].tolist() for r in rows] == [[0, 0, 0, 0], [0, 0, 0, 1], [0, 0, 0, 0]]


def test_a_row_of_the_wrong_shape_is_refused() -> None:
    block = RowBlock(msg.SENSOR_SAMPLE, 2)
    with pytest.raises(ValueError):
        block.add(1, np.zeros(8), np.zeros(3), np.zeros(4))  # 8 of the 9 tip values
    with pytest.raises(ValueError):
        block.add(1, np.zeros(9), np.zeros(3))  # no saturation flags


@pytest.mark.parametrize(("schema", "hi"), [(msg.TRUTH, msg.TRUTH_BLOCK_MAX),
                                            (msg.SENSOR_SAMPLE, msg.SENSOR_BLOCK_MAX)])
@pytest.mark.parametrize("over", [False, True])
def test_a_block_size_the_schema_cannot_carry_is_refused(schema: Schema, hi: int,
                                                         over: bool) -> None:
    rows = hi + 1 if over else 0
    with pytest.raises(ValueError, match=f"{schema.name} block of {rows} rows: must be 1-{hi}"):
        RowBlock(schema, rows)
