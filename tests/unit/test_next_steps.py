"""Sec. 7's three next steps against the report's scheme (issue 22): the acceptance numbers of
the dynamic-alpha, wrist-in-hand and lambda-matrix scenarios."""

from __future__ import annotations

import itertools
import json
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from handarm import config
from handarm.kinematics import models
from handarm.kinematics.rotations import matrix_from_rotvec
from handarm.sim.experiment import run_scenario
from handarm.sim.scenarios import pose_motion
from handarm.sim.sim_cli import comparison

CHATTER_MAX = 0.01
OVERRIDES = {  # wrist-in-hand: the motions the acceptance needs, not the whole series
    "wrist-in-hand": ["scenarios.wrist_in_hand.translations_m=[0.02, 0.05]",
                      "scenarios.wrist_in_hand.rotations_deg=[5.0]"],
}


@pytest.fixture(scope="module")
def results(tmp_path_factory: pytest.TempPathFactory) -> dict[str, tuple[dict[str, Any], Path]]:
    out = {}
    for name in ("dynamic-alpha", "wrist-in-hand", "lambda-matrix"):
        path = tmp_path_factory.mktemp(name)
        out[name] = (run_scenario(name, config.load(overrides=OVERRIDES.get(name, [])), path),
                     path)
    return out


def test_outputs_and_comparisons_are_written(results) -> None:
    for name, (metrics, path) in results.items():
        assert json.loads((path / "metrics.json").read_text()) == metrics
        assert metrics["scenario"] == name
        assert metrics["comparison"]["rows"]
        pngs = [f for f in metrics["files"] if f.endswith(".png")]
        assert pngs and all((path / f).stat().st_size > 10_000 for f in pngs)
    text = comparison(results["wrist-in-hand"][0]["comparison"])
    assert "max tracking error mm" in text and "joints 1 3 travel rad" in text
    assert "wrist-in-hand: largest motions done with joints 1-3 still: translation t50mm" in text


def test_dynamic_alpha_keeps_every_joint_within_its_limits_where_eq_20_does_not(results):
    runs = results["dynamic-alpha"][0]["runs"]
    report, dynamic = runs["report"], runs["dynamic"]
    # The report's rule: the finger at its velocity limit (the whole step scaled), the arm
    # then started far beyond its acceleration limit.
    assert report["peak_velocity_ratio"] == pytest.approx(1.0, abs=1e-9)
    assert report["steps_velocity_scaled"] > 50
    assert report["peak_acceleration_ratio"] > 5.0
    assert report["steps_over_acceleration_limit"] > 0
    # The dynamic rule: within both limits at every step, the handover earlier, no chatter.
    assert dynamic["peak_velocity_ratio"] < 0.9 and dynamic["steps_velocity_scaled"] == 0
    assert dynamic["peak_acceleration_ratio"] < 1.0
    assert dynamic["steps_over_acceleration_limit"] == 0
    assert dynamic["latch_time_s"] < report["latch_time_s"]
    assert dynamic["max_tracking_error_m"] < 0.5 * report["max_tracking_error_m"]
    for run in (report, dynamic):
        assert run["chatter_fraction"] < CHATTER_MAX
        assert run["final_tracking_error_m"] < 1e-4


def test_wrist_in_hand_does_with_joints_1_to_3_still_what_the_standard_partition_cannot(results):
    table = results["wrist-in-hand"][0]["comparison"]
    rows = {(r["partition"], r["motion"]): r for r in table["rows"]}
    wrist, standard = rows["wrist-in-hand", "t50mm"], rows["standard", "t50mm"]
    assert wrist["done"] and wrist["joints_1_3_still"] and wrist["joints_1_3_travel_rad"] == 0.0
    assert wrist["puma_travel_rad"] > 0.3  # the wrist did it
    assert standard["done"] and standard["joints_1_3_travel_rad"] > 0.05
    assert table["largest_with_joints_1_3_still"]["wrist-in-hand"]["translation"] == "t50mm"
    assert table["largest_with_joints_1_3_still"]["standard"]["translation"] == "t20mm"
    for r in table["rows"]:  # every motion is done, with or without the arm
        assert r["done"] and r["max_tracking_error_m"] < 5e-3


def test_lambda_matrix_converges_at_least_twice_as_fast_at_the_same_step_bound(results):
    metrics = results["lambda-matrix"][0]
    runs = metrics["runs"]
    rows = {(r["case"], r["lambda_matrix"]): r for r in metrics["comparison"]["rows"]}
    for case in ("position-step", "orientation-step", "pose-step"):
        scalar = rows[case, "scalar"]["convergence_time_s"]
        for matrix in ("diagonal", "full"):
            assert rows[case, matrix]["convergence_time_s"] <= 0.5 * scalar
            assert rows[case, matrix]["chatter_fraction"] < CHATTER_MAX
        assert rows[case, "full"]["speed_up"] > 10.0
    # Along the pose line and the hand-object task the scalar gain lags, the full matrix not.
    for case, lag in (("pose-line", 1e-3), ("hand-object", 4e-4)):
        assert runs[f"{case}.scalar"]["max_tracking_error_m"] > lag
        assert runs[f"{case}.full"]["max_tracking_error_m"] < 0.01 * lag
    assert runs["pose-line.scalar"]["max_orientation_error_rad"] > 0.01
    assert runs["pose-line.full"]["max_orientation_error_rad"] < 1e-4


def test_a_turn_of_the_grasped_object_is_about_a_fixed_axis_without_wrapping() -> None:
    """The object's rotation vector at q0 has |w| = pi: the reference turns it by composition
    (R(t) = Rot(s(t) theta a) R0), every sample a small step from the last, the last one
    theta from the first about a."""
    m = models.get("hand-arm")
    x0 = m.task(m.q0)
    assert np.linalg.norm(x0[3:6]) == pytest.approx(np.pi)
    rotation = np.radians(20.0) * np.array([1.0, 0.0, 0.0])
    reference = pose_motion(m, x0, np.zeros(m.m), rotation, 1.0)
    xs = [reference(t).x for t in np.linspace(0.0, 1.0, 101)]
    steps = [np.linalg.norm(m.task_error(b, a)[3:6]) for a, b in itertools.pairwise(xs)]
    assert max(steps) < 0.01  # a quintic's largest step of 0.35 rad in 100: 6.5 mrad
    turned = matrix_from_rotvec(xs[-1][3:6]) @ matrix_from_rotvec(x0[3:6]).T
    np.testing.assert_allclose(turned, matrix_from_rotvec(rotation), atol=1e-12)
    np.testing.assert_allclose(xs[-1][:3], x0[:3])
    np.testing.assert_allclose(xs[-1][6:], x0[6:])
