"""Real-time scheduling of a loop process: SCHED_FIFO for every thread, once start-up is over.

The loop processes (router, emulator, servo_comm, force_acq, kinematics) call `promote` after
their warm-up, when only the loop's work remains: a FIFO thread is never time-sliced against
its peers of the same priority, so a CPU-bound warm-up at FIFO would starve the others.
Threads created later (zenoh's, the loops') inherit the policy from their creator (hence no
SCHED_RESET_ON_FORK: the kernel applies it to every clone, threads too, which would put the
loops' threads back at normal scheduling; the loop processes start no other program). The
tools stay at normal scheduling: they must never take a CPU from the loop. The recorder's
reception runs at SCHED_FIFO 1, below every loop, and its writer at normal scheduling
(deploy/record/recorder.py, CAPTURE_PRIORITY).

Why: with normal scheduling (even at nice -10) a message waits behind whatever else runs on
its CPU (the recorder, a compiler, a test) for up to a scheduler tick per hop
(docs/decisions.md, "SCHED_FIFO once the warm-up is over").

Permission: root, CAP_SYS_NICE, or an rtprio limit (`ulimit -r`, /etc/security/limits.conf)
of at least the priority. Without it the process says so in its log (a WARNING naming what
is missing) and runs at normal scheduling; `required` makes it an error instead.
"""

from __future__ import annotations

import logging
import os
import resource

PRIORITY_MAX = 98  # 99 is the kernel's own (migration, watchdog threads)


class RealtimeError(RuntimeError):
    """Real-time scheduling was required and the system refused it."""


def check_priority(priority: int) -> None:
    """0 (normal scheduling) or a SCHED_FIFO priority 1-98."""
    if not 0 <= priority <= PRIORITY_MAX:
        raise ValueError(f"real-time priority must be 0 (off) or 1-{PRIORITY_MAX}, "
                         f"got {priority}")


def promote(priority: int, log: logging.Logger, required: bool = False) -> int:
    """Put every thread of this process under SCHED_FIFO at `priority` (0: leave them);
    returns how many threads were promoted (0 when refused and not `required`)."""
    check_priority(priority)
    if priority == 0:
        return 0
    if not hasattr(os, "sched_setscheduler"):
        return _refused(f"real-time priority {priority}: no SCHED_FIFO on this platform",
                        log, required)
    param = os.sched_param(priority)
    promoted = 0
    for tid in sorted(int(t) for t in os.listdir("/proc/self/task")):
        try:
            os.sched_setscheduler(tid, os.SCHED_FIFO, param)
        except ProcessLookupError:  # the thread ended since the listing
            continue
        except PermissionError as e:
            return _refused(f"real-time priority {priority} refused ({e.strerror}): it needs "
                            f"root, CAP_SYS_NICE or an rtprio limit >= {priority} (ulimit -r "
                            f"is {_rtprio_limit()})", log, required)
        promoted += 1
    log.info("real-time: SCHED_FIFO priority %d on %d threads", priority, promoted)
    return promoted


def _rtprio_limit() -> str:
    soft, _ = resource.getrlimit(resource.RLIMIT_RTPRIO)
    return "unlimited" if soft == resource.RLIM_INFINITY else str(soft)


def _refused(message: str, log: logging.Logger, required: bool) -> int:
    if required:
        raise RealtimeError(message)
    log.warning("%s; running at normal scheduling", message)
    return 0
