"""Child processes of the project: started with their output in a log file, always reaped.

`Process.stop` asks politely (SIGTERM), then makes the process dump its Python stacks into its
log (SIGABRT: the children run with -X faulthandler) and finally kills it, so that nothing is
ever left running and a hung process leaves evidence. A child also gets SIGTERM when its
parent dies (`_die_with_parent`).
"""

from __future__ import annotations

import ctypes
import os
import signal
import subprocess
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

from handarm.runtime.procstat import context_switches, cpu_seconds

# -X faulthandler: a process that ignores SIGTERM gets SIGABRT, which dumps every thread's
# Python stack into its log before it is killed (see Process.stop)
HANDARM = [sys.executable, "-X", "faulthandler", "-m", "handarm.cli"]
PR_SET_PDEATHSIG = 1  # linux/prctl.h
_PRCTL = getattr(ctypes.CDLL(None), "prctl", None) if sys.platform == "linux" else None


def _die_with_parent() -> None:
    """In the child before exec: SIGTERM when the parent dies, even by SIGKILL (Linux), so that
    a launch killed outright never leaves its processes running. Loaded before the fork: the
    child only makes the system call."""
    if _PRCTL is not None:
        _PRCTL(PR_SET_PDEATHSIG, signal.SIGTERM)


@dataclass(frozen=True)
class Usage:
    """What a process had used at one moment (`Process.usage`)."""

    pid: int
    t_s: float  # time.monotonic() of the reading
    cpu_s: float  # user + system, every thread
    switches: dict[int, tuple[int, int]]  # per thread: (voluntary, involuntary)

    def since(self, before: Usage) -> dict[str, float]:
        """% of one core and context switches per second from `before` (the same process)
        to this: voluntary (blocked: a recv, a sleep) and involuntary (preempted), of the
        threads alive at this reading (those that ended took their counts with them)."""
        wall = self.t_s - before.t_s
        voluntary = involuntary = 0
        for tid, (v, i) in self.switches.items():
            v0, i0 = before.switches.get(tid, (0, 0))
            voluntary, involuntary = voluntary + v - v0, involuntary + i - i0
        return {"cpu_percent": round(100.0 * (self.cpu_s - before.cpu_s) / wall, 1),
                "voluntary_per_s": round(voluntary / wall, 1),
                "involuntary_per_s": round(involuntary / wall, 1)}


class Process:
    """A handarm subprocess whose output goes to a log file; `stop` always reaps it."""

    def __init__(self, args: Sequence[str], log_path: Path, name: str | None = None,
                 nice: int = 0, append: bool = False, prefix: Sequence[str] = ()) -> None:
        """`prefix`: a command the process runs under (`ip netns exec NAME`: another host)."""
        self.args = list(args)
        self.name = name or self.args[0]
        self.log_path = log_path
        self._log = open(log_path, "ab" if append else "wb")  # noqa: SIM115 - closed in stop()
        try:
            self.proc = subprocess.Popen([*prefix, *HANDARM, *self.args],
                                         stdin=subprocess.DEVNULL,
                                         stdout=self._log, stderr=subprocess.STDOUT,
                                         preexec_fn=_die_with_parent)
        except BaseException:
            self._log.close()
            raise
        self.nice = self._renice(nice) if nice else 0
        self._terminated = False  # SIGTERM sent

    def _renice(self, nice: int) -> int:
        """Set the child's niceness at once (its threads, all created later, inherit it);
        raising priority (nice < 0) needs CAP_SYS_NICE: without it the child keeps 0."""
        try:
            os.setpriority(os.PRIO_PROCESS, self.proc.pid, nice)
        except PermissionError:
            return 0
        return nice

    @property
    def pid(self) -> int:
        return self.proc.pid

    def alive(self) -> bool:
        return self.proc.poll() is None

    def usage(self) -> Usage | None:
        """Its CPU time and context switches so far; None once it has been reaped or off
        Linux (/proc)."""
        try:
            return Usage(self.pid, time.monotonic(), cpu_seconds(self.pid),
                         context_switches(self.pid))
        except OSError:
            return None

    def returncode(self) -> int | None:
        return self.proc.poll()

    def log_tail(self, lines: int = 60) -> str:
        try:
            text = self.log_path.read_text(encoding="utf-8", errors="replace")
        except OSError:
            return "(no log)"
        return "\n".join(text.splitlines()[-lines:])

    def signal(self, signum: int) -> None:
        if self.proc.poll() is None:
            self.proc.send_signal(signum)
            self._terminated |= signum == signal.SIGTERM

    def stop(self, timeout: float = 5.0) -> int:
        """SIGTERM, wait; if it does not stop, SIGABRT (its stacks go to the log), then SIGKILL.
        Returns the exit code (negative: the signal that ended it)."""
        try:
            if self.proc.poll() is None:
                # once only: a second SIGTERM can land while the interpreter shuts down, after
                # Python has put the default handlers back, and kill it (exit -15)
                if not self._terminated:
                    self.proc.terminate()
                try:
                    self.proc.wait(timeout)
                except subprocess.TimeoutExpired:
                    self.proc.send_signal(signal.SIGABRT)
                    try:
                        self.proc.wait(5.0)
                    except subprocess.TimeoutExpired:
                        self.proc.kill()
                        self.proc.wait(timeout)
            return int(self.proc.returncode)
        finally:
            self._log.close()
