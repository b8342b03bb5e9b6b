"""`Hardware.tick` against its plain Python oracle (emulator_reference.py), bit for bit.

A moving task in contact (the fingertips in a plane and around the held object) over a few
thousand ticks, with every rule on the way: interpolation over the set-point period,
missed set-points, a watchdog trip, SAFE_HOLD's deceleration to standstill, reset and a
bumpless restart, an estop, and sensor and controller faults. Every tick the plant state, the
PD command, the controllers' state and the tick's result must have the same bytes.
"""

from __future__ import annotations

import dataclasses
import json
import math
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from emulator_reference import ReferenceHardware
from numba.core.dispatcher import Dispatcher

from handarm import config
from handarm.kinematics import models
from handarm.kinematics.contact import Plane
from handarm.protocol.fault_spec import FaultSpec
from handarm.servo_emulator import controller, hardware, plant, process, sensors, world
from handarm.servo_emulator.emulator_params import EmulatorParams
from handarm.servo_emulator.hardware import JOINTS, Hardware, TickResult

TICKS = 4000
# tick -> faults injected before it
FAULTS = {
    2600: [FaultSpec(kind="controller", action="encoder_glitch", controller="puma",
                     magnitude=0.01, count=3)],
    2700: [FaultSpec(kind="controller", action="freeze", controller="hand_a",
                     duration_s=0.005)],
    2800: [FaultSpec(kind="sensor", action="spike", sensor="tip1", magnitude=5.0),
           FaultSpec(kind="sensor", action="noise", sensor="palm", magnitude=3.0,
                     duration_s=0.05, seed=4)],
    2900: [FaultSpec(kind="sensor", action="frozen", sensor="tip3", count=10),
           FaultSpec(kind="controller", action="freeze", controller="puma", probability=0.5,
                     count=6, seed=2)],
    3000: [FaultSpec(kind="sensor", action="nan", sensor="all", count=2),
           FaultSpec(kind="sensor", action="saturation", sensor="tip2", count=3)],
}
SILENT = 1200  # the Puma gets no set-point from here for its watchdog and 30 ticks
ESTOP_HAND_B = 1800
Machine = Hardware | ReferenceHardware


def touching_plane() -> Plane:
    """A plane 2 mm into the first fingertip at the start posture, with damping."""
    model = models.get("hand-arm")
    data = model.make_data()
    model.kinematics(model.q0, data)
    x = float(data.tips[0, 0, 3])
    return Plane(point=(x - 0.002, 0.0, 0.0), normal=(-1.0, 0.0, 0.0), stiffness=1e4,
                 damping=5.0)


class Driver:
    """Set-points of a sway about each controller's held position (once per set-point period;
    a bumpless first one in READY) and the scenario's commands, for any number of hardwares."""

    def __init__(self, period_ticks: int, watchdog_ticks: int) -> None:
        self.period = period_ticks
        self.silent = range(SILENT, SILENT + watchdog_ticks + 30)
        self.seq = 0
        self.origin: dict[str, np.ndarray] = {}
        self.started: dict[str, int] = {}
        self.amplitude = {c: (0.01 if c == "puma" else 0.08)
                          * np.linspace(1.0, 0.5, len(JOINTS[c])) for c in JOINTS}
        self.omega = {c: 2.0 * math.pi * (0.7 if c == "puma" else 1.5) for c in JOINTS}

    def setpoints(self, k: int, hold: dict[str, np.ndarray], modes: dict[str, str]
                  ) -> dict[str, dict[str, Any]]:
        """The set-points to send before tick k, from each controller's held position and mode."""
        out: dict[str, dict[str, Any]] = {}
        if k % self.period:
            return out
        self.seq += 1
        for c in JOINTS:
            a, w = self.amplitude[c], self.omega[c]
            if modes[c] == "READY":
                self.origin[c], self.started[c] = hold[c].copy(), k
                q, qdot = hold[c].copy(), np.zeros(len(a))
            elif modes[c] == "RUNNING" and not (c == "puma" and k in self.silent):
                t = (k - self.started[c]) * 1e-3
                q = self.origin[c] + a * (1.0 - math.cos(w * t))
                qdot = a * w * math.sin(w * t)
            else:
                continue
            out[c] = {"sender": "servo_comm", "epoch": 1, "seq": self.seq, "q": q,
                      "qdot": qdot, "origin_ns": 0}
        return out

    @staticmethod
    def commands(k: int, standstill: dict[str, bool], modes: dict[str, str]
                 ) -> list[tuple[str, str]]:
        out = [(c, "reset") for c in JOINTS if modes[c] == "SAFE_HOLD" and standstill[c]]
        if k == ESTOP_HAND_B:
            out.append(("hand_b", "estop"))
        return out


def bits(*arrays: np.ndarray) -> bytes:
    return b"".join(np.ascontiguousarray(a).tobytes() for a in arrays)


def result_bits(r: TickResult) -> tuple:
    reading = None if r.reading is None else (
        bits(r.reading.tips, r.reading.palm, r.reading.saturated), r.reading.sample)
    return r.tick, bits(r.tips, r.palm), reading


def controller_view(hw: Machine) -> list:
    out = []
    for c in hw.controllers.values():
        k = c.counters
        out.append((c.mode, c.fault, c.tick_count, bool(c.standstill), c.last_seq,
                     c.last_setpoint_tick, c.fault_tick, c.take_changed(),
                     bits(c.q_cmd, c.qdot_cmd, c.hold_q),
                     (k.received, k.applied, k.rejected_stale, k.rejected_invalid,
                      k.rejected_limits, k.rejected_mode, k.missed_periods)))
    return out


def run(params: EmulatorParams, *machines: Machine) -> Iterator[tuple[int, list[TickResult]]]:
    """The scenario's TICKS ticks on every machine, the same calls on each (the last one's
    state drives it: modes, standstill, held positions); yields each tick's results. Every
    call must get the same answer from every machine."""
    drive = Driver(round(params.setpoint_period_s / params.tick_s),
                   round(params.watchdog_s / params.tick_s))
    lead = machines[-1]
    for k in range(TICKS):
        for spec in FAULTS.get(k, []):
            assert len({m.inject(spec) for m in machines}) == 1
        modes = {c: x.mode for c, x in lead.controllers.items()}
        standstill = {c: x.standstill for c, x in lead.controllers.items()}
        for c, name in drive.commands(k, standstill, modes):
            assert len({m.command(c, name, "servo_comm", 1) for m in machines}) == 1
        hold = {c: x.hold_q.copy() for c, x in lead.controllers.items()}
        for c, sp in drive.setpoints(k, hold, modes).items():
            assert len({m.setpoint(c, sp, 0) for m in machines}) == 1, (k, c)
        yield k, [m.tick() for m in machines]


@pytest.mark.parametrize("period_s, watchdog_s", [(0.001, 0.02), (0.028, 0.1)])
def test_the_compiled_tick_gives_the_reference_bits(period_s: float, watchdog_s: float) -> None:
    params = EmulatorParams(setpoint_period_s=period_s, watchdog_s=watchdog_s,
                            setpoint_max_age_s=0.0)
    hw, ref = Hardware(params, touching_plane()), ReferenceHardware(params, touching_plane())
    seen = {"SAFE_HOLD": 0, "standstill": 0, "touch": 0, "reset": 0, "applied": 0}  # ticks
    for k, (got, want) in run(params, hw, ref):
        assert result_bits(got) == result_bits(want), k
        assert bits(hw.state.x, hw._q_cmd) == bits(ref.state.x, ref._q_cmd), k
        assert controller_view(hw) == controller_view(ref), k
        assert [hw.frozen(c) for c in JOINTS] == [ref.frozen(c) for c in JOINTS]
        ctrls = ref.controllers.values()
        seen["SAFE_HOLD"] += any(c.mode == "SAFE_HOLD" for c in ctrls)
        seen["standstill"] += any(c.mode == "SAFE_HOLD" and c.standstill for c in ctrls)
        seen["touch"] += bool(np.abs(want.tips).max() > 0.1)
    k = ref.controllers["puma"].counters
    # the scenario did what it is for
    assert k.applied > TICKS / round(period_s / params.tick_s) * 0.8
    assert sum(c.counters.applied for c in ref.controllers.values()) > 3 * k.applied * 0.9
    assert seen["SAFE_HOLD"] > 100 and seen["standstill"] > 0
    assert all(c.fault == "none" for c in ref.controllers.values())  # reset after each trip
    assert k.missed_periods > 0 and seen["touch"] > TICKS * 0.9


def compiled() -> dict[str, int]:
    """The number of compiled signatures of every kernel of the emulated hardware."""
    out = {}
    for module in (controller, plant, world, sensors, hardware):
        for name, f in vars(module).items():
            if isinstance(f, Dispatcher):
                out[f"{module.__name__}.{name}"] = len(f.signatures)
    return out


def compiled_in_the_scenario() -> dict[str, int]:
    """The kernels' signatures compiled by the scenario after `process.warm_up` (with the
    default configuration but the set-points' age check), in this process."""
    cfg = config.load()
    process.warm_up(cfg)
    before = compiled()
    params = dataclasses.replace(cfg.emulator, setpoint_max_age_s=0.0)
    for _ in run(params, Hardware(params, touching_plane())):
        pass
    return {name: n - before.get(name, 0) for name, n in compiled().items()
            if n != before.get(name, 0)}


def test_the_warm_up_compiles_every_kernel_the_loop_calls() -> None:
    """A kernel first called in the live loop would stall it: after `process.warm_up`, the
    scenario (set-points, commands, faults, resets: the test above) compiles nothing more. In
    a process of its own (this one has compiled them all)."""
    code = ("import json, test_hardware_tick as t; "
            "print(json.dumps(t.compiled_in_the_scenario()))")
    out = subprocess.run([sys.executable, "-c", code], cwd=Path(__file__).parent,
                         capture_output=True, text=True, timeout=600)
    assert out.returncode == 0, out.stderr
    assert json.loads(out.stdout.splitlines()[-1]) == {}
