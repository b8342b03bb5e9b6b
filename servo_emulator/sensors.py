"""The fingertip and palm force sensors (their design is this project's choice).

Three 3-axis fingertip sensors and a 3-axis palm sensor read the true contact forces of the
world (sensed convention: the force the environment exerts on the robot) in their own
frames: a fingertip sensor in its fingertip's link frame, the palm sensor in the palm frame.
Each reading is  clip(R^T F + bias + noise, -saturation, +saturation), with Gaussian noise
(per axis, independent), a constant bias per axis and symmetric saturation (the flag says
which sensor saturated). Sensors sample at `rate_hz` (a whole number of servo ticks); between
samples there is no new reading. Injected faults (hardware_faults.py) act on a reading when
`read` is given them: spike, bias drift and noise before the saturation, frozen, nan and
saturation after it. Their parameters: `SensorParams` (emulator_params.py).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
from numba import njit

from .emulator_params import SensorParams

if TYPE_CHECKING:
    from .hardware_faults import SensorFaults


@dataclass
class Reading:
    tips: np.ndarray  # (3, 3) fingertip readings, sensor frames
    palm: np.ndarray  # (3,)
    saturated: np.ndarray  # (4,) int, tip1, tip2, tip3, palm
    sample: int


NOISE_BLOCK = 1024  # samples of noise drawn at once (the same stream as one at a time)


class ForceSensors:
    def __init__(self, params: SensorParams, tick_s: float) -> None:
        self.params = params
        self.every = round(1.0 / (params.rate_hz * tick_s))
        if self.every < 1 or abs(self.every * params.rate_hz * tick_s - 1.0) > 1e-9:
            raise ValueError(f"sensor rate {params.rate_hz:g} Hz must divide the servo rate "
                             f"{1.0 / tick_s:g} Hz")
        self.rng = np.random.default_rng(params.seed)
        self.bias = np.asarray(params.bias_N, dtype=float)
        self.samples = 0
        self.last: Reading | None = None  # the newest reading (as returned, faults included)
        self.noise = np.zeros((NOISE_BLOCK, 4, 3))
        self._next = NOISE_BLOCK  # the next unused row of noise

    def due(self, tick: int) -> bool:
        return tick % self.every == 0

    def noise_row(self) -> int:
        """The row of `noise` that holds the next sample's (4, 3) noise, fingertips then palm,
        as drawn one sample at a time (NOISE_BLOCK samples are drawn at once); `record` takes
        it."""
        if self._next == NOISE_BLOCK:
            if self.params.noise_N > 0:
                self.rng.standard_normal(out=self.noise)
                self.noise *= self.params.noise_N
            self._next = 0
        return self._next

    def record(self, tips: np.ndarray, palm: np.ndarray, saturated: np.ndarray) -> Reading:
        """The sample of `noise_row`'s noise, read into these arrays: the newest reading."""
        self._next += 1
        self.samples += 1
        self.last = Reading(tips=tips, palm=palm, saturated=saturated, sample=self.samples)
        return self.last

    def read(self, F_tips: np.ndarray, F_palm: np.ndarray, R_tips: np.ndarray,
             R_palm: np.ndarray, faults: SensorFaults | None = None) -> Reading:
        """One sample from base-frame forces and the sensor frames' rotations (base frame);
        `faults`: the injected sensor faults, if any."""
        p = self.params
        tips, palm = np.empty((3, 3)), np.empty(3)
        sense_kernel(F_tips, F_palm, R_tips, R_palm, self.bias, self.noise[self.noise_row()],
                     tips, palm)
        if faults is not None:
            faults.before_clip(tips, palm)
        saturated = np.zeros(4, dtype=np.int64)
        saturate_kernel(tips, palm, p.saturation_N, p.palm_saturation_N, saturated)
        reading = self.record(tips, palm, saturated)
        if faults is not None:
            faults.after_clip(reading)
        return reading


@njit(cache=True)
def sense_kernel(F_tips: np.ndarray, F_palm: np.ndarray, R_tips: np.ndarray,
                 R_palm: np.ndarray, bias: np.ndarray, noise: np.ndarray, tips: np.ndarray,
                 palm: np.ndarray) -> None:
    """tips[k] = R_k^T F_k + bias + noise[k]; palm likewise (noise[3])."""
    for a in range(3):
        for k in range(3):
            tips[k, a] = (R_tips[k, 0, a] * F_tips[k, 0] + R_tips[k, 1, a] * F_tips[k, 1]
                          + R_tips[k, 2, a] * F_tips[k, 2] + bias[a] + noise[k, a])
        palm[a] = (R_palm[0, a] * F_palm[0] + R_palm[1, a] * F_palm[1]
                   + R_palm[2, a] * F_palm[2] + bias[a] + noise[3, a])


@njit(cache=True)
def saturate_kernel(tips: np.ndarray, palm: np.ndarray, limit: float, palm_limit: float,
                    saturated: np.ndarray) -> None:
    """Flag (saturated[k] = 1) and clip to +-limit each sensor's axes, in place (a NaN stays
    NaN and flags nothing, as np.clip and a comparison do)."""
    for k in range(4):
        row, lim = (tips[k], limit) if k < 3 else (palm, palm_limit)
        for a in range(3):
            if row[a] > lim:
                row[a] = lim
                saturated[k] = 1
            elif row[a] < -lim:
                row[a] = -lim
                saturated[k] = 1
