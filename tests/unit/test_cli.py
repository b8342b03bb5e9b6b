"""The `handarm` command as a user runs it: real processes, exit codes, one-line errors."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from handarm.cli import BENCHES, COMMANDS, parser


def handarm(*args: str, cwd: Path) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "handarm.cli", *args], capture_output=True,
                          text=True, cwd=cwd, timeout=300)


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


@pytest.mark.parametrize("argv", [[name] for name in COMMANDS] + [["bench", name]
                                                                  for name in BENCHES])
def test_every_command_of_the_table_is_registered_by_its_module(argv: list[str]) -> None:
    with pytest.raises(SystemExit) as info:
        parser(argv).parse_args([*argv, "--help"])
    assert info.value.code == 0
