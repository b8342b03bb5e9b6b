"""The command line's conventions: an option combination that cannot work is a one-line error
(`handarm: error: ...`, exit 2) naming the fix, found before anything starts."""

from __future__ import annotations

from pathlib import Path

import pytest

from handarm.cli import main


def _error(capsys: pytest.CaptureFixture[str], argv: list[str]) -> str:
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert err.startswith("handarm: error: ") and err.count("\n") == 1, err
    return err


def test_a_setpoint_period_longer_than_the_kinematics_period_is_refused(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """The controllers' states pace the kinematics board: a 28 ms set-point period at the
    250 Hz kinematics rate is an error before anything starts; 4 ms is what the launch sets."""
    for command in (["launch"], ["faults", "--soak", "1"]):
        err = _error(capsys, [*command, "--set", "emulator.setpoint_period_s=0.028", "--set",
                              "emulator.watchdog_s=0.2", "--out", str(tmp_path / "run")])
        assert "longer than the kinematics period 0.004 s" in err
        assert not (tmp_path / "run").exists()
