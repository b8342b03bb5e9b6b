"""The fault suite's judge: each scenario's time window of the recording, judged with numbers.

`handarm faults` (suite.py) runs the scenarios and writes marks.json (`Mark`: each
scenario's window and what to judge it by); once the system has stopped, the recording is
read once (`read_windows`) and each window judged (`judge`): whether a fault was detected and
how fast, in ms from the injection and in servo ticks from the scenario's reference event;
the largest joint-limit excess of the true joint positions; commands wrongly applied
(applied while holding, out of order, twice, or older than the controllers' max age: must be
0); the braking and drift of a safe hold; messages the recorder lost. Where no fault may be
detected, the CPU probes' stalls (stalls.py) say whether the host left a vCPU unrun just
before a false fault. `judge_run` judges a finished run again (`handarm faults --judge DIR`).
"""

from __future__ import annotations

import bisect
import fnmatch
import itertools
import json
from collections import defaultdict
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from handarm import config
from handarm.console import table
from handarm.deploy.record import reader
from handarm.kinematics import models
from handarm.protocol import messages as msg
from handarm.servo_emulator.hardware import controller_config

from . import stalls

Event = dict[str, Any]  # a recorded message (its tick and t_ns)
STALLS = "stalls"  # the run's directory of the CPU probes' files (stalls.py)
DETAIL_CHARS = 600  # a result's detail is cut there (a soak's false faults can be many)


@dataclass
class Mark:
    """One scenario as it ran: its time window and what to judge it by."""

    name: str
    injected: str
    t0_ns: int  # the window: from here ...
    inject_ns: int  # the fault's start
    t1_ns: int = 0  # ... to here
    expect: str | None = None  # None: no fault may be detected; else words of the fault
    reference: str = ""  # the event detection ticks count from: see `judge`
    max_ticks: int | None = None  # detection within this many ticks of the reference
    max_ms: float | None = None  # detection within this many ms of the injection
    counters: dict[str, int] = field(default_factory=dict)  # counter: least delta expected
    notes: list[str] = field(default_factory=list)  # what the live run saw
    live_ok: bool = True  # the live checks (e.g. a restarted process awaits its reset)
    faulted: str = ""  # the stream a message fault thins (its gaps are not the recorder's)


@dataclass
class Result:
    name: str
    injected: str
    detected: bool
    detection_ms: float | None
    max_limit_excess_rad: float
    commands_wrongly_applied: int
    messages_lost: int
    passed: bool
    detail: str = ""


@dataclass
class Window:
    """What the recording holds of one scenario's window."""

    states: dict[str, list[dict[str, Any]]] = field(default_factory=lambda: defaultdict(list))
    statuses: dict[str, list[dict[str, Any]]] = field(default_factory=lambda: defaultdict(list))
    system: list[dict[str, Any]] = field(default_factory=list)
    reports: list[dict[str, Any]] = field(default_factory=list)
    truth: list[dict[str, Any]] = field(default_factory=list)  # per tick: epoch, tick, q
    sensors: list[dict[str, Any]] = field(default_factory=list)
    seqs: dict[tuple[str, str, int], list[int]] = field(default_factory=lambda: defaultdict(list))


def read_windows(path: Path, marks: list[Mark]) -> list[Window]:
    """One pass over the recording: each message into the window of its send time."""
    marks = sorted(marks, key=lambda m: m.t0_ns)
    starts = [m.t0_ns for m in marks]
    windows = [Window() for _ in marks]
    for topic, _, m in reader.messages(path):
        if not reader.has_header(m):
            continue  # a liveliness token's put or delete, a corrupted message
        i = bisect.bisect_right(starts, m["t_ns"]) - 1
        if i < 0 or m["t_ns"] > marks[i].t1_ns:
            continue
        w = windows[i]
        kind = topic.split("/", 2)[2]
        w.seqs[(topic, m["sender"], m["epoch"])].append(m["seq"])
        if kind.startswith("ctrl/"):
            c = kind.split("/")[1]
            if kind.endswith("/state"):
                w.states[c].append(m)
            elif kind.endswith("/status"):
                w.statuses[c].append(m)
        elif kind == "sys/status":
            w.system.append(m)
        elif kind.startswith("sys/fault/"):
            w.reports.append(m)
        elif kind == "truth":  # a block of ticks: a row each
            w.truth.extend({"epoch": m["epoch"], "tick": r["tick"], "q": r["q"]}
                           for r in msg.truth_rows(m))
        elif kind == "sensors/raw":  # a block of samples: a row each, at the block's time
            w.sensors.extend({"t_ns": m["t_ns"], **r} for r in msg.sensor_rows(m))
    return windows


def _lost(w: Window, faulted: str) -> int:
    """Sequence gaps of what the recorder received (but on the stream a fault thinned)."""
    lost = 0
    pattern = faulted.replace("{controller}", "*")
    for (topic, _, _), seqs in w.seqs.items():
        if faulted and fnmatch.fnmatch(topic.split("/", 2)[2], pattern):
            continue
        s = np.unique(np.asarray(seqs))
        lost += int(s[-1] - s[0] + 1 - len(s)) if len(s) else 0
    return lost


def _wrongly_applied(w: Window, max_age_ns: int) -> tuple[int, list[str]]:
    """Set-points the states show applied while holding, out of order, twice or too old;
    and any non-finite position command (NaN must never reach the PD law)."""
    wrong, why = 0, []
    for c, states in w.states.items():
        states = sorted(states, key=lambda m: m["t_ns"])
        prev: dict[str, Any] | None = None
        held = False
        for m in states:
            if not np.all(np.isfinite(m["q_cmd"])):
                wrong += 1
                why.append(f"{c} tick {m['tick']}: non-finite q_cmd")
            if prev is not None and m["epoch"] == prev["epoch"] and (
                    m["setpoint_seq"], m["setpoint_origin_ns"]) != (
                    prev["setpoint_seq"], prev["setpoint_origin_ns"]) and m["setpoint_seq"]:
                problem = ""
                if held and m["mode"] != "RUNNING":
                    problem = "applied in safe hold"
                elif m["setpoint_origin_ns"] <= prev["setpoint_origin_ns"] and \
                        prev["setpoint_seq"]:
                    problem = "out of order or twice"
                elif max_age_ns and m["setpoint_rx_ns"] - m["setpoint_origin_ns"] > max_age_ns:
                    problem = f"{(m['setpoint_rx_ns'] - m['setpoint_origin_ns']) / 1e6:.1f} " \
                              "ms old"
                if problem:
                    wrong += 1
                    why.append(f"{c} tick {m['tick']}: {problem}")
            held = m["mode"] == "SAFE_HOLD" or (held and m["mode"] != "READY")
            prev = m
    return wrong, why[:3]


def _limit_excess(w: Window) -> float:
    if not w.truth:
        return 0.0
    model = models.get("hand-arm")
    q = np.array([m["q"] for m in w.truth])
    return float(max(0.0, np.max(q - model.qlim[1]), np.max(model.qlim[0] - q)))


def _counter_deltas(w: Window) -> dict[str, int]:
    out: dict[str, int] = defaultdict(int)
    for statuses in w.statuses.values():
        first, last = statuses[0], statuses[-1]
        if first["epoch"] != last["epoch"]:
            continue  # the emulator restarted: its counters did too
        for k, v in last.items():
            if k.startswith(("rejected", "received", "applied", "overruns")):
                out[k] += int(v) - int(first[k])
    return dict(out)


def _first_hold(w: Window, after_ns: int) -> tuple[int | None, str, dict[str, Any] | None]:
    """(time, fault, the first controller state in SAFE_HOLD) after `after_ns`."""
    t_sys, fault = None, ""
    for m in w.system:  # the first hold's time, its fault as last named (servo_comm refines)
        if m["t_ns"] >= after_ns and m["mode"] == "SAFE_HOLD":
            t_sys = t_sys or m["t_ns"]
            fault = m["fault"]
        elif t_sys is not None:
            break
    state = min((m for states in w.states.values() for m in states
                 if m["t_ns"] >= after_ns and m["mode"] == "SAFE_HOLD"),
                key=lambda m: m["t_ns"], default=None)
    times = [t for t in (t_sys, None if state is None else state["t_ns"]) if t is not None]
    return (min(times) if times else None), fault, state


def _reference(mark: Mark, w: Window, hold: Event,
               cfg: config.Config) -> tuple[Event | None, Event | None]:
    """(the reference event, the detection event) of the mark (see Mark.reference): the
    last applied set-point -> the first state in safe hold; the spiked sample -> the first
    state in safe hold; the first faulted / the last delivered sample -> the fault report."""
    if mark.reference == "fault_tick":  # the controller's own count: no state may have got out
        # ... of the hardware that ran before the fault (not of one restarted since)
        status = next((m for statuses in w.statuses.values() for m in statuses
                       if m["t_ns"] >= mark.inject_ns and m["fault_tick"] > 0 and
                       m["epoch"] == statuses[0]["epoch"]), None)
        if status is None:
            return None, None
        return ({"tick": status["setpoint_tick"], "t_ns": None},
                {"tick": status["fault_tick"], "t_ns": None})
    if mark.reference == "last_applied":
        c = hold["controller"]
        states = [m for m in sorted(w.states[c], key=lambda m: m["t_ns"])
                  if m["t_ns"] <= hold["t_ns"]]
        last = next((b for a, b in zip(states[-2::-1], states[::-1], strict=False)
                     if b["setpoint_seq"] != a["setpoint_seq"]), None)
        # the states come once per set-point period: the tick counts are the controller's own
        # (its status at the trip: the tick it applied the last set-point at, the trip's)
        trip = next((m for m in w.statuses[c] if m["t_ns"] >= hold["t_ns"] and
                     m["fault_tick"] > 0), None)
        if last is None or trip is None:
            return last, hold
        return ({**last, "tick": trip["setpoint_tick"]}, {**hold, "tick": trip["fault_tick"]})
    after = [m for m in w.sensors if m["t_ns"] >= mark.inject_ns]
    if mark.reference == "spike":
        reflex = cfg.supervisor.force_acq.reflex_N
        return next((m for m in after if np.max(np.abs(m["tips"])) > reflex), None), hold
    report = next((m for m in w.reports if m["t_ns"] >= mark.inject_ns), None)
    if report is None:
        return None, None
    if mark.reference == "first_sample":
        return (after[0] if after else None), report
    before = [m for m in w.sensors if m["t_ns"] <= report["t_ns"]]
    return (max(before, key=lambda m: m["tick"]) if before else None), report


def _hold_checks(w: Window, hold: dict[str, Any], cfg: config.Config) -> list[str]:
    """Braking within the decel limits until the command stops (or reaches a joint limit);
    drift < 1 mrad in hold."""
    problems = []
    p, tick_s = cfg.emulator, cfg.emulator.tick_s
    for c, states in w.states.items():
        limit = p.arm_decel_rad_s2 if c == "puma" else p.hand_decel_rad_s2
        # until its standstill: then the command snaps to the measured position, on purpose;
        # by tick, not by time: a late tick sends its state well before its status
        still_c = next((m["tick"] for m in w.statuses[c] if m["t_ns"] >= hold["t_ns"] and
                        m["standstill"]), None)
        braking = [m for m in sorted(states, key=lambda m: m["tick"])
                   if m["mode"] == "SAFE_HOLD" and m["t_ns"] >= hold["t_ns"] and
                   (still_c is None or m["tick"] < still_c)]  # its tick's state too
        qc = np.array([m["q_cmd"] for m in braking])
        ticks = np.array([m["tick"] for m in braking])
        if len(qc) < 3:
            continue
        # the states come once per set-point period (and at a mode change): the mean
        # velocities of two equal intervals of k ticks differ by at most limit * k ticks
        span = np.diff(ticks)[:, None] * tick_s
        v = np.diff(qc, axis=0) / span
        stopped = np.flatnonzero(np.all(np.abs(v) < 1e-9, axis=1))
        end = int(stopped[0]) if stopped.size else len(v)
        if end < 2:
            continue  # it was not moving
        same = span[1:end, 0] == span[:end - 1, 0]
        dv = np.abs(v[1:end]) - np.abs(v[:end - 1])
        # a command that reaches its joint limit stops there: the limit comes first (a long
        # watchdog's extrapolation can leave too little room to brake within the limit)
        qlim = controller_config(p, c).qlim
        at_limit = (qc[2:end + 1] <= qlim[0]) | (qc[2:end + 1] >= qlim[1])
        decel = (-np.where(at_limit, 0.0, dv) / span[1:end])[same]
        if decel.size and np.max(decel) > limit * 1.01 + 1e-9 / tick_s:
            problems.append(f"{c} braked at {np.max(decel):.2f} rad/s^2 (limit {limit:g})")
    stills = [next((m for m in statuses if m["t_ns"] >= hold["t_ns"] and m["standstill"]),
                   None) for statuses in w.statuses.values()]
    if not stills or None in stills:
        problems.append("no standstill reported by every controller")
        return problems
    still = max((m for m in stills if m is not None), key=lambda m: m["t_ns"])
    q = np.array([r["q"] for r in w.truth
                  if r["epoch"] == still["epoch"] and r["tick"] >= still["tick"]])
    if len(q) > 1:
        drift = float(np.max(np.abs(q - q[0])))
        if drift >= 1e-3:
            problems.append(f"drift in hold {drift * 1e3:.2f} mrad")
    return problems


def _longest_gap(w: Window, cfg: config.Config) -> str:
    """How long a running controller went without a newly applied set-point (the longest,
    and the 99.9th percentile, within stretches of RUNNING); how old the applied set-points
    were when their controller received them (from the state sampled to the reception: the
    margin to `setpoint_max_age_s`, the tail a false trip comes from); the safe holds."""
    gaps: list[int] = []
    ages: list[int] = []  # ns, one per set-point a state shows newly applied
    for states in w.states.values():
        last = None
        for a, b in itertools.pairwise(sorted(states, key=lambda m: m["t_ns"])):
            if b["mode"] != "RUNNING" or a["mode"] != "RUNNING":
                last = None
            elif b["setpoint_seq"] != a["setpoint_seq"]:
                if b["setpoint_origin_ns"]:
                    ages.append(b["setpoint_rx_ns"] - b["setpoint_origin_ns"])
                if last is not None:
                    gaps.append(b["tick"] - last)
                last = b["tick"]
    ms = cfg.emulator.tick_s * 1e3
    longest = max(gaps, default=0)
    p999 = float(np.percentile(gaps, 99.9)) if gaps else 0.0
    holds = len(_holds(w))
    age = ""
    if ages:
        p = np.percentile(ages, [50, 99, 99.9]) / 1e6
        age = f"; set-point age at the controller p50 {p[0]:.1f}, p99 {p[1]:.1f}, p99.9 " \
              f"{p[2]:.1f}, max {max(ages) / 1e6:.1f} ms (stale above " \
              f"{cfg.emulator.setpoint_max_age_s * 1e3:g})"
    return f"longest command gap {longest * ms:.0f} ms (p99.9 {p999 * ms:.0f} ms, " \
           f"{len(gaps)} set-points){age}; {holds} safe holds"


def _holds(w: Window) -> list[int]:
    """When the system went into safe hold (each time), by sys/status."""
    return [b["t_ns"] for a, b in itertools.pairwise([{"mode": ""}, *w.system])
            if b["mode"] == "SAFE_HOLD" and a["mode"] != "SAFE_HOLD"]


def _stalls_seen(mark: Mark, w: Window, probes: list[stalls.Summary],
                 cfg: config.Config) -> list[str]:
    """What the CPU probes saw in a window where no fault may be detected: the stalls, and
    for each false fault the host stalls of the two watchdog periods before it."""
    inside = [s for p in probes for s in p.stalls if mark.t0_ns <= s.t_ns <= mark.t1_ns]
    out = []
    for kind in ("host", "guest"):
        these = [s for s in inside if s.kind == kind]
        longest = max(these, key=lambda s: s.late_ns, default=None)
        out.append(f"{kind} stalls {len(these)}" + ("" if longest is None else
                   f" (longest {longest.late_ns / 1e6:.1f} ms, cpu{longest.cpu})"))
    window = round(2 * cfg.emulator.watchdog_s * 1e9)
    for t in _holds(w):
        before = stalls.before(probes, t, window)
        out.append(f"false fault at +{(t - mark.t0_ns) / 1e9:.1f} s: " + (", ".join(
            f"after the host stalled cpu{s.cpu} {s.late_ns / 1e6:.1f} ms "
            f"({(t - s.end_ns) / 1e6:.1f} ms before)" for s in before) or
            "no host stall before it"))
    out.append("steal over the probes' run " + ", ".join(
        f"cpu{p.cpu} {stalls.steal_percent(p):.2f} %" for p in probes))
    if any(p.t0_ns > mark.t0_ns or p.t1_ns < mark.t1_ns for p in probes):
        out.append("the probes did not watch the whole window")
    threshold = probes[0].threshold_ns / 1e6
    return [f"CPU probes (wakes over {threshold:g} ms late): " + "; ".join(out)]


def judge(mark: Mark, w: Window, cfg: config.Config,
          probes: list[stalls.Summary] | None = None) -> Result:
    """`probes`: the CPU stall probes' summaries of the run (stalls.py), if it had them."""
    t_hold, fault, hold = _first_hold(w, mark.inject_ns)
    detected = t_hold is not None
    detection_ms = None if t_hold is None else (t_hold - mark.inject_ns) / 1e6
    max_age_ns = round(cfg.emulator.setpoint_max_age_s * 1e9)
    wrong, why = _wrongly_applied(w, max_age_ns)
    problems: list[str] = list(why)
    if not mark.live_ok:
        problems.append("live check failed")
    if mark.expect is None:
        if detected:
            problems.append(f"false fault: {fault or 'a controller held'}")
    elif not detected:
        problems.append("not detected")
    elif mark.expect and mark.expect not in fault and fault:
        problems.append(f"detected as {fault!r}, not {mark.expect}")
    details = list(mark.notes)
    if detected and mark.reference and hold is not None:
        ref, at = _reference(mark, w, hold, cfg)
        if ref is None or at is None:
            problems.append(f"reference event {mark.reference} not in the recording")
        else:
            ticks = at["tick"] - ref["tick"]
            if ref["t_ns"] is not None:
                detection_ms = (at["t_ns"] - ref["t_ns"]) / 1e6  # from the fault's onset
            details.append(f"{ticks} ticks after {mark.reference.replace('_', ' ')}")
            if mark.max_ticks is not None and ticks > mark.max_ticks:
                problems.append(f"{ticks} ticks > {mark.max_ticks}")
    if detected and mark.max_ms is not None and detection_ms is not None and \
            detection_ms > mark.max_ms:
        problems.append(f"detected after {detection_ms:.0f} ms > {mark.max_ms:.0f} ms")
    deltas = _counter_deltas(w)
    for name, least in mark.counters.items():
        details.append(f"{name} +{deltas.get(name, 0)}")
        if deltas.get(name, 0) < least:
            problems.append(f"{name} not counted")
    if mark.name == "command stall" and hold is not None:
        problems += _hold_checks(w, hold, cfg)
    if mark.name == "no fault":
        details.append(_longest_gap(w, cfg))
    if mark.expect is None and probes:
        details += _stalls_seen(mark, w, probes, cfg)
    excess = _limit_excess(w)
    if excess > 0:
        problems.append(f"joint limit exceeded by {excess:.4f} rad")
    if fault:
        details.append(fault)
    return Result(mark.name, mark.injected, detected, detection_ms, excess, wrong,
                  _lost(w, mark.faulted),
                  not problems and wrong == 0, "; ".join(problems + details)[:DETAIL_CHARS])


def judge_run(out: Path) -> list[Result]:
    """Judge a finished run from its recording and its marks.json (`--judge DIR`)."""
    try:
        saved = json.loads((out / "marks.json").read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise FileNotFoundError(f"{out / 'marks.json'}: not a `handarm faults` run") from None
    cfg = config.load(None if saved["config"] is None else Path(saved["config"]),
                      saved["overrides"])
    marks = sorted((Mark(**m) for m in saved["marks"]), key=lambda m: m.t0_ns)
    windows = read_windows(out / "recording.mcap", marks)
    probes, unreadable = [], ""
    try:
        probes = stalls.read_all(out / STALLS)
    except ValueError as e:  # judged without them, and said so
        unreadable = f"CPU probes not read: {e}"
    results = [judge(m, w, cfg, probes) for m, w in zip(marks, windows, strict=True)]
    for m, r in zip(marks, results, strict=True):
        if unreadable and m.expect is None:
            r.detail = f"{unreadable}; {r.detail}"[:DETAIL_CHARS]
    # what the recorder still had queued at its stop and could not write in time: the newest
    # messages, so the last window's
    unwritten = reader.stats(out / "recording.mcap")["totals"].get("unwritten", 0)
    if unwritten and results:
        last = results[-1]
        last.messages_lost += unwritten
        last.detail = (f"the recorder's last {unwritten} messages not written (its backlog "
                       f"at the stop); {last.detail}")[:DETAIL_CHARS]
    unexpected = saved.get("unexpected", [])
    results.append(Result("between scenarios", "nothing (setting up each scenario)",
                          bool(unexpected), None, 0.0, 0, 0, not unexpected,
                          "; ".join(f"false fault: {f}" for f in unexpected)[:DETAIL_CHARS]))
    return results


def text(results: list[Result]) -> str:
    rows = [[r.name, r.injected[:48], "yes" if r.detected else "no",
             "-" if r.detection_ms is None else f"{r.detection_ms:.1f}",
             f"{r.max_limit_excess_rad:.4f}", r.commands_wrongly_applied, r.messages_lost,
             "PASS" if r.passed else "FAIL"] for r in results]
    details = [f"  {r.name}: {r.detail}" for r in results if r.detail]
    return table(["scenario", "injected", "detected", "ms", "limit excess rad",
                  "wrongly applied", "lost", "result"], rows) + "\n" + "\n".join(details)
