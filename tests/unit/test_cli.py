"""The `handarm` command as a user runs it: real processes, exit codes, one-line errors."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from handarm.cli import BENCHES, COMMANDS, parser

SHORT = ["--set", "scenarios.planar_line.duration_s=0.4", "--set",
         "scenarios.planar_line.hold_s=0.1"]


def handarm(*args: str, cwd: Path) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "handarm.cli", *args], capture_output=True,
                          text=True, cwd=cwd, timeout=300)


def test_sim_json_prints_the_metrics_and_writes_the_run(tmp_path: Path) -> None:
    out = tmp_path / "run"
    proc = handarm("sim", "planar-line", "--json", "--out", str(out), *SHORT, cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    metrics = json.loads(proc.stdout)
    assert metrics["scenario"] == "planar-line"
    assert set(metrics["runs"]) == {"basic", "modified"}
    assert metrics["runs"]["basic"]["steps"] == 500
    assert (out / "metrics.json").exists() and (out / "basic.csv").exists()
    assert "100%" in proc.stderr  # progress is shown


def test_unknown_scenario_is_a_one_line_error(tmp_path: Path) -> None:
    proc = handarm("sim", "planar-circle", cwd=tmp_path)
    assert proc.returncode == 2
    assert "invalid choice" in proc.stderr and "planar-line" in proc.stderr


def test_bad_parameters_name_the_key(tmp_path: Path) -> None:
    for override, words in (("solver.emax=1", "unknown key"), ("solver.e_max=big", "number"),
                            ("solver.behaviour=dance", "unknown behaviour"),
                            ("world.plane.stiffness=-5", "stiffness")):
        proc = handarm("sim", "planar-line", "--set", override, cwd=tmp_path)
        assert proc.returncode == 2, override
        lines = proc.stderr.strip().splitlines()
        assert len(lines) == 1 and lines[0].startswith("handarm: error:"), proc.stderr
        assert words in lines[0], lines[0]
    assert not (tmp_path / "runs").exists()  # nothing written on a bad input


def test_config_file_errors(tmp_path: Path) -> None:
    bad = tmp_path / "bad.toml"
    bad.write_text("[solver\nlam = 1\n")
    proc = handarm("sim", "planar-line", "--config", str(bad), cwd=tmp_path)
    assert proc.returncode == 2 and "bad.toml" in proc.stderr
    proc = handarm("sim", "planar-line", "--config", str(tmp_path / "missing.toml"),
                   cwd=tmp_path)
    assert proc.returncode == 2 and "not found" in proc.stderr
    good = tmp_path / "good.toml"
    good.write_text("[scenarios.planar_line]\nduration_s = 0.3\nhold_s = 0.1\n")
    proc = handarm("sim", "planar-line", "--config", str(good), "--json", "--out",
                   str(tmp_path / "o"), cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    assert json.loads(proc.stdout)["runs"]["modified"]["steps"] == 400


def test_a_setpoint_period_longer_than_the_kinematics_period_is_refused(tmp_path: Path) -> None:
    """The controllers' states pace the kinematics board: a 28 ms set-point period at the
    250 Hz kinematics rate is an error before anything starts; 4 ms is what the launch sets."""
    for command in (["launch"], ["faults", "--soak", "1"]):
        proc = handarm(*command, "--set", "emulator.setpoint_period_s=0.028", "--set",
                       "emulator.watchdog_s=0.2",
                       "--out", str(tmp_path / "run"), cwd=tmp_path)
        assert proc.returncode == 2, proc.stderr
        lines = proc.stderr.strip().splitlines()
        assert len(lines) == 1 and "longer than the kinematics period 0.004 s" in lines[0]
        assert not (tmp_path / "run").exists()


@pytest.mark.parametrize("argv", [[name] for name in COMMANDS] + [["bench", name]
                                                                  for name in BENCHES])
def test_every_command_of_the_table_is_registered_by_its_module(argv: list[str]) -> None:
    with pytest.raises(SystemExit) as info:
        parser(argv).parse_args([*argv, "--help"])
    assert info.value.code == 0
