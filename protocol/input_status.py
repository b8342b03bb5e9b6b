"""A process's refusals on its inputs, on `proc/<role>/inputs` (InputStatus), and in its log.

Every receiver counts what it refuses per reason (`codec.DecodeStats`, one per input); this
sums them and tells a client: an InputStatus at `PERIOD_S`, and within `MIN_GAP_S` of a new
refusal (a flood of bad messages costs one status per MIN_GAP_S), and a warning at most every
`LOG_EVERY_S` naming what was refused since the last one. `poll(now_s)` is called often (a
board's main thread, the emulator's tick); it publishes when due.
"""

from __future__ import annotations

import logging
from collections import Counter
from collections.abc import Mapping

from . import keys, session
from . import messages as msg
from .codec import DecodeStats, Encoder

PERIOD_S = 1.0
MIN_GAP_S = 0.1
LOG_EVERY_S = 1.0


class InputReport:
    def __init__(self, bus: session.Bus, role: str, stats: Mapping[str, DecodeStats],
                 log: logging.Logger) -> None:
        self._pub = bus.publisher(keys.PROC_INPUTS, role=role)
        self._enc = Encoder(msg.INPUT_STATUS, role)
        self.stats, self.log = stats, log
        self._sent_s = self._logged_s = -1e9
        self._seen = {name: 0 for name in stats}  # each input's rejects at the last poll
        self._logged: Counter[tuple[str, str]] = Counter()  # (input, reason) at the last log
        self.last = ""
        self._pending = False  # a refusal not yet in a status

    def totals(self) -> tuple[int, list[int]]:
        """(accepted, rejected per reason in REJECT_REASONS order) over every input."""
        rejected: Counter[str] = Counter()
        for s in self.stats.values():
            rejected.update(s.rejected)
        return (sum(s.accepted for s in self.stats.values()),
                [rejected[r] for r in msg.REJECT_REASONS])

    def poll(self, now_s: float) -> None:
        for name, s in self.stats.items():
            n = s.total_rejected
            if n != self._seen[name]:
                self._seen[name], self._pending = n, True
                self.last = f"{name}: {s.last_detail}"[:200]
        since = now_s - self._sent_s
        if (self._pending and since >= MIN_GAP_S) or since >= PERIOD_S:
            accepted, rejected = self.totals()
            self._pub.put(self._enc.encode({"accepted": accepted, "rejected": rejected,
                                            "last_reject": self.last}))
            self._sent_s, self._pending = now_s, False
        if now_s - self._logged_s >= LOG_EVERY_S:
            self._log_news(now_s)

    def _log_news(self, now_s: float) -> None:
        counts = Counter({(name, reason): n for name, s in self.stats.items()
                          for reason, n in s.rejected.items()})
        news = counts - self._logged
        if news:
            self.log.warning("refused since the last report: %s; the newest: %s", ", ".join(
                f"{n} {name} {reason}" for (name, reason), n in sorted(news.items())),
                self.last)
            self._logged = counts
            self._logged_s = now_s
