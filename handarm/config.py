"""The one configuration schema (TOML) shared by sim, emulator and launch.

The schema is a tree of frozen dataclasses; their defaults are the defaults. A file sets any
subset; `--set section.key=value` overrides (the value is read as a TOML value, so
`--set solver.e_max=0.003`, `--set scenarios.planar_line.direction=[1.0, 0.0]`; a bare word is
taken as a string: `--set solver.behaviour=arm-only`). Unknown keys, wrong types and values
that a section rejects are errors that name the key.
"""

from __future__ import annotations

import argparse
import dataclasses
import itertools
import tomllib
import types
import typing
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from handarm.kinematics.contact import Plane
from handarm.kinematics.solver_params import SolverParams
from handarm.protocol import keys
from handarm.runtime import realtime
from handarm.servo_emulator.emulator_params import EmulatorParams
from handarm.supervisor.board_params import SupervisorParams


class ConfigError(ValueError):
    """A configuration file, key or value is wrong; the message names it."""


def _require(condition: bool, message: str) -> None:
    if not condition:
        raise ValueError(message)


def _check_segment(length: float, duration: float, hold: float,
                   direction: tuple[float, ...]) -> None:
    _require(length > 0, f"length_m must be > 0, got {length}")
    _require(duration > 0, f"duration_s must be > 0, got {duration}")
    _require(hold >= 0, f"hold_s must be >= 0, got {hold}")
    _require(any(d != 0 for d in direction), "direction must be a non-zero vector")


@dataclass(frozen=True)
class World:
    plane: Plane = field(default_factory=Plane)


@dataclass(frozen=True)
class PlanarLine:
    """Figs. 6-8: a straight segment with a quintic time law, then a hold."""

    length_m: float = 0.25
    duration_s: float = 4.0
    hold_s: float = 1.0
    direction: tuple[float, float] = (0.0, 1.0)  # (x, y), normalised

    def __post_init__(self) -> None:
        _check_segment(self.length_m, self.duration_s, self.hold_s, self.direction)


@dataclass(frozen=True)
class PlanarForce:
    """Figs. 9-10: no motion specified, a force along -x against the surface."""

    force_N: float = 10.0
    duration_s: float = 8.0

    def __post_init__(self) -> None:
        _require(self.force_N > 0, f"force_N must be > 0, got {self.force_N}")
        _require(self.duration_s > 1.0, f"duration_s must be > 1 (the force error is averaged "
                 f"over the last second), got {self.duration_s}")


@dataclass(frozen=True)
class PumaFingerLine:
    """Figs. 11-13: Puma + one finger, a straight segment of the fingertip."""

    length_m: float = 0.15
    duration_s: float = 5.0
    hold_s: float = 1.0
    direction: tuple[float, float, float] = (0.0, 1.0, 0.0)

    def __post_init__(self) -> None:
        _check_segment(self.length_m, self.duration_s, self.hold_s, self.direction)


@dataclass(frozen=True)
class PumaFingerForce:
    """On the bus: the fingertip pushes on a surface placed `gap_m` in front of it (+x)."""

    force_N: float = 5.0
    gap_m: float = 0.003
    # long enough for the force loop to settle (~5 s from the start with servos that follow:
    # docs/measurements.md, "Servo response"), so that the last second's error is the settled one
    duration_s: float = 8.0

    def __post_init__(self) -> None:
        _require(self.force_N > 0, f"force_N must be > 0, got {self.force_N}")
        _require(self.gap_m >= 0, f"gap_m must be >= 0, got {self.gap_m}")
        _require(self.duration_s > 1.0, f"duration_s must be > 1 (the force error is averaged "
                 f"over the last second), got {self.duration_s}")


@dataclass(frozen=True)
class HandObject:
    """Sec. 4.6: the whole hand holding an object."""

    duration_s: float = 2.0
    hold_s: float = 1.0
    hand_displacement_m: tuple[float, float, float] = (0.0, 0.0, 0.01)  # case1
    arm_displacement_m: tuple[float, float, float] = (0.05, 0.0, 0.03)  # case2
    distance_change_m: tuple[float, float, float] = (0.005, 0.0, 0.0)  # case3: d12, d23, d31

    def __post_init__(self) -> None:
        _require(self.duration_s > 0, f"duration_s must be > 0, got {self.duration_s}")
        _require(self.hold_s >= 0, f"hold_s must be >= 0, got {self.hold_s}")


@dataclass(frozen=True)
class DynamicAlpha:
    """Sec. 7's dynamic alpha rule against eq. 20-22: a Puma-finger line fast enough for the
    finger to reach its velocity limit under the report's rule."""

    length_m: float = 0.25
    duration_s: float = 1.0
    hold_s: float = 0.5
    direction: tuple[float, float, float] = (0.0, -1.0, 0.0)

    def __post_init__(self) -> None:
        _check_segment(self.length_m, self.duration_s, self.hold_s, self.direction)


@dataclass(frozen=True)
class WristInHand:
    """Sec. 7's wrist in the hand: small object motions of increasing size (hand-arm,
    finger-first), each partition; a translation along `direction`, a rotation about `axis`."""

    translations_m: tuple[float, ...] = (0.005, 0.01, 0.02, 0.03, 0.05)
    rotations_deg: tuple[float, ...] = (2.0, 5.0, 10.0, 15.0, 20.0)
    direction: tuple[float, float, float] = (0.0, 1.0, 0.0)
    axis: tuple[float, float, float] = (1.0, 0.0, 0.0)  # the hand's approach axis at q0
    duration_s: float = 4.0
    hold_s: float = 0.5
    still_rad: float = 1e-6  # a joint "still": its travel below this

    def __post_init__(self) -> None:
        _require(self.duration_s > 0, f"duration_s must be > 0, got {self.duration_s}")
        _require(self.hold_s >= 0, f"hold_s must be >= 0, got {self.hold_s}")
        for name in ("direction", "axis"):
            _require(any(v != 0 for v in getattr(self, name)), f"{name} must be a non-zero vector")
        _require(len(self.translations_m) + len(self.rotations_deg) > 0, "no motion given")
        for name in ("translations_m", "rotations_deg"):
            sizes = getattr(self, name)
            increasing = all(a < b for a, b in itertools.pairwise(sizes))
            _require(all(v > 0 for v in sizes) and increasing,
                     f"{name} must be > 0 and increasing, got {sizes}")
        _require(self.still_rad > 0, f"still_rad must be > 0, got {self.still_rad}")


@dataclass(frozen=True)
class LambdaMatrix:
    """Sec. 7's lambda as a matrix against the scalar gain: Puma pose steps and a pose line,
    and the hand-object task (hand_object's case2)."""

    position_step_m: tuple[float, float, float] = (0.01, 0.0, 0.0)
    orientation_step_rad: tuple[float, float, float] = (0.1, 0.0, 0.0)
    step_duration_s: float = 1.0
    line_position_m: tuple[float, float, float] = (0.1, 0.05, 0.0)
    line_rotation_rad: tuple[float, float, float] = (0.3, 0.2, 0.0)
    line_duration_s: float = 2.0
    hold_s: float = 0.5

    def __post_init__(self) -> None:
        for name in ("step_duration_s", "line_duration_s"):
            _require(getattr(self, name) > 0, f"{name} must be > 0, got {getattr(self, name)}")
        _require(self.hold_s >= 0, f"hold_s must be >= 0, got {self.hold_s}")
        _require(any(v != 0 for v in self.position_step_m), "position_step_m must be non-zero")
        _require(any(v != 0 for v in self.orientation_step_rad),
                 "orientation_step_rad must be non-zero")


@dataclass(frozen=True)
class Scenarios:
    planar_line: PlanarLine = field(default_factory=PlanarLine)
    planar_force: PlanarForce = field(default_factory=PlanarForce)
    puma_finger_line: PumaFingerLine = field(default_factory=PumaFingerLine)
    puma_finger_force: PumaFingerForce = field(default_factory=PumaFingerForce)
    hand_object: HandObject = field(default_factory=HandObject)
    dynamic_alpha: DynamicAlpha = field(default_factory=DynamicAlpha)
    wrist_in_hand: WristInHand = field(default_factory=WristInHand)
    lambda_matrix: LambdaMatrix = field(default_factory=LambdaMatrix)


@dataclass(frozen=True)
class Bus:
    """Where the processes meet: the key prefix is handarm/<deployment>/."""

    deployment: str = "default"
    heartbeat_hz: float = 20.0  # proc/<role>/heartbeat; consumers time out after 3.5 periods
    # `handarm launch`: the processes on the router's host link to each other directly (zenoh
    # peers over owner-only unix sockets, deploy/README.md) instead of through the router:
    # lower latency, less of the router's CPU; but between the local processes the router's
    # access control no longer applies. Off: every message through the router.
    mesh: bool = False

    def __post_init__(self) -> None:
        keys.prefix(self.deployment)  # validates the name
        _require(1.0 <= self.heartbeat_hz <= 1000.0,
                 f"heartbeat_hz must be within 1-1000, got {self.heartbeat_hz}")


@dataclass(frozen=True)
class Faults:
    """Fault injection (`handarm inject`, `handarm faults`): off unless asked for; a process
    started without it refuses every fault command."""

    enabled: bool = False


@dataclass(frozen=True)
class Realtime:
    """Scheduling of the loop processes (router, emulator, servo_comm, force_acq, kinematics;
    handarm/runtime/realtime.py): every thread at SCHED_FIFO `priority` once start-up is over; 0:
    normal scheduling. Refused (no permission): a WARNING in the process's log, or with
    `required` an error that ends it."""

    priority: int = 10
    required: bool = False

    def __post_init__(self) -> None:
        realtime.check_priority(self.priority)


@dataclass(frozen=True)
class Record:
    """`handarm record`: the robot's 3D scene (deploy/record/scene.py) beside the bus's
    channels, at `scene_hz` (decimated from the system states, 250 Hz); 0: no scene."""

    scene_hz: float = 30.0

    def __post_init__(self) -> None:
        _require(self.scene_hz == 0 or 1 <= self.scene_hz <= 250,
                 f"scene_hz must be 0 (no scene) or within 1-250, got {self.scene_hz}")


@dataclass(frozen=True)
class Config:
    solver: SolverParams = field(default_factory=SolverParams)
    emulator: EmulatorParams = field(default_factory=EmulatorParams)
    supervisor: SupervisorParams = field(default_factory=SupervisorParams)
    bus: Bus = field(default_factory=Bus)
    faults: Faults = field(default_factory=Faults)
    realtime: Realtime = field(default_factory=Realtime)
    record: Record = field(default_factory=Record)
    world: World = field(default_factory=World)
    scenarios: Scenarios = field(default_factory=Scenarios)


def _check(value: Any, hint: Any, key: str) -> Any:
    origin = typing.get_origin(hint)
    if origin in (typing.Union, types.UnionType):
        for option in typing.get_args(hint):
            try:
                return _check(value, option, key)
            except ConfigError:
                continue
        raise ConfigError(f"{key}: expected {_describe(hint)}, got {value!r}")
    if hint is type(None):
        if value is not None:
            raise ConfigError(f"{key}: expected nothing")
        return None
    if dataclasses.is_dataclass(hint):
        if not isinstance(value, dict):
            raise ConfigError(f"{key}: expected a table, got {value!r}")
        return _build(hint, value, key)
    if origin is tuple:
        args = typing.get_args(hint)
        if not isinstance(value, list | tuple):
            raise ConfigError(f"{key}: expected {_describe(hint)}, got {value!r}")
        if len(args) == 2 and args[1] is Ellipsis:
            items = [args[0]] * len(value)
        else:
            items = list(args)
            if len(items) != len(value):
                raise ConfigError(f"{key}: expected {len(items)} values, got {len(value)}")
        return tuple(_check(v, h, f"{key}[{i}]") for i, (v, h) in enumerate(zip(value, items,
                                                                                   strict=True)))
    if hint is float:
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise ConfigError(f"{key}: expected a number, got {value!r}")
        return float(value)
    if hint is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(f"{key}: expected an integer, got {value!r}")
        return value
    if hint in (bool, str):
        if not isinstance(value, hint):
            raise ConfigError(f"{key}: expected {hint.__name__}, got {value!r}")
        return value
    raise ConfigError(f"{key}: unsupported schema type {hint!r}")


def _describe(hint: Any) -> str:
    return getattr(hint, "__name__", None) or str(hint).replace("typing.", "")


def _build(cls: type, table: dict[str, Any], path: str) -> Any:
    hints = typing.get_type_hints(cls)
    names = [f.name for f in dataclasses.fields(cls) if f.init]
    for key in table:
        if key not in names:
            raise ConfigError(f"{path}.{key}: unknown key (known in [{path}]: "
                              f"{', '.join(names)})".replace("[.", "["))
    values = {k: _check(v, hints[k], f"{path}.{k}".lstrip(".")) for k, v in table.items()}
    try:
        return dataclasses.replace(cls(), **values)
    except (ValueError, TypeError) as exc:
        raise ConfigError(f"[{path.lstrip('.')}] {exc}") from None


def _parse_override(text: str) -> tuple[list[str], Any]:
    key, sep, raw = text.partition("=")
    key = key.strip()
    if not sep or not key or any(not part for part in key.split(".")):
        raise ConfigError(f"--set {text!r}: expected section.key=value")
    try:
        value = tomllib.loads(f"v = {raw.strip()}")["v"]
    except tomllib.TOMLDecodeError:
        value = raw.strip()
    return key.split("."), value


def load(path: Path | None = None, overrides: Sequence[str] = ()) -> Config:
    """The configuration from a TOML file (or the defaults) with --set overrides applied."""
    table: dict[str, Any] = {}
    if path is not None:
        try:
            table = tomllib.loads(Path(path).read_text(encoding="utf-8"))
        except FileNotFoundError:
            raise ConfigError(f"config file {path} not found") from None
        except tomllib.TOMLDecodeError as exc:
            raise ConfigError(f"config file {path}: {exc}") from None
    for text in overrides:
        keys, value = _parse_override(text)
        node = table
        for part in keys[:-1]:
            node = node.setdefault(part, {})
            if not isinstance(node, dict):
                raise ConfigError(f"--set {text!r}: {part} is not a table")
        node[keys[-1]] = value
    return _build(Config, table, "")


def add_config_options(parser: argparse.ArgumentParser) -> None:
    """`--config FILE` and `--set KEY=VALUE`, the options every command that loads a Config
    takes (`load(args.config, args.overrides)`)."""
    parser.add_argument("--config", type=Path, metavar="FILE",
                        help="TOML configuration file (default: none, the built-in defaults)")
    parser.add_argument("--set", dest="overrides", action="append", default=[],
                        metavar="KEY=VALUE", help="override one configuration key (repeatable)")
