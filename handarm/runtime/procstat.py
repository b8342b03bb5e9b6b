"""What Linux's /proc says of a process: its CPU time and its context switches so far."""

from __future__ import annotations

import os


def cpu_seconds(pid: int) -> float:
    """CPU seconds (user + system, every thread) process `pid` has used; OSError if it is
    gone (or not on Linux)."""
    with open(f"/proc/{pid}/stat", encoding="ascii") as f:
        fields = f.read().rsplit(")", 1)[1].split()  # after the command's name, from field 3
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def context_switches(pid: int) -> dict[int, tuple[int, int]]:
    """{thread id: (voluntary, involuntary)} context switches of every thread process `pid`
    has now: a thread that blocks (a recv, a sleep) switches voluntarily, one preempted
    involuntarily. OSError if the process is gone."""
    out = {}
    for tid in os.listdir(f"/proc/{pid}/task"):
        voluntary = involuntary = 0
        try:
            with open(f"/proc/{pid}/task/{tid}/status", encoding="ascii") as f:
                for line in f:
                    if line.startswith("voluntary_ctxt_switches:"):
                        voluntary = int(line.split()[1])
                    elif line.startswith("nonvoluntary_ctxt_switches:"):
                        involuntary = int(line.split()[1])
        except FileNotFoundError:  # a thread that ended between the listing and the read
            continue
        out[int(tid)] = (voluntary, involuntary)
    return out
