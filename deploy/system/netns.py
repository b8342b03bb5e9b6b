"""Hosts on one machine: network namespaces joined to the router's by veth pairs.

A `Host` is a network namespace with one veth pair to the root namespace, where the router
runs: the router listens on the pair's root-side address too, and a process started in the
host (`prefix`: `ip netns exec NAME ...`) connects there. `partition()` sets the root-side
link down (the host's processes keep running, their links to the router are cut: a network
partition, netem being unavailable here); `heal()` sets it up again. Needs root (CAP_NET_ADMIN)
and iproute2: `unavailable()` says why not, and tests skip with that reason.
"""

from __future__ import annotations

import contextlib
import os
import shutil
import subprocess
from dataclasses import dataclass


class NetnsError(RuntimeError):
    """An `ip` command failed (its message included)."""


def _ip(*args: str) -> None:
    proc = subprocess.run(["ip", *args], capture_output=True, text=True, timeout=10)
    if proc.returncode != 0:
        raise NetnsError(f"ip {' '.join(args)}: {proc.stderr.strip() or proc.returncode}")


def unavailable() -> str | None:
    """Why hosts cannot be made here (None: they can)."""
    if shutil.which("ip") is None:
        return "iproute2 (`ip`) is not installed"
    if os.geteuid() != 0:
        return "network namespaces need root (CAP_NET_ADMIN)"
    probe = f"ha-probe-{os.getpid()}"
    try:
        _ip("netns", "add", probe)
        _ip("netns", "del", probe)
    except NetnsError as e:
        return f"cannot create a network namespace: {e}"
    return None


@dataclass
class Host:
    """One namespace `ha<pid>-<index>` with the subnet 10.213.<index>.0/30."""

    index: int
    created: bool = False

    @property
    def name(self) -> str:
        return f"ha{os.getpid()}-{self.index}"

    @property
    def _root_if(self) -> str:  # interface names: at most 15 characters
        return f"ha{os.getpid() % 100000}r{self.index}"

    @property
    def router_ip(self) -> str:
        """The router's address as seen from the host."""
        return f"10.213.{self.index}.1"

    @property
    def prefix(self) -> list[str]:
        return ["ip", "netns", "exec", self.name]

    def create(self) -> Host:
        peer = f"ha{os.getpid() % 100000}h{self.index}"
        _ip("netns", "add", self.name)
        self.created = True
        _ip("link", "add", self._root_if, "type", "veth", "peer", "name", peer)
        _ip("link", "set", peer, "netns", self.name)
        _ip("addr", "add", f"{self.router_ip}/30", "dev", self._root_if)
        _ip("-n", self.name, "addr", "add", f"10.213.{self.index}.2/30", "dev", peer)
        _ip("link", "set", self._root_if, "up")
        _ip("-n", self.name, "link", "set", peer, "up")
        _ip("-n", self.name, "link", "set", "lo", "up")
        return self

    def partition(self) -> None:
        _ip("link", "set", self._root_if, "down")

    def heal(self) -> None:
        _ip("link", "set", self._root_if, "up")

    def remove(self) -> None:
        """The namespace and its veth pair (deleting one end deletes both)."""
        if self.created:
            self.created = False
            _ip("netns", "del", self.name)
            with contextlib.suppress(NetnsError):  # gone with the namespace, or about to
                _ip("link", "del", self._root_if)
