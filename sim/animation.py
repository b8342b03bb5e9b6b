"""animation.gif: the robot moving, in the report's style (its figures of the planar arm's
postures: the links as lines, the arm solid, the finger dashed, earlier postures left faint).

One panel a `Motion`: a model's joint trajectory, the desired path of its task point and the
contact surface, if any. A planar model is drawn in its plane; any other in 3D (the whole
robot, or with `hand` the hand: a view around where the fingertips go in the run).
The animation plays the run at its own speed for up to `MAX_FRAMES / FPS` seconds and faster
beyond, so that a GIF stays small enough for a README (`MAX_BYTES`, tests/unit/test_animation.py).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
from matplotlib.animation import FuncAnimation, PillowWriter
from mpl_toolkits.mplot3d.art3d import Poly3DCollection

from handarm.kinematics.contact import Plane
from handarm.kinematics.models import Model

FPS = 10
MAX_FRAMES = 60  # at most 6 s of GIF
MAX_BYTES = 2_000_000
GHOSTS = 6  # faint postures left behind along the run
WIDTH_IN, HEIGHT_IN, DPI = 4.4, 4.0, 80  # one panel: 352 x 320 pixels
ARM = {"color": "0.15", "linestyle": "-", "linewidth": 2.4}
FINGER = {"color": "C1", "linestyle": "--", "linewidth": 1.6}
HAND_MARGIN_M = 0.02  # the hand's view: beyond the fingers' and the palm's reach


@dataclass(frozen=True)
class Motion:
    """One panel: `q` (k x model.n) at times `t` (k, s from the run's start)."""

    label: str
    model: Model
    t: np.ndarray
    q: np.ndarray
    path: np.ndarray | None = None  # (k', 2 or 3): the desired path of the task point
    plane: Plane | None = None
    hand: bool = False  # the view: the fingertips' reach over the run, not the whole robot
    held_object: bool = False  # three fingertips hold an object: its grasp triangle drawn


def frame_times(duration: float) -> np.ndarray:
    """The times drawn: FPS a second of the run, at most MAX_FRAMES (then evenly spread)."""
    count = int(min(MAX_FRAMES, max(2, round(duration * FPS) + 1)))
    return np.linspace(0.0, duration, count)


def chains(model: Model, q: np.ndarray) -> tuple[np.ndarray, list[np.ndarray], np.ndarray]:
    """(arm polyline (a x 3), finger polylines, fingertips (K x 3)) at q: each chain through
    its joints' axis origins and frame origins; the arm's goes on from its last frame to
    each finger's base and back (the palm)."""
    data = model.make_data()
    model.kinematics(np.asarray(q, dtype=float), data)

    def through(joints: np.ndarray) -> list[np.ndarray]:
        return [p for j in joints for p in (data.axes[j][:3, 3], data.frames[j][:3, 3])]

    arm = through(model.arm)
    if arm and len(model.finger):
        flange = arm[-1]
        arm += [p for f in model.fingers for p in (data.axes[f[0]][:3, 3], flange)]
    fingers = [np.array(through(f)) for f in model.fingers]
    return np.array(arm).reshape(-1, 3), fingers, data.tips[:, :3, 3].copy()


def _at(motion: Motion, t: float) -> np.ndarray:
    """The posture at time t: the last sample at or before it."""
    i = int(np.searchsorted(motion.t, t, side="right")) - 1
    return motion.q[max(i, 0)]


class _Panel:
    """One motion's axes and artists, updated frame by frame."""

    def __init__(self, fig: plt.Figure, index: int, count: int, motion: Motion) -> None:
        self.motion = motion
        self.planar = len(motion.model.layout.position) == 2
        self.dims = 2 if self.planar else 3
        kwargs = {} if self.planar else {"projection": "3d"}
        self.ax = fig.add_subplot(1, count, index + 1, **kwargs)
        self.ax.set_title(motion.label, fontsize=9)
        postures = [chains(motion.model, q) for q in motion.q[:: max(1, len(motion.q) // 40)]]
        points = np.vstack([np.vstack([a, *f]) for a, f, _ in postures])[:, : self.dims]
        if motion.path is not None:
            points = np.vstack([points, motion.path[:, : self.dims]])
        if motion.hand:  # the fingers and the palm (the arm's polyline ends at the flange)
            hand = np.vstack([np.vstack([*f, a[-1:]]) for a, f, _ in postures])[:, : self.dims]
            self._box(0.5 * (hand.min(axis=0) + hand.max(axis=0)),
                      0.5 * float(np.ptp(hand, axis=0).max()) + HAND_MARGIN_M)
        else:
            self._limits(points)
        if motion.plane is not None:
            self._surface(motion.plane, postures[0][2][0])
        if motion.path is not None:
            self._plot(motion.path, color="C2", linewidth=3, alpha=0.4)
        self.trace = self._plot(np.zeros((0, 3)), color="C3", linewidth=1.0)
        self.ghost_times = np.linspace(0.0, motion.t[-1], GHOSTS + 1)[:-1]
        self.ghosts = [self._robot(alpha=0.18) for _ in self.ghost_times]
        self.robot = self._robot(alpha=1.0)
        self.tips_drawn: list[np.ndarray] = []

    def _plot(self, p: np.ndarray, **style: object) -> plt.Line2D:
        if not self.planar:
            style["axlim_clip"] = True  # the arm beyond a hand's view is cut at its box
        return self.ax.plot(*(p[:, i] for i in range(self.dims)), **style)[0]

    def _robot(self, alpha: float) -> tuple[plt.Line2D, list[plt.Line2D], plt.Line2D]:
        """The arm, the fingers and the fingertips (closed into the grasp triangle when they
        hold an object), hidden until drawn."""
        m = self.motion.model
        arm = self._plot(np.zeros((0, 3)), marker="o", markersize=3, alpha=alpha, **ARM)
        fingers = [self._plot(np.zeros((0, 3)), marker="o", markersize=2, alpha=alpha, **FINGER)
                   for _ in m.fingers]
        grasp = self.motion.held_object
        tips = self._plot(np.zeros((0, 3)), linestyle="-" if grasp else "", marker="o",
                          markersize=4, color="C2" if grasp else "C3", alpha=alpha,
                          markerfacecolor="C3", markeredgecolor="C3")
        for line in (arm, *fingers, tips):
            line.set_visible(False)
        return arm, fingers, tips

    def _limits(self, points: np.ndarray) -> None:
        lo, hi = points.min(axis=0), points.max(axis=0)
        centre, half = 0.5 * (lo + hi), 0.5 * float(np.max(hi - lo)) * 1.08 + 0.02
        self._box(centre, half)

    def _box(self, centre: np.ndarray, half: float) -> None:
        ax = self.ax
        ax.set_xlim(centre[0] - half, centre[0] + half)
        ax.set_ylim(centre[1] - half, centre[1] + half)
        if self.planar:
            ax.set_aspect("equal")
            ax.grid(alpha=0.3)
            ax.tick_params(labelsize=7)
            ax.set_xlabel("x (m)", fontsize=7)
            ax.set_ylabel("y (m)", fontsize=7)
            return
        ax.set_zlim(centre[2] - half, centre[2] + half)
        ax.set_box_aspect((1, 1, 1))
        ax.tick_params(labelsize=6, pad=0)
        ax.view_init(elev=20, azim=-60)

    def _surface(self, plane: Plane, near: np.ndarray) -> None:
        """The report's surface: a line in the plane's trace (planar), else a square patch
        where the start's first fingertip projects onto it."""
        n, p0 = np.asarray(plane.normal, dtype=float), np.asarray(plane.point, dtype=float)
        foot = near - float(n @ (near - p0)) * n
        if self.planar:
            along = np.array([-n[1], n[0]])
            ends = np.array([foot[:2] - 0.4 * along, foot[:2] + 0.4 * along])
            self.ax.plot(ends[:, 0], ends[:, 1], color="0.35", linewidth=3, alpha=0.7)
            return
        u = np.cross(n, [0.0, 0.0, 1.0] if abs(n[2]) < 0.9 else [1.0, 0.0, 0.0])
        u /= np.linalg.norm(u)
        v = np.cross(n, u)
        s = 0.12
        corners = [foot + s * (a * u + b * v) for a, b in ((-1, -1), (1, -1), (1, 1), (-1, 1))]
        self.ax.add_collection3d(Poly3DCollection([corners], color="0.6", alpha=0.35))

    def _set(self, line: plt.Line2D, p: np.ndarray) -> None:
        if self.planar:
            line.set_data(p[:, 0], p[:, 1])
        else:
            line.set_data_3d(p[:, 0], p[:, 1], p[:, 2])
        line.set_visible(True)

    def _pose(self, artists: tuple[plt.Line2D, list[plt.Line2D], plt.Line2D],
              q: np.ndarray) -> np.ndarray:
        arm, fingers, tips = chains(self.motion.model, q)
        if len(arm):
            self._set(artists[0], arm)
        for line, f in zip(artists[1], fingers, strict=True):
            self._set(line, f)
        self._set(artists[2], tips[[0, 1, 2, 0]] if self.motion.held_object else tips)
        return tips

    def draw(self, t: float) -> None:
        for ghost, t_ghost in zip(self.ghosts, self.ghost_times, strict=True):
            if t >= t_ghost and not ghost[2].get_visible():
                self._pose(ghost, _at(self.motion, t_ghost))
        tips = self._pose(self.robot, _at(self.motion, t))
        # the traced point: a held object's centre (the grasp task's), else the first fingertip
        self.tips_drawn.append(tips.mean(axis=0) if self.motion.held_object else tips[0])
        self._set(self.trace, np.array(self.tips_drawn))


def animate(motions: list[Motion], title: str, path: Path) -> Path:
    """The motions side by side, drawn at the same times, into a GIF at `path`."""
    if not motions:
        raise ValueError("nothing to animate")
    duration = max(float(m.t[-1]) for m in motions)
    times = frame_times(duration)
    fig = plt.figure(figsize=(WIDTH_IN * len(motions), HEIGHT_IN), dpi=DPI)
    panels = [_Panel(fig, i, len(motions), m) for i, m in enumerate(motions)]
    label = fig.suptitle("", fontsize=10)
    fig.subplots_adjust(left=0.08, right=0.97, bottom=0.13, top=0.86, wspace=0.3)

    def update(k: int) -> list[plt.Artist]:
        for p in panels:
            p.draw(float(times[k]))
        label.set_text(f"{title}   t = {times[k]:.1f} s")
        return []

    anim = FuncAnimation(fig, update, frames=len(times), blit=False, repeat=False)
    anim.save(path, writer=PillowWriter(fps=FPS), dpi=DPI)
    plt.close(fig)
    return path
