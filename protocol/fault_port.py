"""A process's end of fault injection: FaultCommands in on `fault/<role>`, answers out.

Every process of the hardware and the boards has one. It refuses every command unless the
process runs with fault injection enabled (`faults.enabled`); otherwise it parses the
FaultSpec (protocol/fault_spec.py), hands it to the process's `apply` (the interposer for
message faults, the emulated hardware for sensor and controller faults) and answers with
what was injected, or why not, on `fault/reply/<role>`. `poll` is called from a loop of the
process that has time to spare (never blocks).
"""

from __future__ import annotations

import contextlib
import logging
from collections.abc import Callable

import zenoh

from . import keys, session
from . import messages as msg
from .codec import DecodeStats, Encoder
from .fault_spec import FaultSpec, FaultSpecError, parse

Apply = Callable[[FaultSpec], str]


class FaultPort:
    def __init__(self, bus: session.Bus, role: str, enabled: bool, apply: Apply,
                 log: logging.Logger) -> None:
        self.enabled, self.apply, self.log = enabled, apply, log
        self._sub = bus.subscriber(keys.FAULT, role=role)
        self._pub = bus.publisher(keys.FAULT_REPLY, role=role)
        self._enc = Encoder(msg.FAULT_REPLY, role)
        self.stats = DecodeStats()

    def poll(self) -> None:
        """Take every waiting fault command, apply it (or refuse it) and answer."""
        while (sample := self._sub.try_recv()) is not None:
            m = self.stats.decode(msg.FAULT_COMMAND, sample.payload.to_bytes())
            if m is None:
                continue
            accepted, detail = self._take(m["spec"])
            self.log.warning("fault %s: %s", "injected" if accepted else "refused", detail)
            self._pub.put(self._enc.encode({"to": m["sender"], "command_seq": m["seq"],
                                            "accepted": accepted, "detail": detail[:200]}))

    def _take(self, text: str) -> tuple[bool, str]:
        if not self.enabled:
            return False, "fault injection is not enabled in this process (start it with " \
                "--set faults.enabled=true, or `handarm launch --faults`)"
        try:
            return True, self.apply(parse(text))
        except FaultSpecError as e:
            return False, str(e)

    def close(self) -> None:
        with contextlib.suppress(zenoh.ZError, RuntimeError):
            self._sub.undeclare()
