"""Plots of the offline reproduction, laid out like the paper's Fig 7-10 (one PNG per scenario).

Both methods are drawn on the same axes in each panel (solid: the improved potential field, dash-dotted: the
image-moment servo of ref. [6]), as in the paper; colours tell the features, axes and joints apart. Every axis is
fitted to the data of both methods (plot_style.padded_limits), the image panel to the whole image, so that the
two methods are compared on one scale.
"""

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.lines import Line2D  # noqa: E402

from .plot_style import LEGEND_SIZE, legend_outside, padded_limits, style_axes  # noqa: E402

STYLE = {
    "potential_field": dict(color="tab:blue", ls="-", label="improved potential field"),
    "baseline": dict(color="black", ls="-.", label="image-moment servo, ref. [6]"),
}
SHORT = {"potential_field": "improved PF", "baseline": "ref. [6]"}
COMPONENT_COLORS = ("tab:blue", "tab:red", "black")
FEATURE_NAMES = ("centroid u (s1)", "centroid v (s2)", "size (s3)")
JOINT_NAMES = ("waist q1", "shoulder q2", "elbow q3")
IMAGE_SIZE = 1000  # px, the paper's simulated camera (1000 x 1000)


def _image_panel(ax, logs, s_star, fov_region) -> None:
    umin, umax, vmin, vmax = fov_region
    ax.add_patch(
        plt.Rectangle(
            (umin, vmin), umax - umin, vmax - vmin, fill=False, ls="--", color="gray", label="region M (must stay in)"
        )
    )
    for method, log in logs.items():
        s = np.array(log.s)
        ax.plot(s[:, 0], s[:, 1], marker=".", ms=3, **STYLE[method])
        ax.plot(s[0, 0], s[0, 1], "o", color=STYLE[method]["color"], ms=6)
    ax.plot([], [], "o", color="0.3", label="start")
    ax.plot(s_star[0], s_star[1], "r*", ms=13, label="goal s*")
    # Fixed to the whole image: the panel shows where the leaf is in the camera's view.
    ax.set(xlim=(0, IMAGE_SIZE), ylim=(IMAGE_SIZE, 0), xlabel="image column u (px)", ylabel="image row v (px)")
    ax.set_aspect("equal")
    style_axes(ax, "(A) leaf centroid in the camera image")
    legend_outside(ax, "right")


def _cartesian_panel(ax, logs) -> None:
    pts = []
    for method, log in logs.items():
        p = np.array(log.camera_position)
        pts.append(p)
        ax.plot(p[:, 0], p[:, 1], p[:, 2], **STYLE[method])
        ax.scatter(*p[0], color=STYLE[method]["color"], s=20)
    tgt = np.array(next(iter(logs.values())).target_position)
    pts.append(tgt)
    ax.plot(tgt[:, 0], tgt[:, 1], tgt[:, 2], color="green", ls=":", lw=2, label="leaf (moves with the row)")
    allp = np.vstack(pts)
    # One scale on every axis (the path's true shape), centred on the data.
    span = max(np.ptp(allp[:, i]) for i in range(3))
    for i, setter in enumerate((ax.set_xlim, ax.set_ylim, ax.set_zlim)):
        setter(padded_limits(allp[:, i], min_span=span, margin=0.05))
    ax.set_box_aspect((1, 1, 1))
    ax.set_xlabel("x forward (m)", fontsize=9)
    ax.set_ylabel("y left (m)", fontsize=9)
    ax.set_zlabel("z up (m)", fontsize=9)
    ax.tick_params(labelsize=8)
    ax.set_title("(B) camera path in the robot frame (base_link)", fontsize=10)
    ax.legend(fontsize=LEGEND_SIZE, loc="upper left", bbox_to_anchor=(0.0, -0.02), frameon=False)


def _series_panel(ax, logs, series, names, ylabel, title, unit_zero=True) -> None:
    """One line per component (colour) and method (line style) against the visual cycle."""
    values = []
    for method, log in logs.items():
        y = series(log)
        values.append(y)
        for i, name in enumerate(names):
            ax.plot(y[:, i], ls=STYLE[method]["ls"], color=COMPONENT_COLORS[i], label=f"{name}, {SHORT[method]}")
    if unit_zero:
        ax.axhline(0, color="gray", lw=0.6)
    n = max(len(v) for v in values)
    ax.set_xlim(0, n - 1)
    ax.set_ylim(padded_limits(*values))
    ax.set(xlabel="visual cycle (one camera frame, 1/30 s)", ylabel=ylabel)
    ax.grid(alpha=0.3)
    style_axes(ax, title)
    handles = [Line2D([], [], color=COMPONENT_COLORS[i], label=name) for i, name in enumerate(names)]
    legend_outside(ax, "right", handles=handles)


def _joint_panel(ax, method, log, q_limits, ylim, title) -> None:
    q_min, q_max = q_limits
    q = np.array(log.q)
    for i in range(3):
        ax.plot(q[:, i], color=COMPONENT_COLORS[i], ls=STYLE[method]["ls"], label=JOINT_NAMES[i])
        ax.axhline(q_min[i], color=COMPONENT_COLORS[i], lw=0.9, ls=":")
        ax.axhline(q_max[i], color=COMPONENT_COLORS[i], lw=0.9, ls=":")
    ax.plot([], [], color="0.3", ls=":", lw=0.9, label="its limits (dotted)")
    ax.set_xlim(0, len(q) - 1)
    ax.set_ylim(ylim)
    ax.set(xlabel="visual cycle (one camera frame, 1/30 s)", ylabel="joint angle (rad)")
    ax.grid(alpha=0.3)
    style_axes(ax, title)
    legend_outside(ax, "right")


def plot_scenario(scenario, logs: dict, s_star, out_dir: Path, fov_region, q_limits) -> Path:
    """The scenario's six panels: (A) image path, (B) camera path, (C) feature errors, (D) camera velocity, (E, F)
    the joints of each method against their limits."""
    fig = plt.figure(figsize=(19, 10.5), layout="constrained")
    fig.suptitle(
        f"{scenario.figure} of Zhao et al. 2020, reproduced: {scenario.title} "
        "(the leaf moves under the still robot at the platform's speed)",
        fontsize=13,
    )
    # One key for the line styles of every panel: which method is solid and which dash-dotted.
    handles = [Line2D([], [], color="0.3", lw=2, ls=STYLE[m]["ls"], label=STYLE[m]["label"]) for m in logs]
    fig.legend(handles=handles, loc="outside lower center", ncol=len(handles), fontsize=11, frameon=False)
    _image_panel(fig.add_subplot(2, 3, 1), logs, s_star, fov_region)
    _cartesian_panel(fig.add_subplot(2, 3, 2, projection="3d"), logs)
    s_goal = np.asarray(s_star)[:3]
    _series_panel(
        fig.add_subplot(2, 3, 3),
        logs,
        lambda log: np.array(log.s)[:, :3] - s_goal,
        FEATURE_NAMES,
        "feature error s − s* (px)",
        "(C) feature errors (0: leaf at the goal)",
    )
    _series_panel(
        fig.add_subplot(2, 3, 4),
        logs,
        lambda log: np.array(log.camera_velocity_base)[:, :3],
        ("vx forward", "vy left", "vz up"),
        "camera velocity (m/s)",
        "(D) camera velocity in the robot frame",
    )
    q_min, q_max = q_limits
    # Both joint panels on one scale, which holds the limits and both methods' joints.
    ylim = padded_limits(np.asarray(q_min)[:3], np.asarray(q_max)[:3], *(np.array(lg.q)[:, :3] for lg in logs.values()))
    for j, method in enumerate(logs):
        _joint_panel(
            fig.add_subplot(2, 3, 5 + j),
            method,
            logs[method],
            q_limits,
            ylim,
            f"({'EF'[j]}) joint angles, {STYLE[method]['label']}",
        )
    path = Path(out_dir) / f"{scenario.name}.png"
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return path
