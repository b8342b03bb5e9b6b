"""The configuration schema: defaults, files, overrides, and errors that name the key."""

from __future__ import annotations

from pathlib import Path

import pytest

from handarm import config
from handarm.kinematics.solver_params import SolverParams


def test_defaults_are_the_dataclass_defaults() -> None:
    cfg = config.load()
    assert cfg.solver == SolverParams()
    assert cfg.world.plane.point == (1.05, 0.0, 0.0)
    assert cfg.scenarios.planar_line.length_m == 0.25


def test_file_then_overrides(tmp_path: Path) -> None:
    path = tmp_path / "c.toml"
    path.write_text('[solver]\ne_max = 0.004\nbehaviour = "arm-only"\n'
                    "[world.plane]\nstiffness = 20000\n")
    cfg = config.load(path, ["solver.e_max=0.005", "scenarios.puma_finger_line.direction=[1,0,0]"])
    assert cfg.solver.e_max == 0.005  # the override wins
    assert cfg.solver.behaviour == "arm-only"
    assert cfg.world.plane.stiffness == 20000.0 and isinstance(cfg.world.plane.stiffness, float)
    assert cfg.scenarios.puma_finger_line.direction == (1.0, 0.0, 0.0)
    assert cfg.solver.lam == SolverParams().lam  # untouched keys keep their defaults


@pytest.mark.parametrize(("override", "message"), [
    ("solver.nope=1", "solver.nope: unknown key"),
    ("nope.x=1", "nope: unknown key"),
    ("solver.velocity_limits=1", "expected bool"),
    ("solver.S=[1, 2]", None),  # a tuple of any length is accepted...
    ("solver.S=[1, 'a']", "solver.S"),
    ("solver.lambda_mode=newton", "lambda_mode must be one of"),
    ("solver.behaviour=finger-last", "unknown behaviour 'finger-last'"),
    ("solver.velocity_margin=0", "[solver] velocity_margin must be in .0, 1], got 0.0"),
    ("solver.velocity_margin=1.5", "velocity_margin must be in"),
    ("scenarios.planar_line.direction=[0, 0]", "non-zero"),
    ("world.plane.normal=[0, 0, 2]", "unit vector"),
    ("solver", "expected section.key=value"),
    ("solver.e_max.x=1", "solver.e_max: expected a number"),
])
def test_bad_values_are_errors_naming_the_key(override: str, message: str | None) -> None:
    if message is None:
        assert config.load(overrides=[override]).solver.S == (1.0, 2.0)
        return
    with pytest.raises(config.ConfigError, match=message.replace("[", r"\[")):
        config.load(overrides=[override])


def test_an_override_below_a_value_set_by_the_file_is_refused(tmp_path: Path) -> None:
    path = tmp_path / "c.toml"
    path.write_text("[solver]\ne_max = 0.004\n")
    with pytest.raises(config.ConfigError, match="e_max is not a table"):
        config.load(path, ["solver.e_max.x=1"])
