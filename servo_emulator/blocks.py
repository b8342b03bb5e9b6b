"""Rows of consecutive ticks sent as one block message (GroundTruth, SensorSample).

Each message costs the emulator, the router and every receiver a wake-up of their threads, so
the streams that change every tick (or every sensor sample) go out once per set-point period,
a row per tick or sample: one message where there were four at the 250 Hz kinematics rate.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from handarm.protocol.schema import Schema


class RowBlock:
    """The rows of one block message of `schema` (its fields with `rows`), up to `rows` rows.

    `add` copies a row into the block's buffers; `take` returns the message's fields (the first
    row's tick, the row count and each array) and empties the block."""

    def __init__(self, schema: Schema, rows: int) -> None:
        arrays = [f for f in schema.fields if f.rows is not None]
        self.count = arrays[0].rows
        assert self.count is not None and all(f.rows == self.count for f in arrays)
        hi = schema.field(self.count).hi
        assert hi is not None
        if not 1 <= rows <= hi:
            raise ValueError(f"{schema.name} block of {rows} rows: must be 1-{int(hi)}")
        self.capacity = rows
        self.buffers = {f.name: np.zeros((rows, int(f.size)),  # type: ignore[arg-type]
                                         dtype=np.int64 if f.kind == "ints" else float)
                        for f in arrays}
        self._rows = tuple(self.buffers.values())
        self.first = 0  # the first row's tick
        self.rows = 0

    def add(self, tick: int, *values: np.ndarray) -> bool:
        """One row, its arrays in the schema's field order; True when the block is full (send
        it: `take`)."""
        i = self.rows
        if i == 0:
            self.first = tick
        for buffer, value in zip(self._rows, values, strict=True):
            buffer[i] = value.ravel()
        self.rows = i + 1
        return self.rows == self.capacity

    def take(self) -> dict[str, Any]:
        """The block's fields of the rows held (at least one), and an empty block. The arrays
        are views of the block's buffers: encode them before the next `add`."""
        n, self.rows = self.rows, 0
        return {"tick": self.first, self.count: n,
                **{name: buffer[:n].ravel() for name, buffer in self.buffers.items()}}
