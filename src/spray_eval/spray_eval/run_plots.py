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
from .plot_style import LEGEND_SIZE, draw_leaves_from_above, legend_outside, padded_limits, row_view_limits, style_axes  # noqa: E402

NOZZLE_TRUTH = topics.truth_topic("nozzle")


LEAF_COLORS = {"effective": "tab:green", "ineffective": "tab:red", "not sprayed": "0.55"}


def _leaf_status(lf: dict) -> str:
    return "effective" if lf.get("effective") else ("ineffective" if lf.get("sprayed") else "not sprayed")


def _status_key(ax, where: str = "right") -> None:
    """The colour key of the leaves (effective, ineffective, not sprayed) as a legend of its own (added as an
    artist: call it before the axes' own legend, which would replace it otherwise)."""
    from matplotlib.patches import Patch

    handles = [Patch(color=c, label=f"leaf {k}") for k, c in LEAF_COLORS.items()]
    ax.add_artist(legend_outside(ax, where, handles=handles))


def plot_errors(results: dict, path) -> Path:
    """Bars of max |spot − centroid| / d and max |height − h| / h per leaf, with the tolerances. The value axis is
    fixed at 0 to 3x the tolerance (clipped above), so that runs compare at a glance."""
    leaves = results.get("leaves", [])
    ids = [lf["id"] for lf in leaves]
    x = np.arange(len(ids))
    fig, axes = plt.subplots(2, 1, figsize=(max(8.0, 0.6 * len(ids) + 4.5), 7.0), sharex=True, layout="constrained")
    for ax, key, tol, label in (
        (
            axes[0],
            "max_horizontal",
            HORIZONTAL_TOLERANCE,
            "worst spray-spot distance\nfrom the leaf centre\n(leaf diameters d)",
        ),
        (axes[1], "max_height", HEIGHT_TOLERANCE, "worst nozzle-height error\n(fraction of the\ndesired height h)"),
    ):
        vals, colors = [], []
        for lf in leaves:
            v = lf.get(key)
            sprayed = lf.get("sprayed") and v is not None
            vals.append(min(v, 3 * tol) if sprayed else 0.0)
            colors.append(LEAF_COLORS[_leaf_status(lf)])
        ax.bar(x, vals, color=colors)
        ax.axhline(tol, color="k", ls="--", lw=1, label=f"tolerance: {tol:g}")
        for i, lf in enumerate(leaves):
            if not lf.get("sprayed"):
                ax.text(i, tol * 0.05, "not\nsprayed", ha="center", va="bottom", fontsize=LEGEND_SIZE)
        ax.set_ylabel(label)
        ax.set_ylim(0, 3 * tol)
        ax.grid(axis="y", alpha=0.3)
        style_axes(ax)
        if ax is axes[0]:
            _status_key(ax, "right_low")  # first: a later legend would replace it
        legend_outside(ax, "right")
    axes[1].set_xticks(x, [str(i) for i in ids])
    axes[1].set_xlabel("leaf id (bars clipped at 3x the tolerance)")
    s = results.get("summary", {})
    style_axes(axes[0], f"How close each spray came: {s.get('effective', 0)} of {s.get('leaves', 0)} leaves effective")
    style_axes(axes[1], "Nozzle height during each spray")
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
        for m in bag.messages([NOZZLE_TRUTH, topics.ROOT.NOZZLE]):
            if m.topic == topics.ROOT.NOZZLE:
                is_open = bool(deserialize_message(m.data, Bool).data)
                continue
            p = deserialize_message(m.data, PointStamped).point
            t0 = m.log_time_ns if t0 is None else t0
            t.append((m.log_time_ns - t0) * 1e-9)
            xyz.append((p.x, p.y, p.z))
            opened.append(is_open)
    return {"t": np.array(t), "xyz": np.array(xyz).reshape(-1, 3), "open": np.array(opened, bool)}


def plot_nozzle_path(results: dict, track: dict, path) -> Path:
    """Top: the nozzle's path over the row (odom x, y) with the leaves and the stretches with the nozzle open;
    bottom: nozzle height along the row against each leaf's desired height h. The axes fit the data (the row is
    metres long and a few centimetres wide, so x and y have their own scales: a leaf is drawn as a cross of its
    diameter along and across the row)."""
    xyz, opened = track["xyz"], track["open"]
    leaves = results.get("leaves", [])
    fig, (ax, bx) = plt.subplots(2, 1, figsize=(12, 7.0), sharex=True, layout="constrained")
    if len(xyz):
        ax.plot(xyz[:, 0], xyz[:, 1], color="0.6", lw=0.8, label="nozzle (true position)")
        bx.plot(xyz[:, 0], xyz[:, 2], color="0.6", lw=0.8, label="nozzle height")
        op = np.where(opened, 1.0, np.nan)
        ax.plot(xyz[:, 0], xyz[:, 1] * op, color="tab:blue", lw=2.5, label="nozzle open (spraying)")
        bx.plot(xyz[:, 0], xyz[:, 2] * op, color="tab:blue", lw=2.5, label="nozzle open (spraying)")
    draw_leaves_from_above(
        ax, [(lf["id"], *lf["position"][:2], lf["d"], LEAF_COLORS[_leaf_status(lf)]) for lf in leaves]
    )
    for lf in leaves:
        px, r, color = lf["position"][0], lf["d"] / 2, LEAF_COLORS[_leaf_status(lf)]
        bx.plot([px - r, px + r], [lf["h"]] * 2, color=color, lw=2)
        bx.fill_between(
            [px - r, px + r],
            lf["h"] * (1 - HEIGHT_TOLERANCE),
            lf["h"] * (1 + HEIGHT_TOLERANCE),
            color=color,
            alpha=0.25,
        )
    xlim, ylim = row_view_limits(xyz[:, 0], xyz[:, 1], [(*lf["position"][:2], lf["d"]) for lf in leaves])
    zs = [xyz[:, 2]] + [[lf["h"] * (1 - HEIGHT_TOLERANCE), lf["h"] * (1 + HEIGHT_TOLERANCE)] for lf in leaves]
    ax.set_xlim(xlim)
    ax.set_ylim(ylim)
    bx.set_ylim(padded_limits(*zs, min_span=0.02, default=(0.0, 1.0)))
    ax.set_ylabel("across the row:\nodom y, + left (m)")
    ax.grid(alpha=0.3)
    style_axes(ax, "Nozzle path seen from above (crosses: each leaf's centre and diameter d; number: leaf id)")
    _status_key(ax, "right_low")  # first: a later legend would replace it
    legend_outside(ax, "right")
    bx.set_xlabel("along the row: odom x, the direction of travel (m)")
    bx.set_ylabel("height above\nthe ground (m)")
    bx.grid(alpha=0.3)
    style_axes(bx, "Nozzle height against each leaf's desired spray height h = h1 + 2.8 d (band: ±5 %)")
    legend_outside(bx, "right")
    path = Path(path)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
