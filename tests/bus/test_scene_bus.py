"""The robot drawn in a launched system's recording (issue 23): the scene's channels against
Foxglove's published JSON schemas, its transforms against the kinematics model's forward
kinematics at the states they were made from, its rate; one real launch for all (the
Puma + finger line, shortened as in test_launch.py)."""

from __future__ import annotations

import json
import subprocess
import sys
from collections import Counter
from pathlib import Path
from typing import Any

import jsonschema
import numpy as np
import pytest
from PIL import Image
from test_launch import CI, LAUNCH, TIMEOUT_S

from handarm.deploy.record import reader, scene
from handarm.kinematics import models
from handarm.sim import animation

DURATION_S, HOLD_S = 2.0, 0.5


@pytest.fixture(scope="module")
def run(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, dict[str, Any]]:
    out = tmp_path_factory.mktemp("scene") / "run"
    proc = subprocess.run([*LAUNCH, "--scenario", "puma-finger-line", "--out", str(out),
                           "--json", *CI,
                           "--set", f"scenarios.puma_finger_line.duration_s={DURATION_S}",
                           "--set", f"scenarios.puma_finger_line.hold_s={HOLD_S}"],
                          capture_output=True, text=True, timeout=TIMEOUT_S)
    assert proc.returncode == 0, proc.stderr[-3000:]
    return out, json.loads(proc.stdout)


def quaternion_matrix(r: dict[str, float]) -> np.ndarray:
    x, y, z, w = r["x"], r["y"], r["z"], r["w"]
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                     [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                     [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])


def world_frames(transforms: list[dict[str, Any]]) -> dict[str, np.ndarray]:
    """Every frame of one FrameTransforms message in `world`, composed down its tree."""
    local = {}
    for t in transforms:
        T = np.eye(4)
        T[:3, :3] = quaternion_matrix(t["rotation"])
        T[:3, 3] = [t["translation"][a] for a in "xyz"]
        local[t["child_frame_id"]] = (t["parent_frame_id"], T)
    out: dict[str, np.ndarray] = {"world": np.eye(4)}

    def resolve(name: str) -> np.ndarray:
        if name not in out:
            parent, T = local[name]
            out[name] = resolve(parent) @ T
        return out[name]

    for name in local:
        resolve(name)
    return out


def test_the_scene_validates_and_reproduces_the_forward_kinematics(
        run: tuple[Path, dict[str, Any]]) -> None:
    out, _ = run
    path = out / "recording.mcap"
    states = {m["seq"]: np.asarray(m["q"]) for topic, _, m in reader.messages(path)
              if topic.endswith("/sys/state")}
    schemas = {name: json.loads(scene.json_schema(name)) for name in set(
        scene.CHANNELS.values())}
    validators = {name: jsonschema.validators.validator_for(s)(s) for name, s in schemas.items()}
    counts: Counter[str] = Counter()
    transforms: list[tuple[int, int, dict[str, Any]]] = []
    paths: list[list[dict[str, float]]] = []
    for topic, log_ns, seq, m in reader.scene_messages(path):
        channel = topic.rsplit("/", 1)[1]
        validators[scene.CHANNELS[channel]].validate(m)
        counts[channel] += 1
        if channel == scene.TRANSFORMS:
            transforms.append((log_ns, seq, m))
        elif channel == scene.TASK:
            paths += [line["points"] for line in m["entities"][0]["lines"]]
    stats = reader.stats(path)["scene"]
    assert counts == {topic.rsplit("/", 1)[1]: c["messages"]
                      for topic, c in stats["channels"].items()}
    # the viewing rate: 30 Hz of the states' send times, within a tenth over the run
    span_s = (transforms[-1][0] - transforms[0][0]) * 1e-9
    assert span_s > DURATION_S
    assert abs((len(transforms) - 1) / span_s - scene.RATE_HZ) < 0.1 * scene.RATE_HZ
    assert counts[scene.ROBOT] >= int(span_s)  # the static entities once a second
    assert counts[scene.CONTACT] == counts[scene.TASK] == len(transforms)
    # every 10th transforms message: the model's frames at the state of the same seq
    model = models.get("hand-arm")
    data = model.make_data()
    checked, moved = 0, 0.0
    first_tip = None
    for _, seq, m in transforms[::10]:
        q = states[seq]
        model.kinematics(q, data)
        frames = world_frames(m["transforms"])
        for j, name in enumerate(model.joint_names):
            assert np.abs(frames[name][:3, 3] - data.frames[j][:3, 3]).max() < 1e-6, name
            assert np.abs(frames[name][:3, :3] - data.frames[j][:3, :3]).max() < 1e-6, name
        for k in range(3):
            assert np.abs(frames[f"tip{k + 1}"] - data.tips[k]).max() < 1e-6
        if first_tip is None:
            first_tip = data.tips[0, :3, 3].copy()
        moved = max(moved, float(np.linalg.norm(data.tips[0, :3, 3] - first_tip)))
        checked += 1
    assert checked >= 6
    # the fingertip moved along the task's line (0.15 m by default) while the scene drew it
    assert moved > 0.1
    assert "object" not in frames  # this scenario holds no object
    # the desired path: the task's line from where it started, 0.15 m along +y
    start, end = (np.array([p[a] for a in "xyz"]) for p in paths[-1])
    assert np.allclose(end - start, [0.0, 0.15, 0.0], atol=1e-12)
    assert np.abs(start - first_tip).max() < 2e-3  # the fingertip's start, as measured


def test_the_launch_animates_its_run_and_the_report_from_the_recording_alone(
        run: tuple[Path, dict[str, Any]]) -> None:
    out, summary = run
    gif = out / "animation.gif"
    assert "animation.gif" in summary["files"]
    with Image.open(gif) as im:
        count, size = im.n_frames, im.size
        assert im.info["duration"] == 1000 // animation.FPS
    # the task (2.5 s) at 10 frames a second, give or take the stop's margins
    assert round((DURATION_S + HOLD_S) * animation.FPS) <= count <= animation.MAX_FRAMES
    assert size == (2 * animation.WIDTH_IN * animation.DPI, animation.HEIGHT_IN * animation.DPI)
    assert gif.stat().st_size < animation.MAX_BYTES
    first = gif.read_bytes()
    gif.unlink()
    again = subprocess.run([sys.executable, "-m", "handarm.cli", "report", str(out)],
                           capture_output=True, text=True, timeout=TIMEOUT_S)
    assert again.returncode == 0, again.stderr
    assert gif.read_bytes() == first  # the same frames from the recording alone
