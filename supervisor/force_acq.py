"""Board 2, force acquisition: fingertip and palm sensors -> filtered base-frame forces.

One loop, driven by the sensor samples: read the raw SensorSample, a block of the samples of
one set-point period (and the newest system state, for the sensor frames, and any `tare`
command); update with `ForceFilter.update` (pure), sample by sample; write the FilteredForces
at the kinematics rate (the first sample at or after the tick before each cycle's: the last
of the block the emulator sends that tick, there when the cycle, which takes the newest,
starts), and at once when the faults change.

The block costs the reflex and the fault alarms at most a set-point period less one tick of
delay (3 ticks at 250 Hz: the reflex's bound is 2 kinematics cycles, 8 ticks); at a 1 kHz
kinematics rate a block is one sample.

Per sensor (tip1, tip2, tip3, palm): subtract the bias (measured by a tare: the mean of the
next `tare_samples` readings, in the sensor frame), low-pass (first order, `cutoff_hz`, in
the sensor frame), rotate into the base frame with the sensor's frame from the system state
(the hand-arm model: a fingertip sensor sits in its fingertip's frame, the palm's in the palm
frame: what the emulator's sensors report in), detect contact (|F| above `contact_N`, left
below half of it) and faults: saturated (the sensor's flag), frozen (`frozen_samples`
bit-identical readings in a row: a live sensor always flickers by its noise), non-finite (a
block the decoder refused as not finite: every sensor of that block).

Alarms, reported on sys/fault/force_acq (servo_comm holds the system at once): the force
reflex (a tared, unfiltered |F| above `reflex_N`: the low-pass would delay it by a few
samples) and every sensor fault. One report per episode: the next comes after a clean sample.
"""

from __future__ import annotations

import logging
import math

import numpy as np
import zenoh
from numba import njit

from handarm.config import Config
from handarm.kinematics import models
from handarm.kinematics.models import Model, ModelData
from handarm.protocol import keys, session
from handarm.protocol import messages as msg
from handarm.protocol.codec import DecodeStats, Encoder
from handarm.runtime.signals import StopFlag

from . import board
from .board_params import ForceAcqParams
from .rate import RateGate, decimation

ROLE = "force_acq"
FAULT = {name: i for i, name in enumerate(msg.SENSOR_FAULTS)}


class ForceFilter:
    """Tare, filter, transform, contact and faults for the four 3-axis sensors (no I/O).

    The per-sample work is one compiled kernel (`_filter`): as numpy calls it would take a
    tenth of the 1 kHz sample period."""

    def __init__(self, params: ForceAcqParams, sample_s: float) -> None:
        self.params = params
        self.gain = 1.0 - math.exp(-2.0 * math.pi * params.cutoff_hz * sample_s)
        self.bias = np.zeros((4, 3))
        self.filtered = np.zeros((4, 3))
        self.contact = np.zeros(4, dtype=np.int64)
        self.faults = np.zeros(4, dtype=np.int64)
        self.forces = np.zeros((4, 3))
        self._tared_N = np.zeros(4)  # |F| of the tared, unfiltered reading: the reflex's
        self._last_raw = np.full((4, 3), np.nan)
        self._same = np.zeros(4, dtype=np.int64)
        self._tare_sum = np.zeros((4, 3))
        self._counts = np.zeros(2, dtype=np.int64)  # started (0/1), tare samples left
        self.alarm = ""  # why this sample calls for a safe hold ('' if it does not)

    def tare(self) -> None:
        """Measure the bias over the next `tare_samples` readings (hold the hand still)."""
        self._tare_sum[:] = 0.0
        self._counts[1] = self.params.tare_samples

    def update(self, raw: np.ndarray, saturated: np.ndarray, R: np.ndarray
               ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """raw (4, 3) sensor-frame readings, saturated (4,), R (4, 3, 3) sensor frames in the
        base frame -> (forces (4, 3) base frame, contact (4,), faults (4,)): the filter's own
        buffers, overwritten by the next update."""
        p = self.params
        over = _filter(np.ascontiguousarray(raw, dtype=float), np.asarray(saturated) != 0,
                       np.ascontiguousarray(R, dtype=float), self.gain, p.contact_N,
                       p.reflex_N, p.frozen_samples, p.tare_samples, self.bias, self.filtered,
                       self._last_raw, self._same, self._tare_sum, self._counts, self.forces,
                       self.contact, self.faults, self._tared_N)
        self.alarm = self._alarm(over)
        return self.forces, self.contact, self.faults

    def _alarm(self, over: int) -> str:
        if over >= 0:
            return f"force reflex: {msg.SENSORS[over]} |F| {self._tared_N[over]:.1f} N above " \
                   f"{self.params.reflex_N:g} N"
        bad = np.flatnonzero(self.faults != FAULT["ok"])
        if bad.size:
            k = int(bad[0])
            return f"sensor {msg.SENSORS[k]} {msg.SENSOR_FAULTS[self.faults[k]]}"
        return ""


_OK, _FROZEN, _SATURATED = FAULT["ok"], FAULT["frozen"], FAULT["saturated"]


@njit(cache=True)
def _filter(raw: np.ndarray, saturated: np.ndarray, R: np.ndarray, gain: float,
            contact_N: float, reflex_N: float, frozen_samples: int, tare_samples: int,
            bias: np.ndarray, filtered: np.ndarray, last_raw: np.ndarray, same: np.ndarray,
            tare_sum: np.ndarray, counts: np.ndarray, forces: np.ndarray,
            contact: np.ndarray, faults: np.ndarray, tared_N: np.ndarray) -> int:
    """One sample through ForceFilter's state (updated in place): tare (the mean of the next
    `tare_samples` readings; the filter's state shifts with it, no step in the output),
    frozen count, first-order low-pass of the tared reading, rotation into the base frame,
    contact hysteresis (on above contact_N, off below half), faults (saturated over frozen).
    Returns the sensor of largest tared |F| if that is above reflex_N, else -1."""
    if counts[1] > 0:
        tare_sum += raw
        counts[1] -= 1
        if counts[1] == 0:
            bias[:] = tare_sum / tare_samples
            filtered -= bias
    largest, over = 0.0, -1
    for k in range(4):
        if raw[k, 0] == last_raw[k, 0] and raw[k, 1] == last_raw[k, 1] and \
                raw[k, 2] == last_raw[k, 2]:
            same[k] += 1
        else:
            same[k] = 0
        t0, t1, t2 = raw[k, 0] - bias[k, 0], raw[k, 1] - bias[k, 1], raw[k, 2] - bias[k, 2]
        last_raw[k] = raw[k]
        if counts[0]:
            filtered[k, 0] += gain * (t0 - filtered[k, 0])
            filtered[k, 1] += gain * (t1 - filtered[k, 1])
            filtered[k, 2] += gain * (t2 - filtered[k, 2])
        else:
            filtered[k, 0], filtered[k, 1], filtered[k, 2] = t0, t1, t2
        f0, f1, f2 = filtered[k, 0], filtered[k, 1], filtered[k, 2]
        for i in range(3):
            forces[k, i] = R[k, i, 0] * f0 + R[k, i, 1] * f1 + R[k, i, 2] * f2
        magnitude = math.sqrt(forces[k, 0] ** 2 + forces[k, 1] ** 2 + forces[k, 2] ** 2)
        if magnitude > contact_N:
            contact[k] = 1
        elif magnitude < 0.5 * contact_N:
            contact[k] = 0
        faults[k] = _OK
        if frozen_samples > 0 and same[k] + 1 >= frozen_samples:
            faults[k] = _FROZEN
        if saturated[k]:
            faults[k] = _SATURATED
        tared_N[k] = math.sqrt(t0 * t0 + t1 * t1 + t2 * t2)
        if tared_N[k] > largest:
            largest = tared_N[k]
            if largest > reflex_N:
                over = k
    counts[0] = 1
    return over


def sensor_frames(model: Model, data: ModelData, q: np.ndarray, out: np.ndarray
                  ) -> np.ndarray:
    """The four sensors' rotations (base frame) at q: fingertip frames, then the palm's."""
    model.kinematics(q, data)
    out[:3] = data.tips[:, :3, :3]
    out[3] = data.frames[int(model.arm[-1])][:3, :3]
    return out


def warm_up() -> None:
    """Compile (or load from numba's cache) the sensor frames' and the filter's kernels
    before going live."""
    model = models.get("hand-arm")
    R = sensor_frames(model, model.make_data(), model.q0, np.zeros((4, 3, 3)))
    ForceFilter(ForceAcqParams(), 1e-3).update(np.zeros((4, 3)), np.zeros(4, np.int64), R)


class ForceAcqBoard:
    role = ROLE

    def __init__(self, cfg: Config, bus: session.Bus, log: logging.Logger) -> None:
        self.inputs = board.Inputs()
        self.log = log
        sample_s = 1.0 / cfg.emulator.sensors.rate_hz
        self.filter = ForceFilter(cfg.supervisor.force_acq, sample_s)
        self.model = models.get("hand-arm")
        self.data = self.model.make_data()
        self.R = np.tile(np.eye(3), (4, 1, 1))
        warm_up()
        self.raw = np.zeros((4, 3))
        self.stats = {name: DecodeStats() for name in ("sensors", "state", "ops")}
        self.sub_raw = self.inputs.subscribe(bus, keys.SENSORS_RAW)
        self.sub_state = self.inputs.subscribe(bus, keys.SYS_STATE)
        self.ops = board.OperatorCommands(bus, ROLE, self.inputs, ("tare",), self.stats["ops"])
        self.pub = bus.publisher(keys.SYS_FORCES)
        self.pub_fault = bus.publisher(keys.SYS_FAULT, role=ROLE)
        self.enc_fault = Encoder(msg.FAULT_REPORT, ROLE)
        self.alarmed = False  # an episode reported; reset by a clean sample
        self.enc = Encoder(msg.FILTERED_FORCES, ROLE)
        self.last_tick = 0
        # due a tick before each kinematics cycle's: there when the cycle's state comes
        every = decimation(cfg.supervisor.kinematics.rate_hz, cfg.emulator.tick_s)
        self.gate = RateGate(every, every - 1)
        self.sent_faults = np.zeros(4, dtype=np.int64)
        self.skipped_at_start: int | None = None  # samples queued during the start-up

    def cycles(self) -> list[board.Cycle]:
        return [self.cycle]

    def shutdown(self) -> None:
        """Nothing to say: the filtered forces stop."""

    def cycle(self) -> None:
        sample = self.sub_raw.recv()
        if self.skipped_at_start is None:
            sample = self._skip_start_up(sample)
        payload = sample.payload.to_bytes()
        m = self.stats["sensors"].decode(msg.SENSOR_SAMPLE, payload)
        self._read_state()
        self._read_ops()
        if m is None:
            if self.stats["sensors"].last_error is not None and \
                    self.stats["sensors"].last_error.reason == "not_finite":
                self._publish_non_finite()
                self._report("sensor sample not finite (NaN/Inf)")
            return
        n, every = m["samples"], m["period_ticks"]
        tips, palm = m["tips"].reshape(n, 3, 3), m["palm"].reshape(n, 3)
        saturated = m["saturated"].reshape(n, 4)
        for i in range(n):  # the block's samples, oldest first, each as if it came alone
            self.last_tick = m["tick"] + i * every
            self.raw[:3] = tips[i]
            self.raw[3] = palm[i]
            forces, contact, faults = self.filter.update(self.raw, saturated[i], self.R)
            if self.gate.due(self.last_tick) or not np.array_equal(faults, self.sent_faults):
                self.gate.take(self.last_tick)
                self._publish(forces, contact, faults, m["origin_ns"])
            if self.filter.alarm:
                self._report(self.filter.alarm)
            else:
                self.alarmed = False

    def _skip_start_up(self, sample: zenoh.Sample) -> zenoh.Sample:
        """The newest of the samples queued before the loop first ran (its start-up, a
        collection and the threads' start): filtering that backlog first would keep the forces
        that old once the system runs, a "forces stale" hold.
        Skipped unread (try_recv is far faster than the samples come, so this ends)."""
        skipped = 0
        while (newer := self.sub_raw.try_recv()) is not None:
            sample, skipped = newer, skipped + 1
        self.skipped_at_start = skipped
        if skipped:
            self.log.info("skipped %d sensor samples queued during the start-up", skipped)
        return sample

    def _report(self, fault: str) -> None:
        """Once per episode: servo_comm latches the first and holds the system."""
        if not self.alarmed:
            self.alarmed = True
            self.pub_fault.put(self.enc_fault.encode({"tick": self.last_tick, "fault": fault}))
            self.log.error("tick %d: %s", self.last_tick, fault)

    def _publish(self, forces: np.ndarray, contact: np.ndarray, faults: np.ndarray,
                 origin_ns: int | None) -> None:
        self.sent_faults[:] = faults
        self.pub.put(self.enc.encode({
            "tick": self.last_tick, "tips": forces[:3].ravel(), "palm": forces[3],
            "contact": contact, "faults": faults}, origin_ns=origin_ns))

    def _publish_non_finite(self) -> None:
        """A sample with NaN/Inf: the last good forces, every sensor flagged non-finite."""
        f = self.filter
        forces = np.einsum("kij,kj->ki", self.R, f.filtered)
        self._publish(forces, f.contact, np.full(4, FAULT["non-finite"]), None)

    def _read_state(self) -> None:
        sample = self.sub_state.try_recv()  # a ring of depth 1: the newest
        if sample is None:
            return
        s = self.stats["state"].decode(msg.SYSTEM_STATE, sample.payload.to_bytes())
        if s is not None:
            sensor_frames(self.model, self.data, s["q"], self.R)

    def _read_ops(self) -> None:
        for m in self.ops.take():  # tare
            self.filter.tare()
            self.log.info("tare over the next %d samples", self.filter.params.tare_samples)
            self.ops.replies.send(m, True, f"tare over the next "
                                  f"{self.filter.params.tare_samples} samples")


def run(cfg: Config, zconfig: zenoh.Config, stop: StopFlag, log: logging.Logger) -> int:
    return board.serve(ROLE, zconfig, lambda bus: ForceAcqBoard(cfg, bus, log),
                       cfg, stop, log)
