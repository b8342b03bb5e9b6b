"""Terminal output shared by the commands: a progress line and plain tables."""

from __future__ import annotations

import sys
from collections.abc import Sequence
from typing import TextIO


class ProgressLine:
    """One live line on a terminal; a line per quarter when the stream is not a terminal."""

    def __init__(self, stream: TextIO = sys.stderr) -> None:
        self.stream = stream
        self.tty = stream.isatty()
        self._last_quarter: dict[str, int] = {}

    def update(self, label: str, fraction: float) -> None:
        if self.tty:
            self.stream.write(f"\r{label} {100 * fraction:5.1f}%\x1b[K")
            if fraction >= 1.0:
                self.stream.write("\n")
            self.stream.flush()
            return
        quarter = int(4 * fraction + 1e-9)
        if quarter > self._last_quarter.get(label, 0):
            self._last_quarter[label] = quarter
            self.stream.write(f"{label} {25 * quarter}%\n")
            self.stream.flush()


def table(headers: Sequence[str], rows: Sequence[Sequence[object]]) -> str:
    """A left-aligned plain-text table."""
    cells = [[str(h) for h in headers]] + [[_fmt(c) for c in row] for row in rows]
    widths = [max(len(r[i]) for r in cells) for i in range(len(headers))]
    lines = ["  ".join(c.ljust(w) for c, w in zip(r, widths, strict=True)).rstrip()
             for r in cells]
    lines.insert(1, "  ".join("-" * w for w in widths))
    return "\n".join(lines)


def _fmt(value: object) -> str:
    if value is None:
        return "-"
    if isinstance(value, float):
        return f"{value:.4g}"
    return str(value)
