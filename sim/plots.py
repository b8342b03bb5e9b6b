"""PNG figures that correspond to the report's figures, from run logs alone."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

from .runner import RunLog

ARM_STYLE = {"linestyle": "-", "linewidth": 1.6}
FINGER_STYLE = {"linestyle": "--", "linewidth": 1.6}


def _save(fig: plt.Figure, title: str, path: Path) -> Path:
    fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def _mark_latch(ax: plt.Axes, log: RunLog) -> None:
    if np.any(log.flags["latched"]):
        t = log.t[np.argmax(log.flags["latched"])]
        ax.axvline(t, color="0.5", linestyle=":", linewidth=1.0)
        ax.annotate("latch", (t, 1.0), xycoords=("data", "axes fraction"), fontsize=8,
                    color="0.4", ha="left", va="top")


def joints(log: RunLog, title: str, path: Path) -> Path:
    """Figs. 7-9, 11-13: joint trajectories, arm (solid) and finger/hand (dashed) apart."""
    model = log.spec.model
    groups = [("arm", model.arm, ARM_STYLE), ("finger" if len(model.fingers) < 2 else "hand",
                                             model.finger, FINGER_STYLE)]
    groups = [g for g in groups if len(g[1])]
    fig, axes = plt.subplots(len(groups) + 1, 1, figsize=(8, 2.6 * (len(groups) + 1)),
                             sharex=True)
    for ax, (label, idx, style) in zip(axes, groups, strict=False):
        for j in idx:
            ax.plot(log.t, log.q[:, j], label=model.joint_names[j], **style)
        ax.set_ylabel(f"{label} joints (rad)")
        ax.legend(fontsize=7, ncol=min(len(idx), 6), loc="best")
        ax.grid(alpha=0.3)
        _mark_latch(ax, log)
    ax = axes[-1]
    for i, (name, style) in enumerate((("a1 (P_F)", "-"), ("a2 (P_P)", "--"),
                                       ("a3 (posture)", ":"))):
        ax.plot(log.t, log.alpha[:, i], linestyle=style, linewidth=1.6, label=name)
    ax.set_ylabel("alpha gains")
    ax.set_ylim(-0.05, 1.05)
    ax.set_xlabel("time (s)")
    ax.legend(fontsize=7, loc="best")
    ax.grid(alpha=0.3)
    return _save(fig, title, path)


def task(logs: list[RunLog], title: str, path: Path) -> Path:
    """Fig. 6: the task-space path (desired and per scheme) and the tracking error."""
    model = logs[0].spec.model
    rows = list(model.layout.position)
    fig, (ax_path, ax_err) = plt.subplots(1, 2, figsize=(11, 4.2))
    ref = logs[0]
    a, b = _path_axes(ref.x_d[:, rows])
    ax_path.plot(ref.x_d[:, rows[a]], ref.x_d[:, rows[b]], color="k", linewidth=3, alpha=0.25,
                 label="desired")
    for log in logs:
        ax_path.plot(log.x[:, rows[a]], log.x[:, rows[b]], label=log.spec.name)
        err = np.linalg.norm(log.x_d[:, rows] - log.x[:, rows], axis=1) * 1e3
        ax_err.plot(log.t, err, label=log.spec.name)
    names = model.task_names
    ax_path.set_xlabel(f"{names[rows[a]]} (m)")
    ax_path.set_ylabel(f"{names[rows[b]]} (m)")
    ax_path.set_aspect("equal", adjustable="datalim")
    ax_path.legend(fontsize=8)
    ax_path.grid(alpha=0.3)
    ax_err.set_xlabel("time (s)")
    ax_err.set_ylabel("|x_d - f(q)| (mm)")
    ax_err.legend(fontsize=8)
    ax_err.grid(alpha=0.3)
    return _save(fig, title, path)


def _path_axes(x: np.ndarray) -> tuple[int, int]:
    """The two coordinates the path spans most (all of them for a planar task)."""
    if x.shape[1] <= 2:
        return 0, 1
    spread = np.ptp(x, axis=0)
    a, b = np.argsort(spread)[::-1][:2]
    return int(min(a, b)), int(max(a, b))


def force(logs: list[RunLog], title: str, path: Path) -> Path:
    """Fig. 10: desired and applied force, with the end-effector position along the force."""
    fig, (ax_f, ax_x) = plt.subplots(2, 1, figsize=(8, 6), sharex=True)
    for log in logs:
        rows = np.flatnonzero(np.any(log.force_d != 0.0, axis=0))
        for r in rows:
            name = log.spec.model.task_names[r]
            ax_f.plot(log.t, log.force[:, r], label=f"F_{name} {log.spec.name}")
            ax_x.plot(log.t, log.x[:, r], label=f"{name} {log.spec.name}")
    first = logs[0]
    for r in np.flatnonzero(np.any(first.force_d != 0.0, axis=0)):
        ax_f.plot(first.t, first.force_d[:, r], color="k", linestyle="--", label="F_d")
    if first.spec.plane is not None:
        ax_x.axhline(first.spec.plane.point[0], color="0.3", linestyle=":", label="surface")
    ax_f.set_ylabel("sensed force (N)")
    ax_x.set_ylabel("end effector (m)")
    ax_x.set_xlabel("time (s)")
    for ax in (ax_f, ax_x):
        ax.legend(fontsize=8)
        ax.grid(alpha=0.3)
    return _save(fig, title, path)


def grasp(log: RunLog, title: str, path: Path) -> Path:
    """Sec. 4.6: object pose error, fingertip distances, and which joints moved."""
    model = log.spec.model
    lay = model.layout
    fig, axes = plt.subplots(3, 1, figsize=(8, 8), sharex=True)
    pos = list(lay.position)
    axes[0].plot(log.t, np.linalg.norm(log.x_d[:, pos] - log.x[:, pos], axis=1) * 1e3,
                 label="object position error (mm)")
    ori = np.array([model.task_error(log.x_d[k], log.x[k])[list(lay.orientation)]
                    for k in range(len(log.t))])
    axes[0].plot(log.t, np.linalg.norm(ori, axis=1) * 1e3, label="orientation error (mrad)")
    axes[0].legend(fontsize=8)
    for r in lay.distance:
        line = axes[1].plot(log.t, log.x[:, r] * 1e3, label=model.task_names[r])[0]
        axes[1].plot(log.t, log.x_d[:, r] * 1e3, color=line.get_color(), linestyle=":")
    axes[1].set_ylabel("fingertip distances (mm)\n(dotted: desired)")
    axes[1].legend(fontsize=8)
    dq = log.q - log.q[0]
    for j in model.arm:
        axes[2].plot(log.t, dq[:, j], **ARM_STYLE, label=model.joint_names[j])
    for j in model.finger:
        axes[2].plot(log.t, dq[:, j], **FINGER_STYLE)
    axes[2].set_ylabel("q - q(0) (rad)\nsolid arm, dashed hand")
    axes[2].set_xlabel("time (s)")
    for ax in axes:
        ax.grid(alpha=0.3)
    return _save(fig, title, path)


def servo(t: np.ndarray, q_cmd: np.ndarray, q_meas: np.ndarray, names: tuple[str, ...],
          resolution: np.ndarray, title: str, path: Path) -> Path:
    """Every joint's servo: its command and its encoder position (left axis, rad) and their
    difference in encoder counts (right axis), one panel a joint, three panels a row."""
    n = len(names)
    rows = -(-n // 3)
    fig, axes = plt.subplots(rows, 3, figsize=(12, 1.9 * rows), sharex=True, squeeze=False)
    for j, ax in enumerate(axes.flat):
        if j >= n:
            ax.set_visible(False)
            continue
        ax.plot(t, q_cmd[:, j], color="0.6", linewidth=2.2, label="command")
        ax.plot(t, q_meas[:, j], color="C0", linewidth=1.0, label="encoder")
        ax.set_title(names[j], fontsize=8, loc="left")
        ax.tick_params(labelsize=7)
        ax.grid(alpha=0.3)
        err = ax.twinx()
        err.plot(t, (q_cmd[:, j] - q_meas[:, j]) / resolution[j], color="C3", linewidth=0.8,
                 label="command - encoder")
        err.tick_params(labelsize=7, colors="C3")
        if j % 3 == 2:
            err.set_ylabel("counts", fontsize=7, color="C3")
        if j == 0:
            lines = ax.get_lines() + err.get_lines()
            ax.legend(lines, [x.get_label() for x in lines], fontsize=6, loc="best")
    for ax in axes[-1]:
        ax.set_xlabel("time (s)", fontsize=8)
    return _save(fig, title, path)
