"""`handarm ctl` and `handarm bench latency`: every bad argument is a one-line error (exit 2),
found before anything is sent or started."""

from __future__ import annotations

from pathlib import Path

import pytest

from handarm.cli import main
from handarm.deploy.ops import ctl
from handarm.runtime.net import free_port


def _error(capsys: pytest.CaptureFixture[str], argv: list[str]) -> str:
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert err.startswith("handarm: error: ") and err.count("\n") == 1, err
    return err


def test_ctl_checks_its_arguments_before_sending(tmp_path: Path,
                                                capsys: pytest.CaptureFixture[str]) -> None:
    where = ["ctl", "--connect", f"tcp/127.0.0.1:{free_port()}"]
    assert "unknown behaviour 'sideways'" in _error(capsys, [*where, "behaviour", "sideways"])
    assert "missing.toml" in _error(capsys, [*where, "task", str(tmp_path / "missing.toml")])
    bad = tmp_path / "bad.toml"
    bad.write_text('kind = "spiral"\n')
    assert "kind 'spiral'" in _error(capsys, [*where, "task", str(bad)])
    assert "--timeout" in _error(capsys, [*where, "--timeout", "0", "status"])
    # nothing listens there: the session cannot open
    assert "cannot open the zenoh session" in _error(capsys, [*where, "status"])
    assert "no launch there" in _error(capsys, ["ctl", "--run", str(tmp_path), "status"])


def test_ctl_finds_no_running_system(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    run = tmp_path / "runs" / "launch-hold-1"
    run.mkdir(parents=True)
    (run / "launch.json").write_text('{"endpoint": "tcp/127.0.0.1:1", "deployment": "d", '
                                     '"pid": 999999999}')  # a launch that has ended
    monkeypatch.chdir(tmp_path)
    with pytest.raises(FileNotFoundError, match="no running system"):
        ctl.find_system(None, None, None)
    assert ctl.find_system(run, None, None) == ctl.Target("tcp/127.0.0.1:1", "d")
    assert ctl.find_system(None, "tcp/127.0.0.1:2", None) == ctl.Target("tcp/127.0.0.1:2",
                                                                         "default")


def test_bench_latency_checks_its_arguments(capsys: pytest.CaptureFixture[str]) -> None:
    assert "must divide" in _error(capsys, ["bench", "latency", "--rate", "300"])
    assert "--duration" in _error(capsys, ["bench", "latency", "--duration", "0"])
    assert "--rate" in _error(capsys, ["bench", "latency", "--rate", "-5"])
