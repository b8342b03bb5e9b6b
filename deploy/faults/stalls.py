"""`handarm stalls`: how long each CPU of this machine goes without running, a probe per CPU.

A 20 ms watchdog assumes that the loop's CPUs run. On a virtual machine they may not: the host
can leave a vCPU unrun for 10-20 ms (docs/measurements.md, "The host"), and every
thread on it waits, the loop's included. The probe measures those stalls and tells them
apart from the guest's own. There is one probe process per CPU, pinned to it at SCHED_FIFO
(priority 98 by default; `handarm faults` runs them at BESIDE_THE_LOOPS). Like cyclictest,
it wakes every `period` on an absolute deadline and measures how late it woke. A wake later
than `threshold` is a stall. Its kind comes from the probe's run-queue delay over that wake
(/proc/thread-self/schedstat, second field):

- **host**: the thread ran as soon as it was woken (run delay under half the lateness). So
  the timer could not fire on time: the vCPU was not running (or, rarely, the guest kernel
  ran that long with interrupts off, or the probe itself was stopped);
- **guest**: the thread was woken on time and waited on the run queue. Something in the
  guest held the CPU: a kernel thread (the kernel here does not preempt itself) or a task of
  a higher priority (beside the system, at BESIDE_THE_LOOPS: the loops too).

A probe costs a few per cent of its CPU at the default 2 ms period, more at shorter ones (a
vCPU's wake from idle costs a VM exit or two; figures in docs/measurements.md).

On exit (SIGTERM, or its --duration) each probe writes its stalls as JSON lines, on the
monotonic clock the recording uses (`stalls-cpuN.jsonl`), and a summary line: what it
watched, its wakes, and the lateness percentiles from a 10 us histogram. `handarm faults`
runs the probes through its scenarios, and its judge names the host stalls that came just
before a false fault.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import signal
import time
from collections.abc import Iterable, Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

from handarm.console import ProgressLine, table
from handarm.deploy.system.processes import Process
from handarm.runtime import log, realtime
from handarm.runtime.signals import StopFlag

# The probes' priority beside a running system: above every normal task (at normal scheduling
# a probe waits behind the recorder and the tools), below the loops (FIFO 10), so that a probe
# never takes a loop's CPU (at 98 each wake preempts a loop thread).
BESIDE_THE_LOOPS = 1
DURATION_S = 60.0
PERIOD_MS = 2.0
THRESHOLD_MS = 4.0
BIN_NS = 10_000  # the lateness histogram's bins ...
BINS = 10_000  # ... up to 100 ms; later wakes go in the last bin (their stall lines are exact)
PERCENTILES = (50.0, 99.0, 99.9)


@dataclass(frozen=True)
class Stall:
    """A wake of CPU `cpu`'s probe `late_ns` after its deadline `t_ns` (monotonic clock)."""

    cpu: int
    t_ns: int
    late_ns: int
    run_delay_ns: int  # of that wake: waiting on the run queue once woken

    @property
    def kind(self) -> str:
        """host: the vCPU did not run (the probe ran once woken); guest: the guest held it."""
        return "host" if 2 * self.run_delay_ns < self.late_ns else "guest"

    @property
    def end_ns(self) -> int:
        return self.t_ns + self.late_ns


@dataclass(frozen=True)
class Summary:
    """One CPU's probe over its run."""

    cpu: int
    period_ns: int
    threshold_ns: int
    priority: int  # SCHED_FIFO; 0: normal scheduling (asked for, or refused)
    t0_ns: int  # what it watched (monotonic clock)
    t1_ns: int
    steal_ms: float  # the time the host ran something else on this vCPU, by the kernel's count
    wakes: int
    late_us: dict[str, float]  # p50, p99, p99.9, max
    stalls: list[Stall]

    def of_kind(self, kind: str) -> list[Stall]:
        return [s for s in self.stalls if s.kind == kind]


def _percentiles_us(hist: Sequence[int], max_ns: int) -> dict[str, float]:
    """From the histogram's counts (nearest rank, a bin's upper edge); max is exact."""
    total = sum(hist)
    out: dict[str, float] = {}
    for p in PERCENTILES:
        want, seen = max(1, math.ceil(p * total / 100.0 - 1e-9)), 0
        for i, n in enumerate(hist):
            seen += n
            if seen >= want:
                out[f"p{p:g}"] = min((i + 1) * BIN_NS, max_ns) / 1e3
                break
        else:
            out[f"p{p:g}"] = 0.0
    out["max"] = max_ns / 1e3
    return out


def steal_ticks(cpu: int) -> int:
    """CPU `cpu`'s steal time so far, in clock ticks (/proc/stat: the 8th count of its line)."""
    with open("/proc/stat", encoding="ascii") as f:
        for line in f:
            if line.startswith(f"cpu{cpu} "):
                return int(line.split()[8])
    raise ValueError(f"/proc/stat: no line for cpu{cpu}")


def probe(cpu: int, period_ns: int, threshold_ns: int, priority: int, out: Path,
          stop: StopFlag, until_ns: int | None = None) -> Summary:
    """Run CPU `cpu`'s probe until `stop` (or the monotonic `until_ns`), then write its
    stalls and its summary to `out`. The loop does no I/O (a write can block on the disk,
    which would pass for a stall). No other Python thread may run in the process (the
    interpreter's lock would couple the probe to that thread's CPU)."""
    if period_ns <= 0 or threshold_ns <= 0:
        raise ValueError(f"period {period_ns} ns, threshold {threshold_ns} ns: must be > 0")
    os.sched_setaffinity(0, {cpu})
    hist = [0] * BINS
    stalls: list[Stall] = []
    wakes = max_late = 0
    fd = os.open("/proc/thread-self/schedstat", os.O_RDONLY)
    try:
        steal0 = steal_ticks(cpu)
        run_delay = int(os.pread(fd, 128, 0).split()[1])
        t0 = time.monotonic_ns()
        deadline = t0 + period_ns
        while not stop.is_set() and (until_ns is None or deadline < until_ns):
            now = time.monotonic_ns()
            if deadline > now:
                time.sleep((deadline - now) * 1e-9)
                now = time.monotonic_ns()
            late = now - deadline
            delay = int(os.pread(fd, 128, 0).split()[1])
            wakes += 1
            hist[min(late // BIN_NS, BINS - 1)] += 1
            max_late = max(max_late, late)
            if late > threshold_ns:
                stalls.append(Stall(cpu, deadline, late, delay - run_delay))
            run_delay = delay
            # the next deadline on the grid; after a stall, from now (no burst of wakes)
            deadline = deadline + period_ns if late < period_ns else now + period_ns
    finally:
        os.close(fd)
    steal_ms = (steal_ticks(cpu) - steal0) * 1e3 / os.sysconf("SC_CLK_TCK")
    summary = Summary(cpu, period_ns, threshold_ns, priority, t0, time.monotonic_ns(),
                      steal_ms, wakes, _percentiles_us(hist, max_late), stalls)
    part = out.with_name(out.name + ".part")  # a reader never sees half a file
    part.write_text("".join(json.dumps({"stall": asdict(x)}) + "\n" for x in stalls) +
                    json.dumps({"summary": {k: v for k, v in asdict(summary).items()
                                            if k != "stalls"}}) + "\n", encoding="utf-8")
    part.replace(out)
    return summary


def read(path: Path) -> Summary:
    """One probe's file; ValueError if it never finished (no summary line) or is not one."""
    stalls: list[Stall] = []
    summary: dict[str, Any] | None = None
    for n, line in enumerate(path.read_text(encoding="utf-8").splitlines(), 1):
        try:
            row = json.loads(line)
            if "stall" in row:
                stalls.append(Stall(**row["stall"]))
            elif "summary" in row:
                summary = row["summary"]
            else:
                raise ValueError("neither a stall nor a summary")
        except (ValueError, TypeError) as e:
            raise ValueError(f"{path}:{n}: not a probe's line ({e})") from None
    if summary is None:
        raise ValueError(f"{path}: no summary line: the probe did not finish")
    try:
        return Summary(**summary, stalls=stalls)
    except TypeError as e:
        raise ValueError(f"{path}: not a probe's summary ({e})") from None


def read_all(directory: Path) -> list[Summary]:
    """Every probe's file in `directory` (stalls-cpuN.jsonl), by CPU; [] if there is none."""
    return sorted((read(p) for p in directory.glob("stalls-cpu*.jsonl")),
                  key=lambda s: s.cpu)


def before(summaries: Iterable[Summary], t_ns: int, window_ns: int) -> list[Stall]:
    """The host stalls that overlap the `window_ns` before `t_ns` (a false fault's time)."""
    return sorted((s for summary in summaries for s in summary.of_kind("host")
                   if s.end_ns >= t_ns - window_ns and s.t_ns <= t_ns),
                  key=lambda s: s.t_ns)


# ---------------------------------------------------------------------------------- processes


def start(directory: Path, logs: Path, priority: int = realtime.PRIORITY_MAX,
          period_ms: float = PERIOD_MS, threshold_ms: float = THRESHOLD_MS,
          duration_s: float | None = None) -> list[Process]:
    """A probe process per CPU this process may run on; each writes
    directory/stalls-cpuN.jsonl, logs to logs/stalls-cpuN.log. Stop them with `stop`."""
    directory.mkdir(parents=True, exist_ok=True)
    logs.mkdir(parents=True, exist_ok=True)
    procs = []
    try:
        for cpu in sorted(os.sched_getaffinity(0)):
            name = f"stalls-cpu{cpu}"
            (directory / f"{name}.jsonl").unlink(missing_ok=True)  # not an older run's
            args = ["stalls", "--cpu", str(cpu), "--priority", str(priority),
                    "--period-ms", repr(period_ms),
                    "--threshold-ms", repr(threshold_ms), "--out", str(directory)]
            if duration_s is not None:
                args += ["--duration", repr(duration_s)]
            procs.append(Process(args, logs / f"{name}.log", name=name))
    except BaseException:
        stop(procs)
        raise
    return procs


def stop(procs: Iterable[Process]) -> list[str]:
    """SIGTERM every probe, reap it; the problems (a probe that exited non-zero)."""
    procs = list(procs)
    for p in procs:
        p.signal(signal.SIGTERM)
    return [f"{p.name} exited {code}:\n{p.log_tail(10)}" for p in procs
            if (code := p.stop()) != 0]


# ---------------------------------------------------------------------------------- the command


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("stalls", help="how long each CPU goes without running (a probe per "
                       "CPU: host vs guest stalls)", description=__doc__.split("\n\n")[0])
    p.add_argument("--duration", type=float, metavar="S",
                   help=f"how long (default: {DURATION_S:g} s; with --cpu: until SIGTERM)")
    p.add_argument("--period-ms", type=float, default=PERIOD_MS, metavar="MS",
                   help="the probes' wake period (default: %(default)g)")
    p.add_argument("--threshold-ms", type=float, default=THRESHOLD_MS, metavar="MS",
                   help="a wake later than this is a stall (default: %(default)g)")
    p.add_argument("--priority", type=int, default=realtime.PRIORITY_MAX, metavar="P",
                   help="the probes' SCHED_FIFO priority (0: normal scheduling; default: "
                   "%(default)d)")
    p.add_argument("--out", type=Path, metavar="DIR",
                   help="output directory (default: runs/stalls-TIME)")
    p.add_argument("--json", action="store_true", help="print the result as one JSON object")
    p.add_argument("--cpu", type=int, metavar="N", help="run one CPU's probe in this process "
                   "(what the command starts, one per CPU)")
    p.add_argument("--log-level", default="INFO", choices=("DEBUG", "INFO", "WARNING"),
                   help="the least severe log record written")
    p.set_defaults(func=cmd_stalls)


def cmd_stalls(args: argparse.Namespace) -> int:
    if args.cpu is None and args.duration is None:
        args.duration = DURATION_S
    if args.duration is not None and not args.duration > 0:
        raise ValueError(f"--duration must be > 0, got {args.duration}")
    if not 0 < args.period_ms < args.threshold_ms:
        raise ValueError(f"--period-ms {args.period_ms:g} and --threshold-ms "
                         f"{args.threshold_ms:g}: need 0 < period < threshold")
    if args.cpu is not None:
        return _one_probe(args)
    out = args.out or Path("runs") / f"stalls-{time.strftime('%Y%m%d-%H%M%S')}"
    realtime.check_priority(args.priority)
    procs = start(out, out / "logs", args.priority, args.period_ms, args.threshold_ms,
                  args.duration)
    stop_flag = StopFlag().install()
    line = None if args.json else ProgressLine()
    t0 = time.monotonic()
    try:
        while any(p.alive() for p in procs) and not stop_flag.is_set():
            if line:
                line.update("stalls", min((time.monotonic() - t0) / args.duration, 1.0))
            time.sleep(0.2)
    finally:
        problems = stop(procs)
    if problems:
        raise RuntimeError("\n".join(problems))
    summaries = read_all(out)
    if line:
        line.update("stalls", 1.0)
    print(json.dumps(to_json(summaries), indent=2) if args.json else text(summaries))
    return 130 if stop_flag.is_set() else 0


def _one_probe(args: argparse.Namespace) -> int:
    if args.cpu not in os.sched_getaffinity(0):
        raise ValueError(f"--cpu {args.cpu}: not one this process may run on "
                         f"({sorted(os.sched_getaffinity(0))})")
    if not args.out or not args.out.is_dir():
        raise FileNotFoundError(f"--out {args.out}: not a directory")
    logger = log.setup(f"stalls.cpu{args.cpu}", args.log_level)
    stop_flag = StopFlag().install()
    priority = args.priority if realtime.promote(args.priority, logger) else 0
    until = None if args.duration is None else time.monotonic_ns() + round(args.duration * 1e9)
    s = probe(args.cpu, round(args.period_ms * 1e6), round(args.threshold_ms * 1e6),
              priority, args.out / f"stalls-cpu{args.cpu}.jsonl", stop_flag, until)
    logger.info("%d wakes, late p50 %.0f, p99.9 %.0f, max %.0f us; %d host and %d guest "
                "stalls over %g ms", s.wakes, s.late_us["p50"], s.late_us["p99.9"],
                s.late_us["max"], len(s.of_kind("host")), len(s.of_kind("guest")),
                s.threshold_ns / 1e6)
    return 0


def to_json(summaries: Sequence[Summary]) -> dict[str, Any]:
    return {"cpus": [{**{k: v for k, v in asdict(s).items() if k != "stalls"},
                      **{kind: {"count": len(s.of_kind(kind)),
                                "longest_ms": longest_ms(s.of_kind(kind))}
                         for kind in ("host", "guest")}} for s in summaries]}


def steal_percent(s: Summary) -> float:
    """The host's share of the CPU over the probe's run, in %."""
    return 100.0 * s.steal_ms / max((s.t1_ns - s.t0_ns) / 1e6, 1e-9)


def longest_ms(stalls: Sequence[Stall]) -> float:
    return max((s.late_ns for s in stalls), default=0) / 1e6


def text(summaries: Sequence[Summary]) -> str:
    if not summaries:
        return "no probe ran"
    rows = [[f"cpu{s.cpu}", f"{(s.t1_ns - s.t0_ns) / 1e9:.0f}",
             f"{steal_percent(s):.2f}",
             s.wakes, f"{s.late_us['p50']:.0f}", f"{s.late_us['p99']:.0f}",
             f"{s.late_us['p99.9']:.0f}", f"{s.late_us['max']:.0f}",
             len(s.of_kind("host")), f"{longest_ms(s.of_kind('host')):.1f}",
             len(s.of_kind("guest")), f"{longest_ms(s.of_kind('guest')):.1f}",
             f"FIFO {s.priority}" if s.priority else "normal"] for s in summaries]
    threshold = summaries[0].threshold_ns / 1e6
    return table(["cpu", "s", "steal %", "wakes", "late p50 us", "p99", "p99.9", "max",
                  "host stalls", "longest ms", "guest stalls", "longest ms", "probe"], rows) + \
        f"\nstalls: wakes over {threshold:g} ms late; host: the vCPU did not run; guest: " \
        "something in the guest held the CPU; steal: the kernel's count of the time the host " \
        "ran something else on the vCPU"
