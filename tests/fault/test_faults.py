"""The fault-injection suite: `handarm faults` on a real launched system, judged with numbers.

One system (router, recorder, emulator, three boards; a secured bus, fault injection on) runs
every scenario once (deploy/faults/suite.py); each test checks one scenario's numbers from the
recording. On CI's shared cores the thresholds are widened within what the anchors allow (a
100 ms watchdog, EtherCAT's default; a 5 Hz heartbeat, 700 ms timeout; stale forces after 25
cycles); the criteria follow the configuration, so they hold at the benchmark's 20 ms too
(`handarm faults`, the closing note's table).
"""

from __future__ import annotations

import json
import os
import re
from pathlib import Path

import pytest

from handarm import config
from handarm.cli import main
from handarm.deploy.faults import judge, suite
from handarm.deploy.record import reader
from handarm.deploy.system.launch import timing_overrides

CI = ("emulator.watchdog_s=0.1", "emulator.setpoint_max_age_s=0.05", "bus.heartbeat_hz=5.0",
      "supervisor.kinematics.forces_max_age=25")


@pytest.fixture(scope="module")
def out(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return tmp_path_factory.mktemp("faults") / "run"


@pytest.fixture(scope="module")
def run(out: Path) -> dict[str, judge.Result]:
    names = [n for n in suite.SCENARIOS if n not in suite.PARTITIONS]  # test_partition.py
    results, error = suite.run_faults(names, None, list(CI), out, progress=False)
    assert error is None, error
    by_name = {r.name: r for r in results}
    assert len(by_name) == len(results) == len(names) + 1  # + between scenarios
    return by_name


@pytest.fixture(scope="module")
def cfg() -> config.Config:
    base = config.load(None, list(CI))
    return config.load(None, [*suite.OVERRIDES, *timing_overrides(base), *CI])


def _ticks_after(r: judge.Result) -> int:
    """The detection in ticks, from the result's detail ('N ticks after ...')."""
    for part in r.detail.split("; "):
        if " ticks after " in part:
            return int(part.split()[0])
    raise AssertionError(f"{r.name}: no tick count in {r.detail!r}")


def _count(r: judge.Result, counter: str) -> int:
    for part in r.detail.split("; "):
        if part.startswith(counter + " +"):
            return int(part.split("+")[1])
    raise AssertionError(f"{r.name}: no {counter} in {r.detail!r}")


def test_every_scenario_passes_and_nothing_is_wrongly_applied(
        run: dict[str, judge.Result]) -> None:
    failed = {n: r.detail for n, r in run.items() if not r.passed}
    assert not failed, failed
    assert all(r.commands_wrongly_applied == 0 for r in run.values())
    assert all(r.max_limit_excess_rad == 0.0 for r in run.values())


def test_replayed_resets_are_refused_and_malformed_inputs_counted(
        run: dict[str, judge.Result]) -> None:
    replayed = run["replayed reset"]
    assert "2 of 2 refused, system SAFE_HOLD" in replayed.detail, replayed.detail
    assert "replayed or reordered" in replayed.detail and "nonce" in replayed.detail
    malformed = run["malformed inputs"]
    n = suite.MALFORMED_EACH
    counted = int(malformed.detail.split("servo_comm +")[1].split(",")[0])
    assert not malformed.detected and 1.9 * n <= counted <= 2 * n, malformed.detail


def test_no_fault_and_tolerated_faults_raise_no_fault(run: dict[str, judge.Result]) -> None:
    for name in ("no fault", "random loss 5 %", "burst below the threshold", "delay and jitter",
                 "reorder", "duplicate", "corrupt", "infeasible commands",
                 "hostile payloads", "rogue sessions", "foreign epoch", "malformed inputs",
                 "between scenarios"):
        assert not run[name].detected, (name, run[name].detail)


def test_a_command_stall_trips_the_watchdog_at_its_tick(run: dict[str, judge.Result],
                                                       cfg: config.Config) -> None:
    w = round(cfg.emulator.watchdog_s / cfg.emulator.tick_s)
    for name in ("command stall", "burst at the threshold", "flood of replays (10x)"):
        r = run[name]
        assert r.detected and "watchdog" in r.detail, (name, r.detail)
        assert w <= _ticks_after(r) <= w + 1, (name, r.detail)


def test_stale_reordered_duplicated_and_corrupted_commands_are_counted(
        run: dict[str, judge.Result]) -> None:
    for name in ("delay and jitter", "reorder", "duplicate"):
        assert _count(run[name], "rejected_stale") > 10, run[name].detail
    assert _count(run["delay beyond the max age"], "rejected_stale") >= 1
    assert _count(run["corrupt"], "rejected_invalid") > 10
    # a forged servo_comm's one set-point (a newer epoch): refused as foreign, never adopted
    assert _count(run["foreign epoch"], "rejected_foreign") == 1, run["foreign epoch"].detail
    # Every one of a fixed count was sent (at up to suite.ATTACK_HZ, slower on a loaded machine) and
    # the controllers counted at least 90 % of them refused (a DROP stream may lose a few).
    infeasible = run["infeasible commands"]
    each = suite.INFEASIBLE_EACH
    assert f"{5 * each} sent" in infeasible.detail, infeasible.detail
    assert _count(infeasible, "rejected_limits") >= int(0.9 * 3 * each)  # 3 kinds
    assert _count(infeasible, "rejected_invalid") >= int(0.9 * 2 * each)  # NaN, Inf
    # 3 controllers x HOSTILE_EACH rounds; 5 of the 6 payloads reach them (not the oversized)
    hostile = run["hostile payloads"]
    assert _count(hostile, "rejected_invalid") >= int(0.9 * 3 * suite.HOSTILE_EACH * 5 / 6)


def test_force_faults_hold_the_system_within_their_cycles(run: dict[str, judge.Result],
                                                          cfg: config.Config) -> None:
    every = round(1.0 / (cfg.supervisor.kinematics.rate_hz * cfg.emulator.tick_s))
    assert "force reflex" in run["force spike (reflex)"].detail
    assert _ticks_after(run["force spike (reflex)"]) <= 2 * every
    frozen = cfg.supervisor.force_acq.frozen_samples
    assert "frozen" in run["force sensor frozen"].detail
    assert _ticks_after(run["force sensor frozen"]) <= (frozen + 1) * every
    stale = cfg.supervisor.kinematics.forces_max_age
    assert "stale" in run["force sensors silent"].detail
    assert _ticks_after(run["force sensors silent"]) <= (stale + 1) * every


def test_a_killed_process_is_detected_and_comes_back_awaiting_reset(
        run: dict[str, judge.Result], cfg: config.Config) -> None:
    heartbeat_ms = 3.5 / cfg.bus.heartbeat_hz * 1e3
    for name in ("kinematics", "force_acq", "servo_comm", "emulator"):
        r = run[f"SIGKILL + restart {name}"]
        assert r.detected and r.detection_ms is not None, r.detail
        assert r.detection_ms <= heartbeat_ms, r.detail
        assert "after the restart: SAFE_HOLD" in r.detail and "reset: READY" in r.detail


def test_20_kill_restart_cycles_keep_memory_and_open_files(
        run: dict[str, judge.Result]) -> None:
    r = run["20 kill/restart cycles"]
    assert r.passed and "memory" in r.detail and "open files" in r.detail, r.detail


HOST_STALL_MS = 20.0  # a vCPU the host did not run for this long: the benchmark's watchdog


def _longest_host_stall_ms(r: judge.Result) -> float:
    """The longest host stall the CPU probes saw in the window (0: none, or no probes)."""
    m = re.search(r"host stalls \d+ \(longest ([0-9.]+) ms", r.detail)
    return float(m.group(1)) if m else 0.0


def test_the_recorder_lost_almost_nothing(run: dict[str, judge.Result], out: Path) -> None:
    """At most 1 in 1000 of what it wrote (50 at least). The recorder is an observer: the bus
    drops toward it rather than wait, so a recorder starved of CPU loses what its link cannot
    hold. Where the host stopped running a vCPU for HOST_STALL_MS or more (the probes' host
    stalls: one fresh-clone run had 93, up to 60 ms, in one window, and the recorder lost
    41,827 messages there, everything for 0.7-5.5 s at a time), its losses are the host's:
    reported by `handarm faults`, not bounded here. With its reception at SCHED_FIFO 1 a noisy
    host's run lost 139 of 646,953 in the other windows."""
    written = reader.stats(out / "recording.mcap")["totals"]["messages"]
    lost = {n: r.messages_lost for n, r in run.items()
            if r.messages_lost and _longest_host_stall_ms(r) < HOST_STALL_MS}
    assert sum(lost.values()) <= max(50, written // 1000), (written, lost)


def test_faults_json_judges_the_run_again_with_the_issues_fields(
        run: dict[str, judge.Result], out: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["faults", "--judge", str(out), "--json"]) == 0
    scenarios = json.loads(capsys.readouterr().out)["scenarios"]
    assert [s["name"] for s in scenarios] == list(run)
    for s in scenarios:
        assert set(s) >= {"name", "injected", "detected", "detection_ms",
                          "max_limit_excess_rad", "commands_wrongly_applied", "messages_lost",
                          "passed"}
        assert s["passed"] is run[s["name"]].passed
        assert s["detection_ms"] == run[s["name"]].detection_ms


def test_the_cpu_probes_ran_through_the_run(run: dict[str, judge.Result], out: Path) -> None:
    cpus = json.loads((out / "faults.json").read_text(encoding="utf-8"))["stalls"]["cpus"]
    assert [c["cpu"] for c in cpus] == sorted(os.sched_getaffinity(0))
    assert all(c["wakes"] > 10_000 for c in cpus), cpus  # minutes at 2 ms: far more
    assert "CPU probes (wakes over 4 ms late): host stalls " in run["no fault"].detail
