"""What Linux's /proc/PID/stat says of a process: its CPU time so far."""

from __future__ import annotations

import os


def cpu_seconds(pid: int) -> float:
    """CPU seconds (user + system, every thread) process `pid` has used; OSError if it is
    gone (or not on Linux)."""
    with open(f"/proc/{pid}/stat", encoding="ascii") as f:
        fields = f.read().rsplit(")", 1)[1].split()  # after the command's name, from field 3
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")
