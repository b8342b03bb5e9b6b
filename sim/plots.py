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


def _ratio_over_time(values: np.ndarray, limits: np.ndarray) -> np.ndarray:
    """max over the joints of |values| / limits, per step."""
    return np.max(np.abs(values) / limits, axis=1)


def capability(logs: list[RunLog], accelerations: list[np.ndarray], title: str,
               path: Path) -> Path:
    """dynamic-alpha: tracking error, the largest joint velocity and acceleration against
    their limits (1 = at the limit), and a1, one line per run."""
    fig, axes = plt.subplots(4, 1, figsize=(8, 9), sharex=True)
    for log, qddot in zip(logs, accelerations, strict=True):
        model, label = log.spec.model, f"{log.spec.name} ({log.spec.params.behaviour})"
        rows = list(model.layout.position)
        axes[0].plot(log.t, np.linalg.norm(log.x_d[:, rows] - log.x[:, rows], axis=1) * 1e3,
                     label=label)
        axes[1].plot(log.t, _ratio_over_time(log.qdot, model.qdot_max), label=label)
        axes[2].plot(log.t, _ratio_over_time(qddot, model.qddot_max), label=label)
        axes[3].plot(log.t, log.alpha[:, 0], label=label)
    axes[0].set_ylabel("|x_d - f(q)| (mm)")
    axes[1].set_ylabel("max_j |qdot_j| / qdot_max_j")
    axes[2].set_ylabel("max_j |qddot_j| / qddot_max_j")
    axes[2].set_yscale("log")
    axes[3].set_ylabel("a1 (P_F)")
    axes[3].set_ylim(-0.05, 1.05)
    axes[3].set_xlabel("time (s)")
    for ax in axes[1:3]:
        ax.axhline(1.0, color="k", linestyle=":", linewidth=1.0)
        ax.annotate("limit", (0.0, 1.0), xycoords=("axes fraction", "data"), fontsize=8,
                    va="bottom")
    for ax in axes:
        ax.legend(fontsize=8)
        ax.grid(alpha=0.3)
    return _save(fig, title, path)


def partition(rows: list[dict], title: str, path: Path) -> Path:
    """wrist-in-hand: per motion, the travel of Puma joints 1-3 and of the whole Puma, and
    the largest errors, one bar per partition (hatched: not done)."""
    partitions = list(dict.fromkeys(r["partition"] for r in rows))
    motions = list(dict.fromkeys(r["motion"] for r in rows))
    at = {(r["partition"], r["motion"]): r for r in rows}
    fig, axes = plt.subplots(3, 1, figsize=(9, 8), sharex=True)
    width = 0.8 / len(partitions)
    x = np.arange(len(motions))
    panels = (("joints_1_3_travel_rad", 1.0, "Puma joints 1-3\ntravel (rad)"),
              ("puma_travel_rad", 1.0, "Puma joints 1-6\ntravel (rad)"),
              ("max_tracking_error_m", 1e3, "largest position\nerror (mm)"))
    for i, p in enumerate(partitions):
        for ax, (key, scale, _) in zip(axes, panels, strict=True):
            values = [at[p, mo][key] * scale for mo in motions]
            bars = ax.bar(x + (i - (len(partitions) - 1) / 2) * width, values, width,
                          label=p, color=f"C{i}")
            for bar, mo in zip(bars, motions, strict=True):
                if not at[p, mo]["done"]:
                    bar.set_hatch("//")
        for xi, mo in zip(x, motions, strict=True):
            if at[p, mo]["joints_1_3_still"]:
                axes[0].annotate("still", (xi + (i - (len(partitions) - 1) / 2) * width, 0.0),
                                 ha="center", va="bottom", fontsize=7, rotation=90,
                                 color=f"C{i}")
    for ax, (_, _, label) in zip(axes, panels, strict=True):
        ax.set_ylabel(label)
        ax.grid(alpha=0.3, axis="y")
        ax.legend(fontsize=8)
    axes[-1].set_xticks(x, motions)
    axes[-1].set_xlabel("object motion (t: translation, r: rotation)")
    return _save(fig, title, path)


def convergence(logs: list[RunLog], title: str, path: Path) -> Path:
    """lambda-matrix, one case: the error in each task direction over time (log scale), one
    panel per lambda matrix; position and distance rows in mm (solid), orientation rows in
    mrad (dashed), the convergence bounds (0.1 mm, 1 mrad) dotted."""
    fig, axes = plt.subplots(1, len(logs), figsize=(4.2 * len(logs), 3.8), sharey=True,
                             squeeze=False)
    for ax, log in zip(axes[0], logs, strict=True):
        model = log.spec.model
        e = np.array([model.task_error(log.x_d[k], log.x[k]) for k in range(len(log.t))])
        ori = set(model.layout.orientation)
        for r, name in enumerate(model.task_names):
            unit = "mrad" if r in ori else "mm"
            ax.semilogy(log.t, np.maximum(np.abs(e[:, r]) * 1e3, 1e-6),
                        linestyle="--" if r in ori else "-", linewidth=1.2,
                        label=f"{name} ({unit})", color=f"C{r}")
        ax.axhline(0.1, color="k", linestyle=":", linewidth=1.0)
        ax.axhline(1.0, color="0.5", linestyle=":", linewidth=1.0)
        ax.set_title(log.spec.params.lambda_matrix, fontsize=10)
        ax.set_xlabel("time (s)")
        ax.set_ylim(1e-5, None)
        ax.grid(alpha=0.3)
    axes[0, 0].set_ylabel("|e_r| (mm or mrad)")
    axes[0, -1].legend(fontsize=7, ncol=2)
    return _save(fig, title, path)
