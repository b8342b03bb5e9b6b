"""`handarm replica`'s reading of the traffic: every concrete key to its row of the key table
and its publisher; a bad traffic file is a one-line error."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from handarm.cli import main
from handarm.deploy.bench.replica import load_traffic, publisher_of, stream_of
from handarm.protocol import keys


def test_every_concrete_key_maps_to_its_row_and_publisher() -> None:
    for s in keys.STREAMS:
        for role in s.roles if "{role}" in s.key else (None,):
            controllers = ("puma", "hand_b") if s.per_controller else (None,)
            for c in controllers:
                rel = keys.key("x", s, c, role).removeprefix("handarm/x/")
                assert stream_of(rel) == (s, c, role), rel
                if s.schema is not None:
                    expected = role if s.publisher == "*" or isinstance(s.publisher, tuple) \
                        else s.publisher
                    assert publisher_of(rel) == expected, rel
    with pytest.raises(ValueError, match="no key of the table"):
        stream_of("ctrl/puma/torque")


@pytest.mark.parametrize(("text", "error"), [
    ("not json", "not JSON"),
    ("[1, 2]", "a JSON object"),
    ('{"sys/nothing": {"msgs_per_s": 1, "bytes": 10}}', "no key of the table"),
    ('{"sys/state": {"msgs_per_s": -1, "bytes": 10}}', "msgs_per_s >= 0"),
    ('{"sys/state": {"msgs_per_s": 250}}', "bytes >= 1"),
])
def test_a_bad_traffic_file_names_what_is_wrong(tmp_path: Path, text: str, error: str) -> None:
    path = tmp_path / "traffic.json"
    path.write_text(text)
    with pytest.raises(ValueError, match=error):
        load_traffic(path)


def test_the_command_refuses_before_connecting(tmp_path: Path,
                                               capsys: pytest.CaptureFixture[str]) -> None:
    good = tmp_path / "traffic.json"
    good.write_text(json.dumps({"sys/state": {"msgs_per_s": 250, "bytes": 550}}))
    assert load_traffic(good) == {"sys/state": {"msgs_per_s": 250, "bytes": 550}}
    for argv, error in ((["--traffic", str(tmp_path / "none.json")], "no such file"),
                        (["--traffic", str(good), "--tick-s", "0"], "--tick-s"),
                        (["--traffic", str(good), "--deployment", "Bad Name"], "deployment"),
                        (["--traffic", str(good), "--realtime", "120"], "priority")):
        assert main(["replica", "kinematics", *argv]) == 2
        err = capsys.readouterr().err
        assert err.startswith("handarm: error: ") and error in err, err
