"""`handarm sim` end to end, as a user runs it: a real process that simulates, writes its run
and prints its metrics (seconds each, so here rather than in the unit tier; the unit tier's
test_cli.py checks the command's errors)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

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


def test_a_config_file_sets_the_run(tmp_path: Path) -> None:
    good = tmp_path / "good.toml"
    good.write_text("[scenarios.planar_line]\nduration_s = 0.3\nhold_s = 0.1\n")
    proc = handarm("sim", "planar-line", "--config", str(good), "--json", "--out",
                   str(tmp_path / "o"), cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    assert json.loads(proc.stdout)["runs"]["modified"]["steps"] == 400
