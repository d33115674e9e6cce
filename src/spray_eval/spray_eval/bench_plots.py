"""Plots of the spray benchmark (PNG, matplotlib Agg): effective rate against speed beside the paper's Table 1,
and one run's nozzle path over the row and spot path on each leaf (from `benchmark.execute`'s trace)."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from .metrics import HORIZONTAL_TOLERANCE  # noqa: E402
from .plot_style import (  # noqa: E402
    TICK_SIZE,
    draw_leaves_from_above,
    legend_outside,
    padded_limits,
    row_view_limits,
    style_axes,
)

COLORS = {"baseline": "tab:orange", "potential_field": "tab:blue"}
SPOT_VIEW = 0.3  # d: the per-leaf panels show ±0.3 d around the centroid, the same for every leaf
LABELS = {"baseline": "image moments [6]", "potential_field": "improved potential field"}


def _band(label: str) -> tuple[float, float]:
    lo, hi = label.split("-")
    return float(lo), float(hi)


def plot_rates(cells: list[dict], paper: dict, path) -> Path:
    """Effective rate (%) against the band's mid speed (mm/s) per method, the band as a horizontal bar; the
    paper's figures as hollow markers; the bands' kinematic ceiling (the cells' `ceiling_rate`) dotted."""
    fig, ax = plt.subplots(figsize=(10, 4.8), layout="constrained")
    for m in dict.fromkeys(c["method"] for c in cells):
        sel = sorted((c for c in cells if c["method"] == m), key=lambda c: _band(c["band"]))
        x = np.array([1000 * np.mean(_band(c["band"])) for c in sel])
        xerr = np.array([500 * (_band(c["band"])[1] - _band(c["band"])[0]) for c in sel])
        y = np.array([c["effective_rate"] for c in sel])
        ax.errorbar(
            x, y, xerr=xerr, color=COLORS.get(m), marker="o", capsize=3, label=f"{LABELS.get(m, m)} (simulation)"
        )
        pts = sorted((1000 * np.mean(b), v[0]) for (pm, b), v in paper.items() if pm == m)
        if pts:
            px, py = zip(*pts, strict=True)
            ax.plot(
                px,
                py,
                ls="--",
                marker="s",
                mfc="none",
                ms=9,
                color=COLORS.get(m),
                label=f"{LABELS.get(m, m)} (paper, Table 1)",
            )
    # the kinematic ceiling of the bands (the same rows for every method): what no controller on this arm exceeds
    ceiling = {c["band"]: c["ceiling_rate"] for c in cells if c.get("ceiling") is not None}
    if ceiling:
        bands = sorted(ceiling, key=_band)
        ax.plot(
            [1000 * np.mean(_band(b)) for b in bands],
            [ceiling[b] for b in bands],
            ls=":",
            marker="^",
            color="0.4",
            label="kinematic ceiling (this arm, instant convergence)",
        )
    ax.set_xlabel("speed of the robot along the row (mm/s; horizontal bar: the speed band of the runs)")
    ax.set_ylabel("effective sprays (% of the leaves)")
    ax.set_ylim(-3, 103)  # fixed: a rate, compared between methods and with the paper
    ax.grid(alpha=0.3)
    style_axes(ax, "Leaves sprayed effectively (spot within 0.1 d, height within 5 %) against the robot's speed")
    legend_outside(ax, "right")
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return Path(path)


def _leaf_title(lid: int, row: dict) -> str:
    return f"leaf {lid}: {'effective' if row.get('effective') else row.get('category', '') or 'not effective'}"


def plot_trace(result: dict, path, before: float = 0.3) -> Path:
    """Top: the nozzle's path over the row (odom x, y) with the leaves, the spray spots while the nozzle is open.
    Below: per sprayed leaf, the spot's path relative to its centroid in units of d, from `before` s before the
    nozzle opens to when it closes, with the 0.1 d tolerance, all on the same ±SPOT_VIEW d axes."""
    tr = np.array([[r[0], r[1], r[2], *r[3:9], r[9], r[10]] for r in result["trace"]], dtype=float)
    t, open_, leaf_id = tr[:, 0], tr[:, 1] > 0.5, tr[:, 2].astype(int)
    spot, nozzle = tr[:, 3:6], tr[:, 6:9]
    geo = {int(g[0]): np.array(g[1:]) for g in result["leaf_geometry"]}
    rows = {r["leaf_id"]: r for r in result["rows"]}
    spec = result["spec"]
    sprayed = [lid for lid in sorted(geo) if np.any(open_ & (leaf_id == lid))]
    ncols = max(1, min(5, len(sprayed)))
    nrows = 1 + int(np.ceil(len(sprayed) / ncols)) if sprayed else 1
    fig = plt.figure(figsize=(max(12.0, 3 * ncols + 3), 4.0 + 3.0 * (nrows - 1)), layout="constrained")
    gs = fig.add_gridspec(nrows, ncols, height_ratios=[1.3] + [1] * (nrows - 1))
    ax = fig.add_subplot(gs[0, :])
    ax.plot(nozzle[:, 0], nozzle[:, 1], color="0.6", lw=0.8, label="nozzle")
    ax.plot(
        np.where(open_, nozzle[:, 0], np.nan),
        np.where(open_, nozzle[:, 1], np.nan),
        color="tab:blue",
        lw=2,
        label="nozzle, spraying",
    )
    ax.plot(
        np.where(open_, spot[:, 0], np.nan),
        np.where(open_, spot[:, 1], np.nan),
        ".",
        color="tab:red",
        ms=2,
        label="spray spot on the leaf",
    )
    colors = {lid: "tab:green" if rows.get(lid, {}).get("effective", 0) else "tab:red" for lid in geo}
    draw_leaves_from_above(ax, [(lid, g[0], g[1], g[3], colors[lid]) for lid, g in geo.items()])
    ax.plot([], [], "o", color="tab:green", label="leaf, effective")
    ax.plot([], [], "o", color="tab:red", label="leaf, not effective")
    xlim, ylim = row_view_limits(nozzle[:, 0], nozzle[:, 1], [(g[0], g[1], g[3]) for g in geo.values()])
    ax.set_xlim(xlim)
    ax.set_ylim(ylim)
    ax.set_xlabel("along the row: odom x, the direction of travel (m)")
    ax.set_ylabel("across the row:\nodom y, + left (m)")
    ax.grid(alpha=0.3)
    style_axes(
        ax,
        f"Nozzle path seen from above, {LABELS.get(spec['method'], spec['method'])}, robot at "
        f"{1000 * spec['speed']:.0f} mm/s (band {1000 * spec['band'][0]:.0f}–{1000 * spec['band'][1]:.0f}), "
        f"seed {spec['seed']} (crosses: each leaf's centre and diameter d)",
    )
    legend_outside(ax, "right")
    for k, lid in enumerate(sprayed):
        a = fig.add_subplot(gs[1 + k // ncols, k % ncols])
        g = geo[lid]
        on = open_ & (leaf_id == lid)
        t_open, t_close = t[on].min(), t[on].max()
        win = (t >= t_open - before) & (t <= t_close) & np.all(np.isfinite(spot), axis=1)
        rel = (spot[:, :2] - g[:2]) / g[3]
        a.plot(rel[win, 0], rel[win, 1], color="0.6", lw=0.8, label=f"{before:g} s before spraying")
        a.plot(
            np.where(on, rel[:, 0], np.nan), np.where(on, rel[:, 1], np.nan), color="tab:red", lw=1.5, label="spraying"
        )
        a.add_patch(plt.Circle((0, 0), HORIZONTAL_TOLERANCE, fill=False, ls="--", color="k", label="tolerance 0.1 d"))
        a.plot(0, 0, "+", color="tab:green", ms=8, mew=1.5)
        # Fixed, the same for every leaf: the panels compare.
        a.set_xlim(-SPOT_VIEW, SPOT_VIEW)
        a.set_ylim(-SPOT_VIEW, SPOT_VIEW)
        a.set_aspect("equal")
        a.grid(alpha=0.3)
        style_axes(a, _leaf_title(lid, rows.get(lid, {})))
        a.tick_params(labelsize=TICK_SIZE - 1)
        if k % ncols == 0:
            a.set_ylabel("spot − centre, across (d)", fontsize=9)
        if k // ncols == (len(sprayed) - 1) // ncols:
            a.set_xlabel("spot − centre, along (d)", fontsize=9)
        if k == ncols - 1 or (k == len(sprayed) - 1 and len(sprayed) < ncols):
            legend_outside(a, "right")
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return Path(path)


def plot_image_paths(result: dict, path, width: int = 640, height: int = 480) -> Path:
    """Per targeted leaf, the centroid's path in the eye-in-hand image (px) from the first sight to the end of
    its spray, grey while targeting and red while spraying, with s* (the goal that puts the nozzle over the
    centroid at the spray height). Every panel has the same window, fitted to all the leaves' paths and goals
    (within the image), so the panels compare."""
    by_leaf: dict[int, list] = {}
    for t, state, leaf_id, x, y, xs, ys in result["image_path"]:
        if leaf_id >= 0:
            by_leaf.setdefault(int(leaf_id), []).append((t, state, x, y, xs, ys))
    rows = {r["leaf_id"]: r for r in result["rows"]}
    leaves = sorted(by_leaf)
    ncols = max(1, min(5, len(leaves)))
    nrows = max(1, int(np.ceil(len(leaves) / ncols)))
    pts = np.array([r[2:] for lid in leaves for r in by_leaf[lid]], dtype=float).reshape(-1, 4)
    u_lim = padded_limits(pts[:, 0], pts[:, 2], min_span=80.0, default=(0.0, width))
    v_lim = padded_limits(pts[:, 1], pts[:, 3], min_span=80.0, default=(0.0, height))
    u_lim = (max(u_lim[0], 0.0), min(u_lim[1], float(width)))
    v_lim = (max(v_lim[0], 0.0), min(v_lim[1], float(height)))
    # Each panel as wide as its window at one pixel scale (about 2.2 in of axes height per row), so the figure
    # has no empty columns.
    panel_w = float(np.clip(2.2 * (u_lim[1] - u_lim[0]) / (v_lim[1] - v_lim[0]), 1.0, 4.0)) + 0.9
    fig, axes = plt.subplots(
        nrows, ncols, figsize=(panel_w * ncols + 1.8, 3.0 * nrows + 0.9), squeeze=False, layout="constrained"
    )
    for ax in axes.flat[len(leaves) :]:
        ax.axis("off")
    for k, (ax, lid) in enumerate(zip(axes.flat, leaves, strict=False)):
        p = np.array([r[2:] for r in by_leaf[lid]], dtype=float)
        spraying = np.array([r[1] == "SPRAY" for r in by_leaf[lid]])
        ax.plot(p[:, 0], p[:, 1], color="0.6", lw=0.8, marker=".", ms=2, label="targeting")
        ax.plot(
            np.where(spraying, p[:, 0], np.nan),
            np.where(spraying, p[:, 1], np.nan),
            color="tab:red",
            lw=1.5,
            label="spraying",
        )
        ax.plot(p[0, 0], p[0, 1], "o", color="tab:blue", ms=4, label="first sight")
        ax.plot(p[-1, 2], p[-1, 3], "+", color="k", ms=9, mew=1.5, label="goal s*")
        ax.set_xlim(u_lim)
        ax.set_ylim(v_lim[1], v_lim[0])  # image rows grow downwards
        ax.grid(alpha=0.3)
        ax.set_aspect("equal")
        style_axes(ax, _leaf_title(lid, rows.get(lid, {})))
        ax.tick_params(labelsize=TICK_SIZE - 1)
        if k % ncols == 0:
            ax.set_ylabel("image row v (px)", fontsize=9)
        if k // ncols == nrows - 1 or k + ncols >= len(leaves):
            ax.set_xlabel("image column u (px)", fontsize=9)
        if k == min(ncols, len(leaves)) - 1:
            legend_outside(ax, "right")
    spec = result["spec"]
    fig.suptitle(
        f"Leaf centre in the eye-in-hand camera's {width}×{height} image (the part it crossed), from first sight to "
        "the end of its spray\n"
        f"({LABELS.get(spec['method'], spec['method'])}, robot at {1000 * spec['speed']:.0f} mm/s, seed "
        f"{spec['seed']})",
        fontsize=11,
    )
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return Path(path)
