"""Local helpers for starting processes: a free TCP port, and waiting for a listener (a TCP
port or a unix socket)."""

from __future__ import annotations

import socket
import time
from collections.abc import Callable
from pathlib import Path


def free_port() -> int:
    """A TCP port on 127.0.0.1 that nothing listens on right now."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def wait_listening(port: int, timeout: float) -> None:
    """Return once something accepts connections on 127.0.0.1:port; raise after `timeout`."""
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        try:
            socket.create_connection(("127.0.0.1", port), 0.2).close()
            return
        except OSError:
            time.sleep(0.05)
    raise RuntimeError(f"nothing listens on 127.0.0.1:{port} after {timeout:.0f} s")


def wait_socket(path: Path, timeout: float, check: Callable[[], None]) -> None:
    """Return once the unix socket `path` exists (a zenoh peer listens there); `check()`
    between looks (it raises if the process that should listen died); TimeoutError after
    `timeout`."""
    end = time.monotonic() + timeout
    while not path.exists():
        check()
        if time.monotonic() > end:
            raise TimeoutError(f"nothing listens on {path} after {timeout:.0f} s")
        time.sleep(0.02)
