"""The report's servo figures from ctrl/*/state messages: the series and the hold errors."""

from __future__ import annotations

import numpy as np
import pytest

from handarm.deploy.record.report import hold_errors, servo_series
from handarm.servo_emulator import plant

pytestmark = pytest.mark.unit


def state(tick: int, n: int, base: float) -> tuple[int, list[float], list[float]]:
    """A controller state: commands base + tick, encoders one count-sized step behind."""
    q_cmd = [base + tick + j for j in range(n)]
    return tick, q_cmd, [v - 1e-4 for v in q_cmd]


def test_the_series_keeps_the_ticks_every_controller_reported_in_joint_order() -> None:
    servo = {"puma": [state(k, 6, 0.0) for k in (1, 2, 3, 4)],
             "hand_a": [state(k, 6, 100.0) for k in (2, 3, 4, 9)],
             "hand_b": [state(k, 3, 200.0) for k in (1, 3, 4)]}
    ticks, q_cmd, q_meas = servo_series(servo, 2, 8)
    assert ticks.tolist() == [3, 4]
    assert q_cmd.shape == q_meas.shape == (2, 15)
    np.testing.assert_array_equal(q_cmd[0, [0, 5, 6, 11, 12, 14]], [3, 8, 103, 108, 203, 205])
    np.testing.assert_allclose(q_cmd - q_meas, 1e-4)


def test_hold_errors_in_rad_and_counts() -> None:
    res = plant.hand_arm_params().resolution
    q_meas = np.zeros((2, 15))
    q_cmd = q_meas.copy()
    q_cmd[-1] = 3 * res
    q_cmd[-1, 7] = -5 * res[7]
    h = hold_errors(q_cmd, q_meas)
    assert h["joints"][0] == "puma1" and len(h["joints"]) == 15
    np.testing.assert_allclose(h["error_rad"], q_cmd[-1])
    assert h["error_counts"][7] == -5.0 and h["error_counts"][0] == 3.0
    assert h["max_counts"] == {"puma": 3.0, "hand": 5.0}
    assert hold_errors(np.zeros((0, 15)), np.zeros((0, 15))) == {}
    assert servo_series({}, 0, 10)[0].size == 0
