"""animation.gif: its frames (counted), its size bound, and that it draws the robot where the
model puts it (the pixels of a posture's links are dark)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from handarm.kinematics import models
from handarm.kinematics.contact import Plane
from handarm.sim import animation


def frames(path: Path) -> list[np.ndarray]:
    with Image.open(path) as im:
        out = []
        for k in range(im.n_frames):
            im.seek(k)
            out.append(np.asarray(im.convert("RGB"), dtype=float))
        return out


def test_frame_times_play_the_run_then_speed_up() -> None:
    assert len(animation.frame_times(2.0)) == 21  # 10 a second, both ends
    assert len(animation.frame_times(30.0)) == animation.MAX_FRAMES
    assert animation.frame_times(30.0)[-1] == 30.0
    assert len(animation.frame_times(0.0)) == 2


def test_a_planar_run_and_a_hand_arm(tmp_path: Path) -> None:
    planar = models.get("planar4")
    t = np.linspace(0.0, 1.5, 16)
    q = planar.q0 + np.outer(t, [0.2, -0.1, 0.3, 0.1])
    path = np.array([planar.task(qk) for qk in q])
    gif = animation.animate([animation.Motion("planar", planar, t, q, path, Plane())],
                            "test", tmp_path / "planar.gif")
    drawn = frames(gif)
    assert len(drawn) == 16
    assert gif.stat().st_size < animation.MAX_BYTES
    # the robot moves: the first and the last frames differ where it was
    assert np.abs(drawn[0] - drawn[-1]).max() > 100

    hand_arm = models.get("hand-arm")
    t = np.linspace(0.0, 0.4, 5)
    q = np.tile(hand_arm.q0, (5, 1))
    q[:, 0] += np.linspace(0.0, 0.3, 5)  # the Puma's waist turns
    gif = animation.animate([animation.Motion("robot", hand_arm, t, q),
                             animation.Motion("hand", hand_arm, t, q, hand=True,
                                              held_object=True)], "test", tmp_path / "ha.gif")
    drawn = frames(gif)
    assert len(drawn) == 5 and drawn[0].shape == (animation.HEIGHT_IN * animation.DPI,
                                                  2 * animation.WIDTH_IN * animation.DPI, 3)
    dark = (drawn[-1].sum(axis=2) < 3 * 80).sum()  # the links' and the title's pixels
    assert dark > 500
    with pytest.raises(ValueError, match="nothing to animate"):
        animation.animate([], "none", tmp_path / "none.gif")
