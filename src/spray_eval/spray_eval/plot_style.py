"""What every plot of the repository shares: axis limits from the data, legend size and placement, font sizes.

The limits are plain numpy (tested without matplotlib); the legend helpers take a matplotlib Axes.
"""

from __future__ import annotations

import numpy as np

LEGEND_SIZE = 9  # pt: legends must stay legible in the committed PNGs
LABEL_SIZE = 10  # pt: axis labels
TICK_SIZE = 9  # pt
TITLE_SIZE = 10  # pt: panel titles
MARGIN = 0.08  # fraction of the data's span added on each side


def padded_limits(*values, margin: float = MARGIN, min_span: float = 0.0, default=None) -> tuple[float, float]:
    """(lo, hi) that hold every finite value of `values` (arrays, scalars) with `margin` of the span on each side.

    `min_span` keeps a nearly constant series from being magnified into noise: the span is at least that, centred
    on the data. With no finite value: `default` if given, else ValueError."""
    finite = [np.asarray(v, dtype=float).ravel() for v in values]
    data = np.concatenate(finite) if finite else np.empty(0)
    data = data[np.isfinite(data)]
    if data.size == 0:
        if default is None:
            raise ValueError("padded_limits: no finite value to fit the axis to")
        return float(default[0]), float(default[1])
    if margin < 0 or min_span < 0:
        raise ValueError(f"padded_limits: margin {margin} and min_span {min_span} must be >= 0")
    lo, hi = float(data.min()), float(data.max())
    span = hi - lo
    if span < min_span:
        mid = 0.5 * (lo + hi)
        lo, hi, span = mid - 0.5 * min_span, mid + 0.5 * min_span, min_span
    if span == 0.0:  # one value and no min_span: a span of its own size (or 1) around it
        span = abs(lo) or 1.0
        lo, hi = lo - 0.5 * span, hi + 0.5 * span
    return lo - margin * span, hi + margin * span


def legend_outside(ax, where: str = "right", ncol: int = 1, **kw):
    """A legend beside the axes (`right`: at their top, `right_low`: at their bottom), under them (`below`) or over
    them (`above`), so that it never covers the data."""
    kw.setdefault("fontsize", LEGEND_SIZE)
    kw.setdefault("frameon", False)
    if where == "right":
        return ax.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), borderaxespad=0.0, ncol=ncol, **kw)
    if where == "right_low":  # beside the axes, at their bottom (under a legend placed `right`)
        return ax.legend(loc="lower left", bbox_to_anchor=(1.01, 0.0), borderaxespad=0.0, ncol=ncol, **kw)
    if where == "below":
        return ax.legend(loc="upper center", bbox_to_anchor=(0.5, -0.16), borderaxespad=0.0, ncol=ncol, **kw)
    if where == "above":
        return ax.legend(loc="lower center", bbox_to_anchor=(0.5, 1.01), borderaxespad=0.0, ncol=ncol, **kw)
    raise ValueError(f"legend_outside: where must be right, right_low, below or above, not {where!r}")


def style_axes(ax, title: str | None = None) -> None:
    """Tick and label sizes (and the title) of one panel."""
    ax.tick_params(labelsize=TICK_SIZE)
    ax.xaxis.label.set_size(LABEL_SIZE)
    ax.yaxis.label.set_size(LABEL_SIZE)
    if title is not None:
        ax.set_title(title, fontsize=TITLE_SIZE)


def draw_leaves_from_above(ax, leaves) -> None:
    """Leaves seen from above on axes whose x (metres along the row) and y (a few centimetres across it) have
    their own scales: each leaf a dot at its centre and a cross as long as its diameter d both ways (a circle
    would be drawn as a needle). `leaves`: (id, x, y, d, colour) per leaf."""
    for lid, x, y, d, color in leaves:
        ax.errorbar(x, y, xerr=d / 2, yerr=d / 2, color=color, lw=1.5, capsize=3)
        ax.plot(x, y, "o", color=color, ms=5)
        ax.annotate(str(lid), (x, y + d / 2), xytext=(0, 3), textcoords="offset points", ha="center", fontsize=9)


def row_view_limits(path_x, path_y, leaves) -> tuple[tuple[float, float], tuple[float, float]]:
    """(xlim, ylim) of a view from above of a path along the row and its leaves ((x, y, d) each): both fitted to
    the path and the leaves' extents, y with at least 2 cm of span (a straight path is not magnified into noise)."""
    leaves = [(float(x), float(y), float(d)) for x, y, d in leaves]
    xs = [path_x] + [[x - d / 2, x + d / 2] for x, _, d in leaves]
    ys = [path_y] + [[y - d / 2, y + d / 2] for _, y, d in leaves]
    return (
        padded_limits(*xs, margin=0.02, default=(0.0, 1.0)),
        padded_limits(*ys, min_span=0.02, margin=0.15, default=(-1.0, 1.0)),
    )
