"""The report's simulations reproduced: the acceptance numbers of each scenario."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from handarm import config
from handarm.kinematics import models
from handarm.sim.experiment import run_scenario

CHATTER_MAX = 0.01


@pytest.fixture(scope="module")
def results(tmp_path_factory: pytest.TempPathFactory) -> dict[str, tuple[dict[str, Any], Path]]:
    cfg = config.load()
    out = {}
    for name in ("planar-line", "planar-force", "puma-finger-line", "hand-object"):
        path = tmp_path_factory.mktemp(name)
        out[name] = (run_scenario(name, cfg, path), path)
    return out


def travel_before(csv: Path, model_name: str, t_end: float) -> float:
    """Largest |q - q(0)| of the arm joints up to t_end, read back from the run's CSV."""
    data = np.genfromtxt(csv, delimiter=",", names=True)
    model = models.get(model_name)
    cols = [f"q_{model.joint_names[j]}" for j in model.arm]
    early = data["t"] < t_end
    return float(max(np.max(np.abs(data[c][early] - data[c][0])) for c in cols))


def test_outputs_are_written(results) -> None:
    for name, (metrics, path) in results.items():
        on_disk = json.loads((path / "metrics.json").read_text())
        assert on_disk == metrics and on_disk["scenario"] == name
        for f in metrics["files"]:
            assert (path / f).stat().st_size > 1000
        assert any(f.endswith(".png") for f in metrics["files"])


def test_planar_line_reproduces_figs_6_to_8(results) -> None:
    metrics, path = results["planar-line"]
    basic, modified = metrics["runs"]["basic"], metrics["runs"]["modified"]
    for run in (basic, modified):
        assert run["max_tracking_error_m"] < 2e-3
        assert run["chatter_fraction"] < CHATTER_MAX
        assert run["max_joint_limit_violation_rad"] == 0.0
    # Basic scheme: every joint moves from the start.
    assert basic["arm_start_time_s"] <= 0.2
    assert min(basic["joint_travel_rad"]) > 1e-3
    # Modified: the arm is still until eq. 20 fails (the latch), then it moves.
    latch = modified["latch_time_s"]
    assert latch is not None and 0.5 < latch < 4.0
    assert modified["arm_start_time_s"] >= latch
    assert travel_before(path / "modified.csv", "planar4", latch) < 1e-6
    arm = models.get("planar4").arm
    assert min(modified["joint_travel_rad"][j] for j in arm) > 1e-2
    assert max(abs(v) for v in modified["finger_final_offset_rad"]) < 0.01


def test_planar_force_reproduces_figs_9_and_10(results) -> None:
    metrics, _ = results["planar-force"]
    run = metrics["runs"]["modified"]
    assert run["contact_time_s"] is not None
    assert run["final_force_error_N"] <= 0.02 * run["desired_force_N"]
    assert run["desired_force_N"] == pytest.approx(10.0)
    assert max(abs(v) for v in run["finger_final_offset_rad"]) < 0.01
    assert run["max_joint_limit_violation_rad"] == 0.0
    assert run["K_F"] > 0 and run["contact_stiffness_N_per_m"] > 0
    # The finger starts the motion; the arm follows only after the latch.
    assert run["latch_time_s"] is not None
    assert run["arm_start_time_s"] >= run["latch_time_s"] > 0.0
    assert run["contact_time_s"] > run["arm_start_time_s"]
    for r in metrics["runs"].values():
        assert r["chatter_fraction"] < CHATTER_MAX


def test_puma_finger_line_reproduces_figs_11_to_13(results) -> None:
    metrics, path = results["puma-finger-line"]
    run = metrics["runs"]["modified"]
    assert run["max_tracking_error_m"] < 2e-3
    assert run["latch_time_s"] is not None and run["latch_time_s"] > 0.3
    assert travel_before(path / "modified.csv", "puma-finger", run["latch_time_s"]) < 1e-6
    assert max(abs(v) for v in run["finger_final_offset_rad"]) < 0.01
    for r in metrics["runs"].values():
        assert r["chatter_fraction"] < CHATTER_MAX
        assert r["max_tracking_error_m"] < 2e-3


def test_hand_object_cases_of_section_4_6(results) -> None:
    metrics, _ = results["hand-object"]
    model = models.get("hand-arm")
    runs = metrics["runs"]

    def travel(run: dict, idx: np.ndarray) -> float:
        return max(run["joint_travel_rad"][j] for j in idx)

    c1, c2 = runs["case1"], runs["case2"]
    assert travel(c1, model.arm) < 1e-12 < 1e-3 < travel(c1, model.finger)
    assert travel(c2, model.finger) < 1e-12 < 1e-3 < travel(c2, model.arm)
    for c in (c1, c2):
        assert c["object_pose_error"]["position_m"] < 1e-3
        assert max(c["max_fingertip_distance_change_m"]) < 1e-3
    # Case 3: the grasp triangle cannot change under P_P; it can under P_H.
    requested = config.HandObject().distance_change_m
    assert runs["case3"]["final_distance_error_m"][0] == pytest.approx(requested[0], rel=1e-6)
    assert max(runs["case3-hand"]["final_distance_error_m"]) < 1e-4
    assert runs["case3-hand"]["object_pose_error"]["position_m"] < 1e-3
