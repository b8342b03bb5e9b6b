"""Injecting faults into a running system: over the bus, and by signals to its processes.

`Injector` sends FaultSpecs (protocol/fault_spec.py) on `fault/<role>` to the process that
applies them (the publisher of a message stream; the emulator for sensor and controller
faults) and waits for its answer on `fault/reply/<role>`: only a process started with
fault injection enabled accepts (`handarm launch --faults`). On a secured bus it logs in as
the `injector` role, the only one the access control lets publish fault commands.

Process faults are signals, sent on the launch's host to the pids of its processes.json:
kill (SIGKILL), stop (SIGSTOP), cont (SIGCONT). A restart is the launch's job (it owns the
process and its log): `request_restart` leaves a request file in the run's directory, the
launch (interactive, with --faults) kills and restarts the process and rewrites
processes.json, and `request_restart` returns the new pid.
"""

from __future__ import annotations

import json
import os
import signal
import threading
import time
from pathlib import Path
from typing import Any

import zenoh

from handarm.protocol import keys, session
from handarm.protocol import messages as msg
from handarm.protocol.codec import DecodeStats, Encoder
from handarm.protocol.fault_spec import FaultSpec

SIGNALS = {"kill": signal.SIGKILL, "stop": signal.SIGSTOP, "cont": signal.SIGCONT}
REQUESTS = "requests"  # the launch's request directory, inside its run directory


class InjectError(RuntimeError):
    """A fault was refused, or a process fault could not be carried out."""


class Injector:
    def __init__(self, zs: zenoh.Session, deployment: str, sender: str = "injector") -> None:
        self.bus, self.sender = session.Bus(zs, deployment), sender
        self._cv = threading.Condition()
        self._replies: dict[tuple[str, int], dict[str, Any]] = {}  # (replier, command seq)
        self._stats = DecodeStats()
        self._pubs: dict[str, Any] = {}
        # one per key: each key's seq counts that key's commands (one shared count showed as
        # sequence gaps on every fault/<role> key in the recording)
        self._encs: dict[str, Encoder] = {}
        self._sub = zs.declare_subscriber(self.bus.subscription(keys.FAULT_REPLY),
                                          self._on_reply)

    def _on_reply(self, sample: zenoh.Sample) -> None:
        m = self._stats.decode(msg.FAULT_REPLY, sample.payload.to_bytes())
        if m is not None and m["to"] == self.sender:
            with self._cv:
                self._replies[(m["sender"], m["command_seq"])] = m
                self._cv.notify_all()

    def _publisher(self, role: str) -> tuple[Any, Encoder]:
        if role not in self._pubs:
            self._pubs[role] = self.bus.publisher(keys.FAULT, role=role)
            self._encs[role] = Encoder(msg.FAULT_COMMAND, self.sender, validate=True)
        return self._pubs[role], self._encs[role]

    def inject(self, spec: FaultSpec, role: str | None = None, timeout: float = 5.0) -> str:
        """Send `spec` to the process that applies it (`role` for a clear); its answer's
        detail. InjectError if refused, TimeoutError if no answer comes."""
        target = role or spec.publisher_role()
        if target not in keys.HARDWARE_ROLES:
            raise InjectError(f"{spec.describe()}: name the process (one of "
                              f"{', '.join(keys.HARDWARE_ROLES)})")
        with self._cv:
            pub, enc = self._publisher(target)
            pub.put(enc.encode({"spec": spec.to_json()}))
            seq = (target, enc.seq)
            end = time.monotonic() + timeout
            while seq not in self._replies:
                left = end - time.monotonic()
                if left <= 0:
                    raise TimeoutError(f"{target} did not answer the fault command within "
                                       f"{timeout:g} s (is it running?)")
                self._cv.wait(left)
            reply = self._replies.pop(seq)
        if not reply["accepted"]:
            raise InjectError(f"{target} refused: {reply['detail']}")
        return str(reply["detail"])

    def clear(self, roles: tuple[str, ...] = keys.HARDWARE_ROLES, timeout: float = 5.0
              ) -> None:
        for role in roles:
            self.inject(FaultSpec(kind="clear"), role, timeout)

    def close(self) -> None:
        self._sub.undeclare()
        for pub in self._pubs.values():
            pub.undeclare()


# ---------------------------------------------------------------------------- process faults


def pids(run: Path) -> dict[str, int]:
    """name -> pid of a launch's processes (its processes.json)."""
    path = run / "processes.json"
    try:
        table = json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise FileNotFoundError(f"{path}: no processes of a launch there") from None
    except json.JSONDecodeError as e:
        raise InjectError(f"{path}: not JSON ({e})") from None
    return {str(k): int(v) for k, v in table.items()}


def signal_process(run: Path, name: str, action: str) -> int:
    """kill, stop or cont one process of the launch in `run`; its pid."""
    table = pids(run)
    if name not in table:
        raise InjectError(f"no process {name!r} in {run} (processes: {', '.join(table)})")
    try:
        os.kill(table[name], SIGNALS[action])
    except ProcessLookupError:
        raise InjectError(f"process {name} (pid {table[name]}) is not running") from None
    return table[name]


def request_restart(run: Path, name: str, timeout: float = 60.0) -> int:
    """Ask the launch in `run` to restart `name`; the new pid once it runs."""
    before = pids(run)
    if name not in before:
        raise InjectError(f"no process {name!r} in {run} (processes: {', '.join(before)})")
    requests = run / REQUESTS
    requests.mkdir(exist_ok=True)
    (requests / f"restart-{name}").write_text("", encoding="utf-8")
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        now = pids(run).get(name)
        if now is not None and now != before[name]:
            return now
        time.sleep(0.05)
    raise InjectError(f"the launch did not restart {name} within {timeout:g} s (is it an "
                      "interactive launch with --faults?)")
