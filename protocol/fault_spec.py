"""What a fault injection asks for: `FaultSpec`, carried as JSON in a FaultCommand.

`handarm inject` (deploy/faults/inject.py) sends one to the process that applies it, on
`fault/<role>`; a process acts on it only if it was started with fault injection enabled
(`faults.enabled`), and answers on `fault/reply/<role>`. Three kinds:

- message: at the publisher of `stream` (protocol/interposer.py): drop, delay, duplicate,
  reorder or corrupt its outgoing messages;
- sensor: in the emulator's force sensors (servo_emulator/hardware_faults.py): frozen, nan, spike,
  saturation, bias_drift, noise;
- controller: in one emulated controller: freeze (its state and status stop), encoder_glitch.

Which messages: each with `probability`, for `count` of them (0: no limit), for `duration_s`
(0: until cleared); a burst is `probability=1, count=N`. `clear` ends every fault of the
process (or of one stream). Magnitudes: delay_ms and jitter_ms (delay), magnitude (spike:
N; bias_drift: N/s; noise: the factor on the noise; encoder_glitch: rad; saturation: unused).
"""

from __future__ import annotations

import json
import math
from dataclasses import asdict, dataclass, fields
from typing import Any

from . import keys
from . import messages as msg

MESSAGE_ACTIONS = ("drop", "delay", "duplicate", "reorder", "corrupt")
SENSOR_ACTIONS = ("frozen", "nan", "spike", "saturation", "bias_drift", "noise")
CONTROLLER_ACTIONS = ("freeze", "encoder_glitch")
KINDS = {"message": MESSAGE_ACTIONS, "sensor": SENSOR_ACTIONS,
         "controller": CONTROLLER_ACTIONS}
SENSORS = ("tip1", "tip2", "tip3", "palm", "all")



class FaultSpecError(ValueError):
    """A fault specification that cannot be applied (the message names the field)."""


@dataclass(frozen=True)
class FaultSpec:
    kind: str  # message, sensor, controller, or "clear"
    action: str = ""
    stream: str = ""  # message: a key template of the key table, e.g. "sys/setpoint"
    controller: str = ""  # per-controller streams and controller faults ("": every one)
    sensor: str = "all"
    probability: float = 1.0
    count: int = 0  # messages (message), ticks (sensor, controller) affected; 0: no limit
    duration_s: float = 0.0  # 0: until cleared (or count reached)
    delay_ms: float = 0.0
    jitter_ms: float = 0.0
    magnitude: float = 0.0
    seed: int = 0

    def __post_init__(self) -> None:
        def bad(name: str, why: str) -> FaultSpecError:
            return FaultSpecError(f"fault {name}: {why}")

        if self.kind == "clear":
            if self.stream:
                keys.stream(self.stream)
            return
        if self.kind not in KINDS:
            raise bad("kind", f"{self.kind!r} is not one of clear, {', '.join(KINDS)}")
        if self.action not in KINDS[self.kind]:
            raise bad("action", f"{self.action!r}: a {self.kind} fault is one of "
                      f"{', '.join(KINDS[self.kind])}")
        if self.kind == "message":
            try:
                s = keys.stream(self.stream)
            except KeyError:
                raise bad("stream", f"{self.stream!r} is not a key of the key table") from None
            if s.schema is None:
                raise bad("stream", f"{self.stream} is a liveliness token, not a stream")
            if self.publisher_role() not in keys.HARDWARE_ROLES:
                raise bad("stream", f"{self.stream} is published by {s.publisher_text}: "
                          f"faults apply at {', '.join(keys.HARDWARE_ROLES)}")
            if self.controller and not s.per_controller:
                raise bad("controller", f"{self.stream} is not a per-controller stream")
        if self.controller and self.controller not in msg.CONTROLLERS:
            raise bad("controller", f"{self.controller!r} is not one of "
                      f"{', '.join(msg.CONTROLLERS)}")
        if self.kind == "controller" and not self.controller:
            raise bad("controller", "a controller fault names its controller")
        if self.sensor not in SENSORS:
            raise bad("sensor", f"{self.sensor!r} is not one of {', '.join(SENSORS)}")
        for name in ("probability", "duration_s", "delay_ms", "jitter_ms", "magnitude"):
            if not math.isfinite(getattr(self, name)):
                raise bad(name, "must be finite")
        if not 0.0 < self.probability <= 1.0:
            raise bad("probability", f"must be in (0, 1], got {self.probability}")
        for name in ("count", "duration_s", "delay_ms", "jitter_ms"):
            if getattr(self, name) < 0:
                raise bad(name, f"must be >= 0, got {getattr(self, name)}")
        if self.action == "delay" and self.delay_ms + self.jitter_ms <= 0:
            raise bad("delay_ms", "a delay needs delay_ms or jitter_ms > 0")
        if self.action in ("spike", "encoder_glitch", "bias_drift") and self.magnitude == 0:
            raise bad("magnitude", f"{self.action} needs a non-zero magnitude")
        if self.action == "noise" and not self.magnitude > 1:
            raise bad("magnitude", f"noise multiplies the sensor noise: > 1, got "
                      f"{self.magnitude}")

    def publisher_role(self) -> str:
        """The process that applies the fault."""
        if self.kind == "message":
            publisher = keys.stream(self.stream).publisher
            return publisher if isinstance(publisher, str) else "*"
        return "emulator"

    def to_json(self) -> str:
        default = FaultSpec(kind="clear")
        return json.dumps({k: v for k, v in asdict(self).items()
                           if k == "kind" or v != getattr(default, k)}, sort_keys=True)

    def describe(self) -> str:
        if self.kind == "clear":
            return f"clear {self.stream or 'every fault'}"
        what = {"message": self.stream, "sensor": f"sensor {self.sensor}",
                "controller": f"controller {self.controller}"}[self.kind]
        if self.controller and self.kind == "message":
            what += f" ({self.controller})"
        parts = [f"{self.action} {what}"]
        if self.probability < 1:
            parts.append(f"p={self.probability:g}")
        if self.count:
            parts.append(f"{self.count} {'messages' if self.kind == 'message' else 'ticks'}")
        if self.duration_s:
            parts.append(f"for {self.duration_s:g} s")
        if self.action == "delay":
            parts.append(f"{self.delay_ms:g} ms" + (f" +- {self.jitter_ms:g} ms"
                                                     if self.jitter_ms else ""))
        if self.magnitude:
            parts.append(f"magnitude {self.magnitude:g}")
        return ", ".join(parts)


def parse(text: str) -> FaultSpec:
    """A FaultSpec from its JSON text; FaultSpecError naming what is wrong."""
    try:
        table = json.loads(text)
    except json.JSONDecodeError as e:
        raise FaultSpecError(f"fault: not JSON ({e})") from None
    return from_dict(table)


def from_dict(table: Any) -> FaultSpec:
    if not isinstance(table, dict):
        raise FaultSpecError("fault: expected a JSON object")
    known = {f.name: f.type for f in fields(FaultSpec)}
    unknown = sorted(set(table) - set(known))
    if unknown:
        raise FaultSpecError(f"fault: unknown field(s) {', '.join(unknown)} (known: "
                             f"{', '.join(known)})")
    if "kind" not in table:
        raise FaultSpecError("fault: no kind (clear, message, sensor, controller)")
    values: dict[str, Any] = {}
    for name, value in table.items():
        kind = known[name]
        if kind == "str" and not isinstance(value, str):
            raise FaultSpecError(f"fault {name}: expected a string, got {value!r}")
        if kind == "int" and (isinstance(value, bool) or not isinstance(value, int)):
            raise FaultSpecError(f"fault {name}: expected an integer, got {value!r}")
        if kind == "float":
            if isinstance(value, bool) or not isinstance(value, int | float):
                raise FaultSpecError(f"fault {name}: expected a number, got {value!r}")
            value = float(value)
        values[name] = value
    return FaultSpec(**values)
