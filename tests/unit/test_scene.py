"""The recording's 3D scene without a bus: the numba-free geometry against the kinematics
model, the scene's messages against Foxglove's published JSON schemas, its rate."""

from __future__ import annotations

import functools
import json
import math
import subprocess
import sys

import jsonschema
import numpy as np
import pytest
from rotation_reference import rodrigues

from handarm import config
from handarm.deploy.record import geometry, scene
from handarm.kinematics import models
from handarm.kinematics.models.salisbury import PALM_OFFSET
from handarm.kinematics.rotations import rotvec_from_matrix
from handarm.supervisor.task import Task, to_toml


def test_the_geometry_file_is_the_models() -> None:
    """hand_arm.json is what its generator writes from the kinematics model, exactly."""
    stored = json.loads(geometry.PATH.read_text(encoding="utf-8"))
    assert stored == geometry.describe(models.get("hand-arm"), PALM_OFFSET)
    made = subprocess.run([sys.executable, "-m", "handarm.deploy.record.geometry"],
                          capture_output=True, text=True, check=True).stdout
    assert made == geometry.PATH.read_text(encoding="utf-8")


def test_numpy_forward_kinematics_is_the_models() -> None:
    model, g = models.get("hand-arm"), geometry.hand_arm()
    data = model.make_data()
    rng = np.random.default_rng(7)
    for _ in range(200):
        q = rng.uniform(model.qlim[0], model.qlim[1])
        model.kinematics(q, data)
        frames, tips = geometry.forward(g, q)
        assert np.abs(frames - data.frames).max() < 1e-12
        assert np.abs(tips - data.tips).max() < 1e-12
    with pytest.raises(ValueError, match=r"q has shape \(9,\), expected \(15,\)"):
        geometry.forward(g, np.zeros(9))


@pytest.mark.parametrize("angle", [0.0, 1e-9, 0.7, math.pi / 2, math.pi - 1e-7, math.pi])
def test_quaternion_of_a_rotation(angle: float) -> None:
    """Every branch of Shepperd's method: the quaternion rotates as the matrix does."""
    for axis in ([1, 0, 0], [0, 1, 0], [0, 0, 1], [1, -2, 0.5]):
        u = np.asarray(axis, dtype=float) / np.linalg.norm(axis)
        R = rodrigues(u * angle)
        x, y, z, w = scene.quaternion(R)
        assert w >= 0 and abs(x * x + y * y + z * z + w * w - 1) < 1e-12
        v = np.array([x, y, z])
        R_q = (w * w - v @ v) * np.eye(3) + 2 * np.outer(v, v) + 2 * w * np.array(
            [[0, -z, y], [z, 0, -x], [-y, x, 0]])
        assert np.abs(R_q - R).max() < 1e-12


@functools.cache
def validator(name: str) -> jsonschema.protocols.Validator:
    schema = json.loads(scene.json_schema(name))
    cls = jsonschema.validators.validator_for(schema)
    cls.check_schema(schema)  # the vendored file is a valid JSON Schema
    return cls(schema)


def validate(name: str, message: dict) -> None:
    validator(name).validate(message)


def feed(s: scene.Scene, tasks: list[Task], states: int = 250, q: np.ndarray | None = None,
         forces: list[float] | None = None) -> list[scene.SceneMessage]:
    """Tasks commanded, the solver running the last, forces, then `states` states at 250 Hz."""
    g = s.g
    q = g.q0 if q is None else q
    for task in tasks:
        s.command("task", to_toml(task))
    s.diag(tasks[-1].name if tasks else "hold", [0.7, -0.15, 0.65])
    s.forces(forces or [0.0] * 9)
    out = []
    for k in range(states):
        out += s.state(q, 10**9 + 4_000_000 * k, 2 * 10**18 + 4_000_000 * k, 100 + k)
    return out


def test_scene_messages_validate_against_the_published_schemas() -> None:
    s = scene.from_config(config.load(None, ["emulator.held_object=true"]))
    assert s is not None
    line = Task(name="a-line", kind="line", length_m=0.1, duration_s=1.0)
    push = Task(name="push", kind="force", force_N=5.0, normal=(-1.0, 0.0, 0.0))
    out = feed(s, [push, line], forces=[-4.0, 0.0, 0.0, 0.0, 0.5, 0.0, 0.0, 0.0, 0.05])
    by_channel: dict[str, list[dict]] = {}
    for m in out:
        by_channel.setdefault(m.channel, []).append(json.loads(m.data))
    assert set(by_channel) == set(scene.CHANNELS)
    for channel, messages in by_channel.items():
        for message in messages:
            validate(scene.CHANNELS[channel], message)
    frames = {t["child_frame_id"] for t in by_channel[scene.TRANSFORMS][0]["transforms"]}
    assert frames == {*models.get("hand-arm").joint_names, "palm", "tip1", "tip2", "tip3",
                      "object"}
    robot = {e["id"] for e in by_channel[scene.ROBOT][0]["entities"]}
    assert {"surface", "palm", "base", "fingertip/tip1", "link/puma2", "link/f3_flex2"} <= robot
    contact = {e["id"]: e for e in by_channel[scene.CONTACT][0]["entities"]}
    assert len(contact["force/measured"]["arrows"]) == 2  # 4 N and 0.5 N: not 0.05 N
    assert contact["force/measured"]["arrows"][0]["shaft_length"] + contact["force/measured"][
        "arrows"][0]["head_length"] == pytest.approx(4.0 * scene.FORCE_M_PER_N)
    assert len(contact["object"]["cubes"]) == 1
    desired = by_channel[scene.TASK][0]["entities"][0]
    start, end = desired["lines"][0]["points"]
    assert end["y"] - start["y"] == pytest.approx(0.1) and end["x"] == start["x"]
    # a force task: its desired force as an arrow, 5 N along the normal
    s2 = scene.from_config(config.Config())
    assert s2 is not None
    desired = json.loads(feed(s2, [push], states=1)[-1].data)["entities"][0]
    (a,) = desired["arrows"]
    assert a["shaft_length"] + a["head_length"] == pytest.approx(5.0 * scene.FORCE_M_PER_N)
    assert desired["lines"] == []


def test_transforms_are_the_local_frames_at_the_state() -> None:
    s = scene.from_config(config.Config())
    assert s is not None
    rng = np.random.default_rng(3)
    model = models.get("hand-arm")
    q = rng.uniform(model.qlim[0], model.qlim[1])
    tf = json.loads(feed(s, [], states=1, q=q)[0].data)["transforms"]
    local = geometry.local_transforms(s.g, q)
    for j, t in enumerate(tf[:model.n]):
        assert t["parent_frame_id"] == ("world" if j == 0 else model.joint_names[
            model.parent[j]])
        p = t["translation"]
        r = t["rotation"]
        assert np.allclose([p["x"], p["y"], p["z"]], local[j][:3, 3], atol=1e-15)
        angle = 2 * math.atan2(math.hypot(r["x"], r["y"], r["z"]), r["w"])
        rv = np.zeros(3)
        rotvec_from_matrix(np.ascontiguousarray(local[j][:3, :3]), rv)
        assert abs(angle - np.linalg.norm(rv)) < 1e-9


def test_the_scene_rate_is_decimated_from_the_states() -> None:
    """250 Hz states for 4 s at 30 Hz: 120 transforms, the static entities once a second; a
    pause in the states restarts the grid rather than catching up."""
    s = scene.Scene(geometry.hand_arm(), None, False, 30.0)
    out = feed(s, [], states=1000)
    assert sum(m.channel == scene.TRANSFORMS for m in out) == 120
    assert sum(m.channel == scene.ROBOT for m in out) == 4
    assert all(m.seq >= 100 for m in out)
    after = s.state(s.g.q0, 10**9 + 60 * 10**9, 0, 1)  # a minute later
    assert after[0].channel == scene.TRANSFORMS
    assert s.state(s.g.q0, 10**9 + 60 * 10**9 + 4_000_000, 0, 2) == []


def test_no_scene_at_rate_zero_and_bad_rates() -> None:
    assert scene.from_config(config.load(None, ["record.scene_hz=0"])) is None
    with pytest.raises(config.ConfigError, match="scene_hz must be 0"):
        config.load(None, ["record.scene_hz=0.5"])
    with pytest.raises(ValueError, match="rate must be > 0"):
        scene.Scene(geometry.hand_arm(), None, False, 0.0)
