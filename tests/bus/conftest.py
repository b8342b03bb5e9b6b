"""Fixtures for the bus tests: a router process, lockstep emulator processes, a lockstep client.

The client is servo_emulator/lockstep.py's LockstepClient: it speaks only the protocol and
never imports the emulator. Every process started here is stopped in a fixture teardown, every
session is closed; ports are found fresh (bound to port 0, released, then used).

    def test_x(emulator: EmulatorLauncher) -> None:
        bus = emulator("emulator.held_object=false")  # a fresh emulator (at tick 1), a client
        hold = bus.start_running(["puma"])["puma"]     # first set-point = hold_q: RUNNING
        states = bus.step({"puma": (hold, None)})      # set-points, Tick{k}, the states of k
        status = bus.counters("puma", bus.hold_setpoints)  # the next periodic status

Every message is decoded with the codec; a message that does not decode fails the test's
teardown (the emulator must only publish what SPEC.md allows).
"""

from __future__ import annotations

import itertools
import os
import shutil
import uuid
import warnings
from collections.abc import Iterator
from pathlib import Path

import pytest
import zenoh

from handarm.deploy.system.launch import ROUTER_SOCKET, socket_directory
from handarm.deploy.system.processes import Process
from handarm.protocol import session
from handarm.runtime.net import free_port, wait_listening
from handarm.servo_emulator.lockstep import (
    START_TIMEOUT_S,
    BusError,
    LockstepClient,
    client_config,
)

# ---------------------------------------------------------------------------------------------
# Fixtures


@pytest.fixture(scope="module")
def router(tmp_path_factory: pytest.TempPathFactory) -> Iterator[str]:
    """A `handarm router` process (one per test module) on a fresh port and on a unix socket;
    yields the socket's endpoint: the tests' clients stand in for the loop, which links over
    it as a launch's does (session.ONLY_LOOPS_HOLD; a network client is sent DROP and bounded
    by rate_limits)."""
    port = free_port()
    sockets = socket_directory()
    endpoint = f"{session.LOOP_PROTOCOL}/{sockets / ROUTER_SOCKET}"
    logs = tmp_path_factory.mktemp("router")
    proc = Process(["router", "--listen", f"tcp/127.0.0.1:{port}", "--listen", endpoint],
                   logs / "router.log")
    try:
        try:
            wait_listening(port, START_TIMEOUT_S)
        except RuntimeError as e:
            raise BusError(f"{e}\nrouter log:\n{proc.log_tail()}") from None
        yield endpoint
    finally:
        running = proc.alive()
        code = proc.stop()
        shutil.rmtree(sockets, ignore_errors=True)
    if running and code != 0:
        warn_unclean_stop(proc, code)


class UncleanStop(UserWarning):
    """A process did not exit with 0 on SIGTERM (not this module's subject: see the log)."""


def warn_unclean_stop(proc: Process, code: int) -> None:
    """Shown in pytest's warnings summary, with the stacks faulthandler dumped on SIGABRT.
    (Seen: handarm/runtime/signals.py's StopFlag sets a threading.Event from the signal
    handler while the main thread is inside Event.wait on the same lock: a self-deadlock now
    and then.)"""
    warnings.warn(UncleanStop(f"{' '.join(proc.args[:1])} exited {code} on SIGTERM "
                              f"(a hang, see its stacks):\n{proc.log_tail()}"), stacklevel=2)


class EmulatorLauncher:
    """Starts lockstep emulators (each in its own deployment) with a client on each."""

    _ids = itertools.count()

    def __init__(self, endpoint: str, logs: Path) -> None:
        self.endpoint = endpoint
        self.logs = logs
        self._running: list[tuple[LockstepClient | None, Process]] = []

    def __call__(self, *overrides: str) -> LockstepClient:
        deployment = f"emu{os.getpid() % 10000}-{next(self._ids)}-{uuid.uuid4().hex[:6]}"
        # the client first: its subscriptions exist before the emulator publishes anything
        zsession = zenoh.open(client_config(self.endpoint))
        client: LockstepClient | None = None
        proc: Process | None = None
        try:
            client = LockstepClient(zsession, deployment)
            args = ["emulator", "--connect", self.endpoint, "--clock", "lockstep",
                    "--set", f"bus.deployment={deployment}"]
            for o in overrides:
                args += ["--set", o]
            proc = Process(args, self.logs / f"{deployment}.log")
            client.process = proc
            self._running.append((client, proc))
            client.wait_emulator()
        except BaseException:
            if proc is None:
                if client is not None:
                    client.close()
                else:
                    zsession.close()
            raise
        return client

    def close(self) -> None:
        undecodable: list[str] = []
        while self._running:
            client, proc = self._running.pop()
            running = proc.alive()  # one that died during its test failed that test already
            try:
                if client is not None:
                    client.close()
                    undecodable += client.decode_errors[:5]
            finally:
                code = proc.stop()
            if running and code != 0:
                warn_unclean_stop(proc, code)
        if undecodable:
            raise BusError("the emulator published messages that do not decode:\n"
                           + "\n".join(undecodable))


@pytest.fixture(scope="module")
def module_launcher(router: str, tmp_path_factory: pytest.TempPathFactory
                    ) -> Iterator[EmulatorLauncher]:
    """Emulators shared by the tests of a module (stopped when the module ends)."""
    launcher = EmulatorLauncher(router, tmp_path_factory.mktemp("emulators"))
    try:
        yield launcher
    finally:
        launcher.close()


@pytest.fixture
def emulator(router: str, tmp_path: Path) -> Iterator[EmulatorLauncher]:
    """`emulator("key=value", ...)`: a fresh lockstep emulator with these --set overrides and
    a LockstepClient on its deployment (at tick 1); stopped when the test ends."""
    launcher = EmulatorLauncher(router, tmp_path)
    try:
        yield launcher
    finally:
        launcher.close()
