"""The study's figures fit for a paper: every grid column identifiable, value ranges not driven by a diverged
column (marked instead), legends for the selection and the bounds. Checked on crafted grids whose expected
layout and limits are worked out here."""

from __future__ import annotations

import math

import pytest

matplotlib = pytest.importorskip("matplotlib")
matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

from torchik.study import grid_figures  # noqa: E402


def _ksom_like() -> list[tuple[int, int, dict]]:
    # Maps 4x4 and 6x6 at two degrees, K doubling up to the unit count (a grid that is not a full product).
    hps = []
    for p in (4, 6):
        for d in (1, 2):
            for k in [3, 6, 12, p * p]:
                hps.append({"grid": [p, p], "units": p * p, "degree": d, "K": k})
    return [(j, 0, hp) for j, hp in enumerate(hps)]


def test_layout_puts_every_column_in_its_own_cell():
    cols = _ksom_like()
    layout = grid_figures.grid_layout(cols)
    assert layout.x_key == "K" and layout.x_values == [3, 6, 12, 16, 36] and layout.numeric
    assert layout.groups == ["map 4×4, degree=1", "map 4×4, degree=2", "map 6×6, degree=1", "map 6×6, degree=2"]
    assert len(set(layout.cells)) == len(cols)  # no two columns share a cell: each is identifiable
    assert layout.cells[3] == (0, 3) and layout.cells[-1] == (3, 4)  # 4x4 K=16; 6x6 degree 2 K=36


def test_layout_of_a_one_parameter_grid_and_of_keys_only_some_columns_set():
    one = [(j, 0, {"Q": q}) for j, q in enumerate([2, 3, 5])]
    layout = grid_figures.grid_layout(one)
    assert layout.x_key == "Q" and layout.groups == [""] and layout.cells == [(0, 0), (0, 1), (0, 2)]
    # "trend" only in some columns: x is the width, which every column has, though trend has as many values.
    mixed = [{"Q": 200, "width_factor": w} for w in (2.0, 4.0, 8.0)]
    mixed += [{"Q": 200, "width_factor": w, "trend": t} for w in (2.0, 4.0, 8.0) for t in (2, 4)]
    layout = grid_figures.grid_layout([(j, 0, hp) for j, hp in enumerate(mixed)])
    assert layout.x_key == "width_factor" and layout.groups == ["", "trend=2", "trend=4"]


def test_value_limits_leave_a_diverged_column_off_scale():
    values = [1e-3, 2e-3, 4e-3, 8e-3, 1e4, math.inf, math.nan]
    lo, hi, off = grid_figures.value_limits(values)
    # Upper quartile of the finite positive values [1e-3, 2e-3, 4e-3, 8e-3, 1e4] is 8e-3; 1e4 > 8e-3 * 1e3.
    assert (lo, hi) == (1e-3, 8e-3) and off == [4, 5, 6]
    assert grid_figures.value_limits([math.inf]) == (1.0, 10.0, [0])


@pytest.mark.parametrize("n_groups", [2, grid_figures.MAX_LINES + 1])
def test_a_diverged_column_gets_finite_limits_and_a_legend_entry(n_groups):
    # Q (10 values) along x; one group per width.
    qs = [10 * (i + 1) for i in range(10)]
    cols = [(j, 0, {"width": float(g), "Q": q}) for j, (g, q) in enumerate(
        (g, q) for g in range(1, n_groups + 1) for q in qs)]
    mu = [1e-4 * (1 + j) for j in range(len(cols))]
    mu[1] = 5e3  # one diverged column
    sigma = [v / 10 for v in mu]
    fig = grid_figures.plot_grid("X-tuned", mu, sigma, cols, 0, plt)
    try:
        left = fig.axes[0]
        labels = {t.get_text() for ax in fig.axes for leg in ([ax.get_legend()] if ax.get_legend() else [])
                  for t in leg.get_texts()} | {t.get_text() for leg in fig.legends for t in leg.get_texts()}
        assert any(text.startswith("selected column j*") for text in labels)
        assert any(text.startswith("diverged or failed") for text in labels)
        if n_groups <= grid_figures.MAX_LINES:
            lo, hi = left.get_ylim()
            assert math.isfinite(lo) and math.isfinite(hi) and hi < 5e3 and lo <= 1e-4
            assert left.get_yscale() == "log"
        else:  # a heat map: its colour scale stops below the diverged value
            norm = left.images[0].norm
            assert norm.vmax < 5e3 and norm.vmin == pytest.approx(1e-4)
            assert len(left.get_yticklabels()) == n_groups and len(left.get_xticklabels()) == 10
    finally:
        plt.close(fig)
