"""Fault models of the emulated hardware: protocol/fault_spec.py's sensor and controller faults.

Pure and tick-driven (no I/O, no clock): time is counted in servo ticks. A fault injected
before tick T may affect ticks T, T+1, ...; `duration_s` is round(duration_s / tick_s) ticks
(at least 1), 0 meaning until cleared; `count` is the number of ticks (controller faults) or
samples (sensor faults) affected, 0 meaning no limit (spike and encoder_glitch: 0 means 1).
With probability p < 1 each tick or sample is affected independently with probability p,
drawn from numpy's default_rng(seed) of the fault. A fault ends after its count or duration,
on `clear`, or when a new fault on the same target (a sensor, a controller) replaces it.

Sensor faults, on each new reading of the chosen sensor(s) (0-2 fingertips, 3 palm):

- frozen: the values and saturated flag of its last reading before the fault, bit for bit;
- nan: NaN on every axis (flag 0);
- spike: + magnitude N on every axis, before saturation;
- saturation: + the sensor's saturation on every axis, flag set;
- bias_drift: + magnitude N/s x the time since the fault started, every axis, before
  saturation (a sample is taken after its tick's step: the one at tick T has drifted 1 tick);
- noise: extra Gaussian noise (own generator), total std magnitude x noise_N per axis,
  before saturation.

Controller faults:

- freeze: the controller's processor hangs: its `tick` is not called, set-points and commands
  are refused and nothing is published for it (`Hardware.frozen`); its joints' PD laws keep
  servoing its last q_cmd, qdot_cmd. With p = 1 it hangs at the inject; hung or not is decided
  at the start of each tick and holds until the next one.
- encoder_glitch: the encoder read taken at the end of an affected tick is offset by
  magnitude rad on the controller's first joint: the published state, `Hardware.q_meas`, the
  controller and its PD law on the next tick see it; the plant's true q and the measured
  velocity (differentiated from the clean reads) do not. Restored before the next read.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from handarm.protocol.fault_spec import FaultSpec, FaultSpecError

from .emulator_params import SensorParams
from .sensors import Reading

SENSOR_INDEX = {"tip1": (0,), "tip2": (1,), "tip3": (2,), "palm": (3,), "all": (0, 1, 2, 3)}
SENSOR_NAMES = ("tip1", "tip2", "tip3", "palm")
ADDITIVE = ("spike", "bias_drift", "noise")  # added before saturation
DEFAULT_NOISE_N = 0.02  # SensorParams' default noise_N


@dataclass(eq=False)
class Fault:
    """One injected fault: its window of ticks, its count, its generator."""

    spec: FaultSpec
    start: int  # the first tick it may affect
    end: int | None  # the first tick after its window; None: until cleared
    limit: int | None  # ticks or samples it may affect; None: no limit
    rng: np.random.Generator
    sensors: list[int] = field(default_factory=list)  # sensor faults: the indices it holds
    held: dict[int, tuple[np.ndarray, int]] = field(default_factory=dict)  # frozen: values
    affected: int = 0

    @property
    def exhausted(self) -> bool:
        return self.limit is not None and self.affected >= self.limit

    def hit(self, tick: int) -> bool:
        """Whether tick (or the sample at tick) `tick` is affected; counts it if so."""
        if self.exhausted or tick < self.start or (self.end is not None and tick >= self.end):
            return False
        p = self.spec.probability
        if p < 1.0 and self.rng.random() >= p:
            return False
        self.affected += 1
        return True

    def describe(self) -> str:
        text = self.spec.describe()
        if self.spec.kind == "sensor" and len(self.sensors) < len(SENSOR_INDEX[self.spec.sensor]):
            text += f" (still on {', '.join(SENSOR_NAMES[i] for i in self.sensors)})"
        window = f"from tick {self.start}"
        if self.end is not None:
            window += f" to {self.end - 1} ({self.end - self.start} ticks)"
        return f"{text}: {window}"


class SensorFaults:
    """The sensor faults, applied by `ForceSensors.read` (`tick` set by the caller)."""

    def __init__(self, params: SensorParams, tick_s: float) -> None:
        self.params, self.tick_s = params, tick_s
        self.by_sensor: list[Fault | None] = [None, None, None, None]
        self.tick = 0
        self._hits: list[Fault] = []

    def extra_noise(self, factor: float) -> float:
        """The std added so that the total is factor x noise_N (independent noises add in
        variance); a noiseless sensor has no noise to multiply: factor x 0.02 N (the default
        noise_N) then."""
        n = self.params.noise_N
        return n * math.sqrt(factor * factor - 1.0) if n > 0 else factor * DEFAULT_NOISE_N

    def faults(self) -> list[Fault]:
        out: list[Fault] = []
        for f in self.by_sensor:
            if f is not None and f not in out:
                out.append(f)
        return out

    def saturation(self, i: int) -> float:
        return self.params.saturation_N if i < 3 else self.params.palm_saturation_N

    def before_clip(self, tips: np.ndarray, palm: np.ndarray) -> None:
        """Decide which faults affect this sample; add spike, bias drift and noise."""
        self._hits = hits = [f for f in self.faults() if f.hit(self.tick)]
        for f in hits:
            action, m = f.spec.action, f.spec.magnitude
            if action not in ADDITIVE:
                continue
            for i in f.sensors:
                row = tips[i] if i < 3 else palm
                if action == "spike":
                    row += m
                elif action == "bias_drift":
                    row += m * (self.tick - f.start + 1) * self.tick_s
                else:
                    row += f.rng.normal(0.0, self.extra_noise(m), 3)

    def after_clip(self, reading: Reading) -> None:
        """Replace the values of frozen, nan and saturated sensors; end exhausted faults."""
        for f in self._hits:
            action = f.spec.action
            if action in ADDITIVE:
                continue
            for i in f.sensors:
                row = reading.tips[i] if i < 3 else reading.palm
                if action == "frozen":
                    if i not in f.held:  # no reading before the fault: hold this one
                        f.held[i] = (row.copy(), int(reading.saturated[i]))
                    values, flag = f.held[i]
                    row[:] = values
                    reading.saturated[i] = flag
                elif action == "nan":
                    row[:] = math.nan
                    reading.saturated[i] = 0
                else:  # saturation
                    row[:] = self.saturation(i)
                    reading.saturated[i] = 1
        for f in self._hits:
            if f.exhausted:
                self.remove(f)
        self._hits = []

    def remove(self, fault: Fault) -> None:
        for i, f in enumerate(self.by_sensor):
            if f is fault:
                self.by_sensor[i] = None

    def expire(self, next_tick: int) -> None:
        for f in self.faults():
            if f.exhausted or (f.end is not None and next_tick >= f.end):
                self.remove(f)


class Faults:
    """Every active fault of one `Hardware`; `first_joint`: each controller's first joint."""

    def __init__(self, tick_s: float, sensor_params: SensorParams,
                 first_joint: dict[str, int]) -> None:
        self.tick_s = tick_s
        self.first_joint = first_joint
        self.sensors = SensorFaults(sensor_params, tick_s)
        self.controllers: dict[str, Fault] = {}
        self.hung: set[str] = set()  # frozen controllers, this tick
        self.glitched: dict[int, float] = {}  # joint -> its clean encoder read

    def busy(self) -> bool:
        return bool(self.controllers or self.glitched or self.sensors.faults())

    def descriptions(self) -> list[str]:
        return [f.describe() for f in (*self.sensors.faults(), *self.controllers.values())]

    def inject(self, spec: FaultSpec, tick: int, last: Reading | None,
               q_meas: np.ndarray) -> str:
        """Start `spec` at tick `tick` (last: the newest sensor reading, for frozen)."""
        if spec.kind not in ("sensor", "controller"):
            raise FaultSpecError(f"fault kind: {spec.kind!r} faults are not applied by the "
                                 "emulated hardware (sensor and controller faults are)")
        if spec.kind == "sensor":
            supported = spec.action in ("frozen", "nan", "spike", "saturation", "bias_drift",
                                        "noise") and spec.sensor in SENSOR_INDEX
        else:
            supported = spec.action in ("freeze", "encoder_glitch") \
                and spec.controller in self.first_joint
        if not supported:
            raise FaultSpecError(f"fault action: {spec.describe()} is not supported")
        end = None
        if spec.duration_s > 0:
            end = tick + max(1, round(spec.duration_s / self.tick_s))
        limit = spec.count or (1 if spec.action in ("spike", "encoder_glitch") else None)
        fault = Fault(spec, tick, end, limit, np.random.default_rng(spec.seed))
        if spec.kind == "sensor":
            fault.sensors = list(SENSOR_INDEX[spec.sensor])
            for i in fault.sensors:
                old = self.sensors.by_sensor[i]
                if old is not None:
                    old.sensors.remove(i)
                self.sensors.by_sensor[i] = fault
                if spec.action == "frozen" and last is not None:
                    row = last.tips[i] if i < 3 else last.palm
                    fault.held[i] = (row.copy(), int(last.saturated[i]))
        else:
            self._end_controller_fault(spec.controller, q_meas)
            self.controllers[spec.controller] = fault
            if spec.action == "freeze" and spec.probability == 1.0:
                self.hung.add(spec.controller)
        return fault.describe()

    def _end_controller_fault(self, name: str, q_meas: np.ndarray) -> None:
        self.controllers.pop(name, None)
        self.hung.discard(name)
        j = self.first_joint[name]
        if j in self.glitched:
            q_meas[j] = self.glitched.pop(j)

    def clear(self, q_meas: np.ndarray) -> None:
        """End every fault now (a glitched encoder read is restored at once)."""
        for name in list(self.controllers):
            self._end_controller_fault(name, q_meas)
        for j, clean in self.glitched.items():
            q_meas[j] = clean
        self.glitched.clear()
        self.sensors.by_sensor = [None, None, None, None]

    # ---------------------------------------------------------------- per tick

    def begin_tick(self, tick: int) -> None:
        """Before the controllers: which controllers hang during this tick."""
        self.sensors.tick = tick
        for name, f in list(self.controllers.items()):
            if f.spec.action != "freeze":
                continue
            if f.exhausted or (f.end is not None and tick >= f.end):
                del self.controllers[name]
                self.hung.discard(name)
            elif f.hit(tick):
                self.hung.add(name)
            else:
                self.hung.discard(name)

    def before_step(self, q_meas: np.ndarray) -> None:
        """After the PD laws, before the plant's new encoder read: restore the clean reads."""
        for j, clean in self.glitched.items():
            q_meas[j] = clean
        self.glitched.clear()

    def after_step(self, tick: int, q_meas: np.ndarray) -> None:
        """After the plant's new encoder read: offset it on the glitched controllers."""
        for name, f in list(self.controllers.items()):
            if f.spec.action != "encoder_glitch":
                continue
            if f.hit(tick):
                j = self.first_joint[name]
                self.glitched[j] = float(q_meas[j])
                q_meas[j] += f.spec.magnitude
            if f.exhausted:
                del self.controllers[name]

    def end_tick(self, tick: int) -> None:
        """After the tick: end the faults whose duration is over (freeze: at the next tick)."""
        self.sensors.expire(tick + 1)
        for name, f in list(self.controllers.items()):
            if f.spec.action != "freeze" and f.end is not None and tick + 1 >= f.end:
                del self.controllers[name]
