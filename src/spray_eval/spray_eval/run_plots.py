"""Plots of a spray run (PNG): per-leaf errors against the tolerances (from results.json) and the nozzle's path
over the row against the leaves (from the recorded bag, read with spray_bag's reader). Matplotlib, Agg backend.
"""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from spray_core.ros import topics  # noqa: E402

from .metrics import HEIGHT_TOLERANCE, HORIZONTAL_TOLERANCE  # noqa: E402

NOZZLE_TRUTH = topics.truth_topic("nozzle")


def plot_errors(results: dict, path) -> Path:
    """Bars of max |spot − centroid| / d and max |height − h| / h per leaf, with the tolerances."""
    leaves = results.get("leaves", [])
    ids = [lf["id"] for lf in leaves]
    x = np.arange(len(ids))
    fig, axes = plt.subplots(2, 1, figsize=(max(6.0, 0.6 * len(ids) + 2), 6.5), sharex=True)
    for ax, key, tol, label in (
        (axes[0], "max_horizontal", HORIZONTAL_TOLERANCE, "max |spot − centroid| / d"),
        (axes[1], "max_height", HEIGHT_TOLERANCE, "max |height − h| / h"),
    ):
        vals, colors = [], []
        for lf in leaves:
            v = lf.get(key)
            sprayed = lf.get("sprayed") and v is not None
            vals.append(min(v, 3 * tol) if sprayed else 0.0)
            colors.append("tab:green" if lf.get("effective") else ("tab:red" if sprayed else "lightgrey"))
        ax.bar(x, vals, color=colors)
        ax.axhline(tol, color="k", ls="--", lw=1, label=f"tolerance {tol:g}")
        for i, lf in enumerate(leaves):
            if not lf.get("sprayed"):
                ax.text(i, tol * 0.05, "not\nsprayed", ha="center", va="bottom", fontsize=7)
        ax.set_ylabel(label)
        ax.set_ylim(0, 3 * tol)
        ax.legend(loc="upper right", fontsize=8)
    axes[1].set_xticks(x, [str(i) for i in ids])
    axes[1].set_xlabel("leaf id (green: effective, red: sprayed, ineffective; bars clipped at 3x tolerance)")
    s = results.get("summary", {})
    axes[0].set_title(f"spray errors per leaf: {s.get('effective', 0)}/{s.get('leaves', 0)} effective")
    fig.tight_layout()
    path = Path(path)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def read_nozzle_track(bag_dir) -> dict:
    """From a bag: the true nozzle position (t, x, y, z in odom) and whether the nozzle command was open, as
    numpy arrays (t in s of log time from the bag start). Needs the ROS message types (rclpy serialization)."""
    from geometry_msgs.msg import PointStamped
    from rclpy.serialization import deserialize_message
    from std_msgs.msg import Bool

    from spray_bag.reader import Bag

    t, xyz, opened = [], [], []
    is_open = False
    with Bag(bag_dir) as bag:
        t0 = None
        for m in bag.messages([NOZZLE_TRUTH, topics.NOZZLE]):
            if m.topic == topics.NOZZLE:
                is_open = bool(deserialize_message(m.data, Bool).data)
                continue
            p = deserialize_message(m.data, PointStamped).point
            t0 = m.log_time_ns if t0 is None else t0
            t.append((m.log_time_ns - t0) * 1e-9)
            xyz.append((p.x, p.y, p.z))
            opened.append(is_open)
    return {"t": np.array(t), "xyz": np.array(xyz).reshape(-1, 3), "open": np.array(opened, bool)}


def plot_nozzle_path(results: dict, track: dict, path) -> Path:
    """Top: the nozzle's path over the row (odom x, y) with the leaves (circles of diameter d) and the stretches
    with the nozzle open; bottom: nozzle height along the row against each leaf's desired height h."""
    xyz, opened = track["xyz"], track["open"]
    fig, (ax, bx) = plt.subplots(2, 1, figsize=(11, 6.5), sharex=True)
    if len(xyz):
        ax.plot(xyz[:, 0], xyz[:, 1], color="0.6", lw=0.8, label="nozzle (true)")
        bx.plot(xyz[:, 0], xyz[:, 2], color="0.6", lw=0.8, label="nozzle height")
        op = np.where(opened, 1.0, np.nan)
        ax.plot(xyz[:, 0], xyz[:, 1] * op, color="tab:blue", lw=2.5, label="nozzle open")
        bx.plot(xyz[:, 0], xyz[:, 2] * op, color="tab:blue", lw=2.5, label="nozzle open")
    for lf in results.get("leaves", []):
        px, py = lf["position"][0], lf["position"][1]
        color = "tab:green" if lf.get("effective") else ("tab:red" if lf.get("sprayed") else "0.4")
        ax.add_patch(plt.Circle((px, py), lf["d"] / 2, fill=False, color=color, lw=1.5))
        ax.add_patch(plt.Circle((px, py), HORIZONTAL_TOLERANCE * lf["d"], fill=True, color=color, alpha=0.4))
        ax.text(px, py + lf["d"] / 2 + 0.005, str(lf["id"]), ha="center", fontsize=8)
        bx.plot([px - lf["d"] / 2, px + lf["d"] / 2], [lf["h"]] * 2, color=color, lw=2)
        bx.fill_between(
            [px - lf["d"] / 2, px + lf["d"] / 2],
            lf["h"] * (1 - HEIGHT_TOLERANCE),
            lf["h"] * (1 + HEIGHT_TOLERANCE),
            color=color,
            alpha=0.25,
        )
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_ylabel("odom y (m)")
    ax.set_title("nozzle over the row (leaves: outline d, filled 0.1 d; green effective, red ineffective)")
    ax.legend(loc="upper right", fontsize=8)
    bx.set_xlabel("odom x along the row (m)")
    bx.set_ylabel("height (m)")
    bx.set_title("nozzle height vs the desired h = h1 + 2.8 d (band ±5 %)")
    bx.legend(loc="upper right", fontsize=8)
    fig.tight_layout()
    path = Path(path)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
