"""The plots' axis limits (spray_eval.plot_style) on constructed data: every value inside the axis, filling most of
it; and the plots of a spray run drawn with those limits (the nozzle-path panel once spanned -1.1..0.5 m for data in
-0.33..-0.27 m)."""

import math

import matplotlib
import numpy as np
import pytest

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

from spray_eval import plot_style, run_plots  # noqa: E402


def _fill(lim, lo, hi):
    return (hi - lo) / (lim[1] - lim[0])


@pytest.mark.parametrize(
    "data",
    [
        np.linspace(-0.33, -0.27, 50),  # the lateral path of a spray run, m
        np.array([493.0, 582.0, 262.0, 700.0]),  # features, px
        np.array([-0.72, 0.0, -0.3, 0.01]),  # velocities, m/s
        np.array([1e6, 1e6 + 1.0]),  # a small span far from zero
    ],
)
def test_limits_hold_the_data_and_fill_most_of_the_axis(data):
    lo, hi = plot_style.padded_limits(data)
    assert lo < data.min() and data.max() < hi
    # The margin on each side is MARGIN of the span: the data fill 1 / (1 + 2 MARGIN) of the axis.
    assert _fill((lo, hi), data.min(), data.max()) == pytest.approx(1 / (1 + 2 * plot_style.MARGIN))
    assert _fill((lo, hi), data.min(), data.max()) > 0.8


def test_limits_over_several_series_ignore_nan_and_inf():
    a = np.array([0.1, np.nan, 0.4])
    b = np.array([-0.2, np.inf, -np.inf])
    lo, hi = plot_style.padded_limits(a, b, 0.0, margin=0.1)
    assert (lo, hi) == pytest.approx((-0.2 - 0.06, 0.4 + 0.06))


def test_min_span_centres_a_nearly_constant_series():
    data = np.array([-0.300, -0.301, -0.299])
    lo, hi = plot_style.padded_limits(data, min_span=0.02, margin=0.0)
    assert (lo, hi) == pytest.approx((-0.31, -0.29))
    # A single value without min_span still gets a span (no zero-width axis).
    lo, hi = plot_style.padded_limits([2.0])
    assert lo < 2.0 < hi and math.isfinite(lo) and math.isfinite(hi)


def test_no_finite_value_is_an_error_unless_a_default_is_given():
    with pytest.raises(ValueError, match="no finite value"):
        plot_style.padded_limits([np.nan], [])
    assert plot_style.padded_limits([np.nan], default=(0, 640)) == (0.0, 640.0)
    with pytest.raises(ValueError, match="must be >= 0"):
        plot_style.padded_limits([1.0, 2.0], margin=-0.1)


def test_legend_placement_is_checked():
    fig, ax = plt.subplots()
    ax.plot([0, 1], label="x")
    for where in ("right", "right_low", "below", "above"):
        assert plot_style.legend_outside(ax, where).get_texts()[0].get_fontsize() >= 9
    with pytest.raises(ValueError, match="where must be"):
        plot_style.legend_outside(ax, "inside")
    plt.close(fig)


def _row(n=4, seed=3):
    """A path 6 m along the row and 6 cm across it, and leaves on it, like a spray run's."""
    rng = np.random.default_rng(seed)
    x = np.linspace(0.1, 6.0, 600)
    y = -0.30 + 0.03 * np.sin(x * 3)
    leaves = [
        (float(px), float(-0.30 + rng.uniform(-0.02, 0.02)), float(rng.uniform(0.03, 0.05)))
        for px in np.linspace(1.0, 5.5, n)
    ]
    return x, y, leaves


def test_row_view_fits_the_path_and_the_leaves():
    x, y, leaves = _row()
    (x0, x1), (y0, y1) = plot_style.row_view_limits(x, y, leaves)
    ys = np.concatenate([y, [ly - d / 2 for _, ly, d in leaves], [ly + d / 2 for _, ly, d in leaves]])
    xs = np.concatenate([x, [lx - d / 2 for lx, _, d in leaves], [lx + d / 2 for lx, _, d in leaves]])
    assert y0 < ys.min() and ys.max() < y1 and x0 < xs.min() and xs.max() < x1
    assert _fill((y0, y1), ys.min(), ys.max()) > 0.7  # not -1.1..0.5 m for 6 cm of data
    assert _fill((x0, x1), xs.min(), xs.max()) > 0.9


def test_spray_run_nozzle_path_axes_fit_the_data(tmp_path, monkeypatch):
    x, y, leaves = _row()
    z = np.full_like(x, 0.22)
    results = {
        "leaves": [
            {"id": i, "position": [lx, ly, 0.1], "d": d, "h": 0.22, "sprayed": True, "effective": i != 1}
            for i, (lx, ly, d) in enumerate(leaves)
        ]
    }
    track = {"t": x / 0.1, "xyz": np.column_stack([x, y, z]), "open": (x % 1.0) < 0.05}
    seen = {}
    savefig = matplotlib.figure.Figure.savefig

    def keep_axes(fig, *a, **kw):
        seen["axes"] = [(ax.get_xlim(), ax.get_ylim()) for ax in fig.axes]
        return savefig(fig, *a, **kw)

    monkeypatch.setattr(matplotlib.figure.Figure, "savefig", keep_axes)
    path = run_plots.plot_nozzle_path(results, track, tmp_path / "nozzle_path.png")
    assert path.stat().st_size > 10_000
    (top_x, top_y), (_, height_y) = seen["axes"]
    assert top_y[0] > -0.40 and top_y[1] < -0.20  # the lateral panel spans centimetres, as the data
    assert top_y[0] < y.min() and y.max() < top_y[1]
    assert top_x[0] < x.min() and x.max() < top_x[1]
    assert height_y[0] < 0.22 * 0.95 and 0.22 * 1.05 < height_y[1] < 0.3
