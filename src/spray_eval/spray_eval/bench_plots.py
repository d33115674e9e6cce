"""Plots of the spray benchmark (PNG, matplotlib Agg): effective rate against speed beside the paper's Table 1,
and one run's nozzle path over the row and spot path on each leaf (from `benchmark.execute`'s trace)."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from .metrics import HORIZONTAL_TOLERANCE  # noqa: E402

COLORS = {"baseline": "tab:orange", "potential_field": "tab:blue"}
LABELS = {"baseline": "image moments [6]", "potential_field": "improved potential field"}


def _band(label: str) -> tuple[float, float]:
    lo, hi = label.split("-")
    return float(lo), float(hi)


def plot_rates(cells: list[dict], paper: dict, path) -> Path:
    """Effective rate (%) against the band's mid speed (mm/s) per method, the band as a horizontal bar; the
    paper's figures as hollow markers."""
    fig, ax = plt.subplots(figsize=(7, 4.5))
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
    ax.set_xlabel("platform speed (mm/s)")
    ax.set_ylabel("effective spray rate (%)")
    ax.set_ylim(-3, 103)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, loc="upper right")
    ax.set_title("Effective spray rate against platform speed")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return Path(path)


def plot_trace(result: dict, path, before: float = 0.3) -> Path:
    """Top: the nozzle's path over the row (odom x, y) with the leaves, the spray spots while the nozzle is open.
    Below: per sprayed leaf, the spot's path relative to its centroid in units of d, from `before` s before the
    nozzle opens to when it closes, with the 0.1 d tolerance."""
    tr = np.array([[r[0], r[1], r[2], *r[3:9], r[9], r[10]] for r in result["trace"]], dtype=float)
    t, open_, leaf_id = tr[:, 0], tr[:, 1] > 0.5, tr[:, 2].astype(int)
    spot, nozzle = tr[:, 3:6], tr[:, 6:9]
    geo = {int(g[0]): np.array(g[1:]) for g in result["leaf_geometry"]}
    rows = {r["leaf_id"]: r for r in result["rows"]}
    spec = result["spec"]
    sprayed = [lid for lid in sorted(geo) if np.any(open_ & (leaf_id == lid))]
    ncols = max(1, min(5, len(sprayed)))
    nrows = 1 + int(np.ceil(len(sprayed) / ncols)) if sprayed else 1
    fig = plt.figure(figsize=(max(10.0, 3 * ncols + 1), 3.4 + 2.6 * (nrows - 1)))
    gs = fig.add_gridspec(nrows, ncols, height_ratios=[1.2] + [1] * (nrows - 1))
    ax = fig.add_subplot(gs[0, :])
    ax.plot(nozzle[:, 0], nozzle[:, 1], color="0.6", lw=0.8, label="nozzle (odom x, y)")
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
        label="spot, spraying",
    )
    for lid, g in geo.items():
        ok = rows.get(lid, {}).get("effective", 0)
        ax.add_patch(plt.Circle((g[0], g[1]), g[3] / 2, color="tab:green" if ok else "tab:red", alpha=0.35))
        ax.annotate(str(lid), (g[0], g[1] + g[3] / 2 + 0.005), ha="center", fontsize=7)
    ax.set_xlabel("odom x (m)")
    ax.set_ylabel("odom y (m)")
    ax.set_title(
        f"{LABELS.get(spec['method'], spec['method'])}, band {spec['band'][0]:.2f}–{spec['band'][1]:.2f} "
        f"m/s, v = {spec['speed']:.3f} m/s, seed {spec['seed']}\n(leaves: green effective, red not)",
        fontsize=9,
    )
    ax.legend(fontsize=7, loc="upper right")
    ax.grid(alpha=0.3)
    for k, lid in enumerate(sprayed):
        a = fig.add_subplot(gs[1 + k // ncols, k % ncols])
        g = geo[lid]
        on = open_ & (leaf_id == lid)
        t_open, t_close = t[on].min(), t[on].max()
        win = (t >= t_open - before) & (t <= t_close) & np.all(np.isfinite(spot), axis=1)
        rel = (spot[:, :2] - g[:2]) / g[3]
        a.plot(rel[win, 0], rel[win, 1], color="0.6", lw=0.8)
        a.plot(np.where(on, rel[:, 0], np.nan), np.where(on, rel[:, 1], np.nan), color="tab:red", lw=1.5)
        a.add_patch(plt.Circle((0, 0), 0.5, fill=False, color="tab:green"))
        a.add_patch(plt.Circle((0, 0), HORIZONTAL_TOLERANCE, fill=False, ls="--", color="k"))
        r = rows.get(lid, {})
        a.set_title(f"leaf {lid}: {'effective' if r.get('effective') else r.get('category', '')}", fontsize=8)
        a.set_xlim(-0.6, 0.6)
        a.set_ylim(-0.6, 0.6)
        a.set_aspect("equal")
        a.tick_params(labelsize=6)
        if k % ncols == 0:
            a.set_ylabel("(spot − centroid) / d", fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return Path(path)


def plot_image_paths(result: dict, path, width: int = 640, height: int = 480) -> Path:
    """Per targeted leaf, the centroid's path in the eye-in-hand image (px) from the first sight to the end of
    its spray, grey while targeting and red while spraying, with s* (the goal that puts the nozzle over the
    centroid at the spray height)."""
    by_leaf: dict[int, list] = {}
    for t, state, leaf_id, x, y, xs, ys in result["image_path"]:
        if leaf_id >= 0:
            by_leaf.setdefault(int(leaf_id), []).append((t, state, x, y, xs, ys))
    rows = {r["leaf_id"]: r for r in result["rows"]}
    leaves = sorted(by_leaf)
    ncols = max(1, min(5, len(leaves)))
    nrows = max(1, int(np.ceil(len(leaves) / ncols)))
    fig, axes = plt.subplots(nrows, ncols, figsize=(3 * ncols + 1, 2.6 * nrows + 0.6), squeeze=False)
    for ax in axes.flat[len(leaves) :]:
        ax.axis("off")
    for ax, lid in zip(axes.flat, leaves, strict=False):
        p = np.array([r[2:] for r in by_leaf[lid]], dtype=float)
        spraying = np.array([r[1] == "SPRAY" for r in by_leaf[lid]])
        ax.plot(p[:, 0], p[:, 1], color="0.6", lw=0.8, marker=".", ms=2)
        ax.plot(np.where(spraying, p[:, 0], np.nan), np.where(spraying, p[:, 1], np.nan), color="tab:red", lw=1.5)
        ax.plot(p[-1, 2], p[-1, 3], "+", color="k", ms=9, mew=1.5)
        ax.plot(p[0, 0], p[0, 1], "o", color="tab:blue", ms=4)
        ax.set_xlim(0, width)
        ax.set_ylim(height, 0)  # image rows grow downwards
        ax.set_aspect("equal")
        ax.tick_params(labelsize=6)
        r = rows.get(lid, {})
        ax.set_title(f"leaf {lid}: {'effective' if r.get('effective') else r.get('category', '')}", fontsize=8)
    spec = result["spec"]
    fig.suptitle(
        f"{LABELS.get(spec['method'], spec['method'])}, v = {spec['speed']:.3f} m/s, seed {spec['seed']}: "
        "leaf centroid in the hand image (px; blue: first sight, red: spraying, +: s*)",
        fontsize=9,
    )
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return Path(path)
