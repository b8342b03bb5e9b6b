"""The CPU stall probe's pure parts (deploy/faults/stalls.py): a stall's kind, the lateness
percentiles, the probe's file, which host stalls came before a time; and the judge naming
the host stall before a false fault."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from handarm import config
from handarm.deploy.faults import stalls
from handarm.deploy.faults.judge import Mark, Window, _stalls_seen
from handarm.deploy.faults.stalls import BIN_NS, BINS, Stall, Summary

MS = 1_000_000


@pytest.mark.parametrize(("late_ms", "run_delay_ms", "kind"), [
    (12.0, 0.01, "host"),  # ran as soon as woken: its timer could not fire
    (12.0, 5.9, "host"),
    (12.0, 6.0, "guest"),  # woken on time, then waited for the CPU
    (12.0, 11.9, "guest"),
])
def test_a_stall_is_the_hosts_when_the_probe_did_not_wait_for_the_cpu(
        late_ms: float, run_delay_ms: float, kind: str) -> None:
    assert Stall(0, 0, round(late_ms * MS), round(run_delay_ms * MS)).kind == kind


def test_percentiles_come_from_the_histogram_and_max_is_exact() -> None:
    hist = [0] * BINS
    hist[5] = 990  # 50-60 us
    hist[30] = 9  # 300-310 us
    hist[BINS - 1] = 1  # 100 ms or later
    p = stalls._percentiles_us(hist, 250 * MS)
    assert p == {"p50": 60.0, "p99": 60.0, "p99.9": 310.0, "max": 250_000.0}
    assert stalls._percentiles_us([0] * BINS, 0)["p50"] == 0.0
    assert BIN_NS * BINS == 100 * MS


def _summary(cpu: int, *found: Stall, t0_ns: int = 0, t1_ns: int = 10**12) -> Summary:
    steal_ms = 0.012 * (t1_ns - t0_ns) / MS  # 1.2 %
    return Summary(cpu, 2 * MS, 4 * MS, 98, t0_ns, t1_ns, steal_ms, 1000, {
        "p50": 60.0, "p99": 100.0, "p99.9": 200.0, "max": 1000.0}, list(found))


def test_a_probe_file_reads_back_and_a_broken_one_is_named(tmp_path: Path) -> None:
    s = Stall(1, 10 * MS, 12 * MS, 3000)
    summary = _summary(1, s)
    path = tmp_path / "stalls-cpu1.jsonl"
    head = {k: v for k, v in summary.__dict__.items() if k != "stalls"}
    path.write_text(json.dumps({"stall": s.__dict__}) + "\n" + json.dumps({"summary": head}) +
                    "\n", encoding="utf-8")
    assert stalls.read_all(tmp_path) == [summary]
    path.write_text(json.dumps({"stall": s.__dict__}) + "\n", encoding="utf-8")
    with pytest.raises(ValueError, match="no summary line: the probe did not finish"):
        stalls.read(path)
    path.write_text('{"stall": {"cpu": 1}}\n', encoding="utf-8")
    with pytest.raises(ValueError, match=r"stalls-cpu1.jsonl:1: not a probe's line"):
        stalls.read(path)
    path.write_text('{"summary": {"cpu": 1}}\n', encoding="utf-8")  # an older probe's
    with pytest.raises(ValueError, match="not a probe's summary"):
        stalls.read(path)
    path.write_text("[1, 2]\n", encoding="utf-8")
    with pytest.raises(ValueError, match="not a probe's line"):
        stalls.read(path)
    assert stalls.read_all(tmp_path / "none") == []


def test_before_takes_the_host_stalls_that_overlap_the_window() -> None:
    t = 1000 * MS
    host_in = Stall(0, t - 30 * MS, 12 * MS, 0)  # ends 18 ms before t
    host_out = Stall(0, t - 60 * MS, 12 * MS, 0)  # ends 48 ms before
    guest_in = Stall(1, t - 20 * MS, 12 * MS, 12 * MS)
    host_after = Stall(1, t + 1 * MS, 12 * MS, 0)
    found = stalls.before([_summary(0, host_in, host_out), _summary(1, guest_in, host_after)],
                          t, 40 * MS)
    assert found == [host_in]


def test_the_judge_names_the_host_stall_before_a_false_fault() -> None:
    cfg = config.load(None, ["emulator.watchdog_s=0.02"])
    t0 = 5_000 * MS
    hold = t0 + 2_500 * MS
    w = Window()
    w.system = [{"t_ns": t0 + MS, "mode": "RUNNING"}, {"t_ns": hold, "mode": "SAFE_HOLD"},
                {"t_ns": hold + 4 * MS, "mode": "SAFE_HOLD"}]
    mark = Mark("no fault", "nothing", t0, t0, t1_ns=t0 + 10_000 * MS)
    probes = [_summary(0, Stall(0, hold - 20 * MS, 11_200_000, 5000)),
              _summary(1, Stall(1, t0 + 100 * MS, 6 * MS, 6 * MS))]
    [line] = _stalls_seen(mark, w, probes, cfg)
    assert line == ("CPU probes (wakes over 4 ms late): host stalls 1 (longest 11.2 ms, cpu0); "
                    "guest stalls 1 (longest 6.0 ms, cpu1); false fault at +2.5 s: after the "
                    "host stalled cpu0 11.2 ms (8.8 ms before); steal over the probes' run cpu0 "
                    "1.20 %, cpu1 1.20 %")
    far = [_summary(0, Stall(0, hold - 200 * MS, 11 * MS, 0))]
    assert _stalls_seen(mark, w, far, cfg)[0].endswith(
        "false fault at +2.5 s: no host stall before it; steal over the probes' run cpu0 1.20 %")
    short = [_summary(0, t0_ns=t0, t1_ns=t0 + 5_000 * MS)]  # stopped before the window's end
    assert _stalls_seen(mark, w, short, cfg)[0].endswith(
        "no host stall before it; steal over the probes' run cpu0 1.20 %; the probes did not "
        "watch the whole window")
