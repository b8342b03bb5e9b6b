"""Network partitions between hosts: the emulator in its own network namespace, joined to
the router by a veth pair; `ip link set ... down` is the partition (netem is not available
here). Needs root: skipped, with the reason, without it."""

from __future__ import annotations

import subprocess

import pytest
from test_faults import CI  # tests/fault is on the path

from handarm import config
from handarm.deploy.faults import suite
from handarm.deploy.system import netns
from handarm.deploy.system.launch import timing_overrides

WHY = netns.unavailable()
pytestmark = pytest.mark.skipif(WHY is not None, reason=f"network namespaces: {WHY}")

# a watchdog below the shortest cut (50 ms), so that each cut must trip it (with CI's 100 ms
# it may not: TCP resends what the cut link lost within ~200 ms, or the controllers are
# estopped first); 40 ms, not the benchmark's 20 ms, which a shared CI machine's scheduling
# trips on its own (`handarm faults --partition` runs at 20 ms); the rest as widened as the
# fault suite's
PARTITION = (*(o for o in CI if not o.startswith(("emulator.watchdog_s",
                                                  "emulator.setpoint_max_age_s"))),
             "emulator.watchdog_s=0.04", "emulator.setpoint_max_age_s=0.04")


def test_partitions_trip_the_watchdog_at_its_tick_and_nothing_stale_follows(
        tmp_path_factory: pytest.TempPathFactory) -> None:
    out = tmp_path_factory.mktemp("partition") / "run"
    results, error = suite.run_faults(list(suite.PARTITIONS), None, list(PARTITION), out,
                                       partition=True, progress=False)
    assert error is None, error
    cfg = config.load(None, [*timing_overrides(config.load(None, list(PARTITION))),
                             *PARTITION])
    w = round(cfg.emulator.watchdog_s / cfg.emulator.tick_s)
    by_name = {r.name: r for r in results}
    for name in ("partition 50 ms", "partition 500 ms", "partition 15 s"):
        r = by_name[name]
        assert r.passed and r.detected, (name, r.detail)
        assert f"{w} ticks after fault tick" in r.detail, r.detail  # the controllers' count
        assert r.commands_wrongly_applied == 0 and r.max_limit_excess_rad == 0.0
        assert "after the heal and a reset: READY" in r.detail
    listed = subprocess.run(["ip", "netns", "list"], capture_output=True, text=True).stdout
    assert netns.Host(1).name not in listed  # removed again
