"""The operator's view of a running system: latest status, diagnostics, who is alive; commands.

Used by `handarm launch`, `handarm ctl`, the latency bench and the tests. Receives with
callbacks that only decode and keep the newest message (cheap: it must never slow the
session), publishes OperatorCommands on ops/command.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import zenoh

from handarm.protocol import credentials, keys, session
from handarm.protocol import messages as msg
from handarm.protocol.codec import DecodeStats, Encoder

Message = dict[str, Any]
HANDLER = {"reset": "servo_comm", "estop": "servo_comm", "task": "kinematics",
           "behaviour": "kinematics", "tare": "force_acq"}  # who answers each command


def client_config(endpoint: str, users: Path | None, tls_ca: Path | None,
                  role: str = "operator") -> zenoh.Config:
    """A tool's session (the launch's own, `handarm ctl`, `handarm inject`): logged in as
    `role` on a secured bus, trusting `tls_ca` on TLS links."""
    login: dict[str, Any] = {} if users is None else {
        "user": role, "password": credentials.password(users, role)}
    return session.make_config("client", [endpoint], **login, observer=True,
                               extra=None if tls_ca is None else session.tls_options(
                                   root_ca=tls_ca))


class Operator:
    def __init__(self, zs: zenoh.Session, deployment: str, sender: str = "operator") -> None:
        self.deployment = deployment
        self.lock = threading.Lock()
        self.status: Message | None = None
        self.diag: Message | None = None
        self.controllers: dict[str, Message] = {}
        self.inputs: dict[str, Message] = {}  # each process's InputStatus, by role
        self.alive: set[str] = set()  # roles holding proc/<role>/alive
        self.stats = DecodeStats()
        bus = session.Bus(zs, deployment)
        self.replies: dict[int, Message] = {}  # the boards' answers to our commands, by seq
        self.sender = sender
        self._subs = [
            zs.declare_subscriber(bus.subscription(keys.SYS_STATUS),
                                  self._keep("status", msg.SYSTEM_STATUS)),
            zs.declare_subscriber(bus.subscription(keys.SYS_DIAG),
                                  self._keep("diag", msg.SOLVER_DIAGNOSTICS)),
            zs.declare_subscriber(bus.subscription(keys.CTRL_STATUS), self._on_controller),
            zs.declare_subscriber(bus.subscription(keys.OPS_REPLY), self._on_reply),
            zs.declare_subscriber(bus.subscription(keys.PROC_INPUTS), self._on_inputs),
            zs.liveliness().declare_subscriber(bus.subscription(keys.PROC_ALIVE),
                                               self._on_alive, history=True),
        ]
        self._pub = bus.publisher(keys.OPS_COMMAND)
        self._enc = Encoder(msg.OPERATOR_COMMAND, sender, validate=True)

    def _keep(self, attr: str, schema: Any) -> Callable[[zenoh.Sample], None]:
        def on_sample(sample: zenoh.Sample) -> None:
            m = self.stats.decode(schema, sample.payload.to_bytes())
            if m is not None:
                with self.lock:
                    setattr(self, attr, m)
        return on_sample

    def _on_controller(self, sample: zenoh.Sample) -> None:
        c = str(sample.key_expr).split("/")[-2]
        m = self.stats.decode(msg.CONTROLLER_STATUS, sample.payload.to_bytes(),
                              msg.CONTROLLER_JOINTS.get(c))
        if m is not None:
            with self.lock:
                self.controllers[c] = m

    def _on_inputs(self, sample: zenoh.Sample) -> None:
        m = self.stats.decode(msg.INPUT_STATUS, sample.payload.to_bytes())
        if m is not None:
            with self.lock:
                self.inputs[str(sample.key_expr).split("/")[-2]] = m

    def refused(self) -> dict[str, dict[str, Any]]:
        """Per process: what it refused on its inputs ({reason: count}, the nonzero ones) and
        the newest refusal, from its newest InputStatus."""
        with self.lock:
            return {role: {"refused": {r: int(n) for r, n in zip(
                msg.REJECT_REASONS, m["rejected"], strict=True) if n},
                "last": m["last_reject"]} for role, m in sorted(self.inputs.items())}

    def refused_total(self, role: str, timeout: float = 3.0) -> int:
        """The messages `role` has refused on its inputs, from an InputStatus that came after
        this call (TimeoutError if none does within `timeout`)."""
        with self.lock:
            self.inputs.pop(role, None)
        self.wait(lambda o: role in o.inputs, timeout, f"{role}'s input status")
        with self.lock:
            return int(sum(self.inputs[role]["rejected"]))

    def _on_reply(self, sample: zenoh.Sample) -> None:
        m = self.stats.decode(msg.OPERATOR_REPLY, sample.payload.to_bytes())
        if m is not None and m["to"] == self.sender:
            with self.lock:
                self.replies[m["command_seq"]] = m

    def _on_alive(self, sample: zenoh.Sample) -> None:
        role = str(sample.key_expr).split("/")[-2]
        with self.lock:
            if sample.kind == zenoh.SampleKind.PUT:
                self.alive.add(role)
            else:
                self.alive.discard(role)

    def send(self, command: str, argument: str = "") -> int:
        """Publish one command; its seq (the boards' replies carry it). A reset carries the
        reset_nonce of the newest SystemStatus received (0 if none: servo_comm refuses it)."""
        with self.lock:
            nonce = self.status["reset_nonce"] if command == "reset" and self.status else 0
        self._pub.put(self._enc.encode({"command": command, "argument": argument,
                                        "nonce": nonce}))
        return self._enc.seq

    def request(self, command: str, argument: str = "", timeout: float = 5.0) -> Message:
        """Send a command and wait for the answer of the board that handles it
        (messages.OPERATOR_REPLY); TimeoutError if none comes. A reset first waits (within
        `timeout`) for a SystemStatus, whose nonce it carries."""
        if command == "reset":
            end = time.monotonic() + timeout
            self.wait(lambda o: o.status is not None, timeout, "the system's status")
            timeout = max(0.1, end - time.monotonic())
        seq = self.send(command, argument)
        board = HANDLER[command]
        self.wait(lambda o: seq in o.replies, timeout, f"{board}'s answer to {command}")
        with self.lock:
            return self.replies.pop(seq)

    def wait(self, predicate: Callable[[Operator], bool], timeout: float, what: str,
             check: Callable[[], None] | None = None) -> None:
        """Poll `predicate(self)` every 10 ms; TimeoutError naming `what` after `timeout`.
        `check` runs at every poll (e.g. raise if a child process died)."""
        end = time.monotonic() + timeout
        while True:
            with self.lock:
                if predicate(self):
                    return
            if check is not None:
                check()
            if time.monotonic() > end:
                raise TimeoutError(f"{what} not seen within {timeout:g} s")
            time.sleep(0.01)

    def mode(self) -> str:
        return "" if self.status is None else str(self.status["mode"])

    def close(self) -> None:
        for sub in self._subs:
            sub.undeclare()
