"""The emulator's ground truth in blocks of ticks (`TruthBlock`): rows in, one message out."""

from __future__ import annotations

import numpy as np
import pytest

from handarm.protocol import codec
from handarm.protocol import messages as msg
from handarm.servo_emulator.process import TruthBlock


def row(k: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """q, qdot, tips (3, 3) and palm of tick k, each item telling its tick."""
    return (np.full(15, k / 100), np.full(15, -k / 100), np.full((3, 3), float(k)),
            np.full(3, 2.0 * k))


def test_a_block_is_full_after_its_ticks_and_holds_them_in_order() -> None:
    block = TruthBlock(4)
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
    block = TruthBlock(4)
    block.add(7, *row(7))
    block.add(8, *row(8))
    first = block.take()
    assert (first["tick"], first["ticks"], len(first["q"]), len(first["palm"])) == (7, 2, 30, 6)
    assert (first["q"][0], first["q"][15]) == (0.07, 0.08)
    assert not block.add(9, *row(9))
    second = block.take()
    assert (second["tick"], second["ticks"], second["q"].tolist()) == (9, 1, [0.09] * 15)


@pytest.mark.parametrize("ticks", [0, msg.TRUTH_BLOCK_MAX + 1])
def test_a_block_size_the_schema_cannot_carry_is_refused(ticks: int) -> None:
    with pytest.raises(ValueError, match=f"truth block of {ticks} ticks"):
        TruthBlock(ticks)
