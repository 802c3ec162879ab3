"""The validation-MSE figure of one model's grid (the study's Figures 22–23): the mean μj and the standard
deviation σj of the validation MSE over the runs of every grid column j, for the study's models and their
tuned variants.

A grid over one hyper-parameter is drawn against its values. A grid over several is laid out over its axes
(:func:`grid_layout`): the hyper-parameter with the most values runs along x, and every combination of the
others is one line (up to ``MAX_LINES``) or one row of a heat map, so that every column is identifiable
without a long axis of rotated strings. Columns that diverged or failed (:func:`value_limits`) do not set the
value range: they are drawn at its edge with a marker of their own. matplotlib is passed in by the caller.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

__all__ = ["GridLayout", "grid_layout", "value_limits", "plot_grid", "MAX_LINES", "OFF_SCALE_FACTOR"]

#: Most combinations drawn as lines; a grid with more is drawn as a heat map.
MAX_LINES = 8
#: A column whose value exceeds the upper quartile of the finite values by this factor is off scale.
OFF_SCALE_FACTOR = 1e3


@dataclass(frozen=True)
class GridLayout:
    """Where each column of a grid goes in its figure.

    Attributes:
        x_key: The hyper-parameter along x (``None`` for a grid of one column).
        x_label: Its axis label.
        x_values: Its distinct values, sorted.
        numeric: Whether they are numbers (a real axis) rather than labels.
        groups: One label per combination of the other varying hyper-parameters (``[""]`` if none).
        cells: Per column j, ``(group index, x index)``.
    """

    x_key: str | None
    x_label: str
    x_values: list
    numeric: bool
    groups: list[str]
    cells: list[tuple[int, int]]


def _plain(value):
    return tuple(value) if isinstance(value, list) else value


def _text(key: str, value) -> str:
    if isinstance(value, (list, tuple)):
        return "×".join(str(v) for v in value)
    return f"{key}={value:.3g}" if isinstance(value, float) else f"{key}={value}"


def _number(value) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool)


def grid_layout(columns: list[tuple[int, int, dict]]) -> GridLayout:
    """Lay a grid's columns out over its varying hyper-parameters.

    Args:
        columns: The ξ-matrix columns ``(fit point index, variant index, hyper-parameters)``.

    Returns:
        The layout: x is the varying hyper-parameter with the most distinct values (the later one on a tie);
        the groups are the combinations of the other varying ones, in grid order. A map's unit count stands
        for its P×P grid.
    """
    hps = [dict(c[2]) for c in columns]
    for hp in hps:
        if "units" in hp:
            hp.pop("grid", None)  # the unit count and the square grid say the same thing
    keys = list(dict.fromkeys(k for hp in hps for k in hp))
    distinct = {k: list(dict.fromkeys(_plain(hp.get(k)) for hp in hps)) for k in keys}
    varying = [k for k in keys if len(distinct[k]) > 1]
    if not varying:
        return GridLayout(None, "grid column", [0], True, [""], [(0, 0)] * len(columns))
    # x: a hyper-parameter every column has (a key that only some columns set would put "None" on the axis),
    # the one with the most values, the later one on a tie.
    everywhere = [k for k in varying if all(k in hp for hp in hps)] or varying
    most = max(len(distinct[k]) for k in everywhere)
    x_key = [k for k in everywhere if len(distinct[k]) == most][-1]
    values = distinct[x_key]
    numeric = all(_number(v) for v in values)
    x_values = sorted(values) if numeric else values
    others = [k for k in varying if k != x_key]

    def label(c: dict, hp: dict) -> str:
        parts = []
        for k in others:
            if k == "units":
                parts.append(f"map {_text('grid', c['grid'])}" if "grid" in c else f"{hp[k]} units")
            elif k in hp:
                parts.append(_text(k, hp[k]))
        return ", ".join(parts)

    labels = [label(c[2], hp) for c, hp in zip(columns, hps)]
    groups = list(dict.fromkeys(labels))
    cells = [(groups.index(lab), x_values.index(_plain(hp.get(x_key)))) for lab, hp in zip(labels, hps)]
    x_label = {"units": "map units (P×P)", "K": "K"}.get(x_key, x_key)
    return GridLayout(x_key, x_label, x_values, numeric, groups, cells)


def value_limits(values: list[float]) -> tuple[float, float, list[int]]:
    """Log-axis limits that the columns which diverged or failed do not set.

    A value is off scale when it is not finite (a failed column), not positive, or above
    ``OFF_SCALE_FACTOR`` times the upper quartile of the finite positive values.

    Args:
        values: One value per column (μj or σj).

    Returns:
        ``(lo, hi, off)``: the smallest and largest value on scale (both finite and positive; ``(1, 10)`` when
        none is) and the indices of the off-scale columns.
    """
    good = sorted(v for v in values if v is not None and math.isfinite(v) and v > 0)
    if not good:
        return 1.0, 10.0, list(range(len(values)))
    q3 = good[min(len(good) - 1, (3 * len(good)) // 4)]
    cap = q3 * OFF_SCALE_FACTOR
    off = [j for j, v in enumerate(values) if v is None or not math.isfinite(v) or v <= 0 or v > cap]
    on = [v for j, v in enumerate(values) if j not in set(off)]
    lo, hi = min(on), max(on)
    return lo, (hi if hi > lo else lo * 10), off


def plot_grid(name: str, mu: list[float], sigma: list[float], columns: list[tuple[int, int, dict]], j_star: int,
              plt):
    """The figure ``val_mse_<name>``: μj (left) and σj (right) over the grid, the selected column j* marked.

    Args:
        name: The model's record name (a study model's or a tuned variant's, ``<model>-tuned``).
        mu: μj per column (NaN or inf where every run failed).
        sigma: σj per column.
        columns: The ξ-matrix columns.
        j_star: The selected column.
        plt: ``matplotlib.pyplot`` (Agg backend).

    Returns:
        The figure.
    """
    layout = grid_layout(columns)
    heat = len(layout.groups) > MAX_LINES or not layout.numeric
    if heat:
        rows, cols = len(layout.groups), len(layout.x_values)
        fig, axes = plt.subplots(1, 2, figsize=(max(9.0, 2 * (3.0 + 0.3 * cols)), 1.6 + 0.3 * rows))
    else:
        fig, axes = plt.subplots(1, 2, figsize=(10, 3.6))
    for ax, values, what in ((axes[0], mu, "mean validation MSE μj"), (axes[1], sigma, "std σj")):
        symbol = what.split()[-1]
        if heat:
            _heat_map(fig, ax, layout, values, j_star, symbol, row_labels=ax is axes[0])
        else:
            _lines(ax, layout, values, j_star, symbol)
        ax.set_title(f"{name}: {what}", fontsize=10)
    if not heat:  # one legend for both panels: the groups, the selection and, where any, the off-scale marker
        entries = {}
        for ax in axes:
            for handle, label in zip(*ax.get_legend_handles_labels()):
                entries.setdefault(label, handle)
        fig.legend(list(entries.values()), list(entries), fontsize=7, loc="upper center",
                   ncol=min(4, len(entries)), bbox_to_anchor=(0.5, 0.0), frameon=False)
    return fig


def _lines(ax, layout: GridLayout, values: list[float], j_star: int, symbol: str) -> None:
    lo, hi, off = value_limits(values)
    log = lo > 0 and not (len(off) == len(values))
    top = hi * 1.6 if log else hi
    marked = False
    for g, group in enumerate(layout.groups):
        js = [j for j, (gi, _) in enumerate(layout.cells) if gi == g]
        xs = [layout.x_values[layout.cells[j][1]] for j in js]
        ys = [values[j] if j not in off else math.nan for j in js]
        # Marker and dash per group too: groups with equal values (e.g. a cutoff that cuts nothing) overlap.
        ax.plot(xs, ys, marker=".o^sv"[g % 5], ms=3 if g % 5 == 0 else 4, mfc="none" if g % 5 else None,
                ls=("-", "--", ":", "-.")[g % 4], lw=1, color=f"C{g % 10}", label=group or None)
        bad = [x for x, j in zip(xs, js) if j in off]
        if bad:
            ax.plot(bad, [top] * len(bad), "^", color=f"C{g % 10}", ms=6, clip_on=False,
                    label=None if marked else "diverged or failed (off scale, drawn at the top)")
            marked = True
    sel_x = layout.x_values[layout.cells[j_star][1]]
    sel_y = values[j_star] if j_star not in off else top
    ax.plot([sel_x], [sel_y], "*", color="r", ms=11, mec="k", mew=0.5, zorder=5,
            label=f"selected column j*{': ' + layout.groups[layout.cells[j_star][0]] if layout.groups[0] else ''}")
    if log:
        ax.set_yscale("log")
        ax.set_ylim(lo / 1.6, top * 1.3 if off else top)
    xs_all = [x for x in layout.x_values if _number(x)]
    if xs_all and min(xs_all) > 0 and max(xs_all) / min(xs_all) >= 30:
        ax.set_xscale("log")
    ax.set(xlabel=layout.x_label, ylabel=f"{symbol} (rad²)")
    ax.grid(True, which="major", lw=0.3, alpha=0.5)


def _fmt(value) -> str:
    if isinstance(value, float):
        return f"{value:.3g}"
    if isinstance(value, tuple):
        return "×".join(map(str, value))
    return str(value)


def _heat_map(fig, ax, layout: GridLayout, values: list[float], j_star: int, symbol: str, *,
              row_labels: bool) -> None:
    import matplotlib
    from matplotlib.colors import LogNorm
    from matplotlib.lines import Line2D
    from matplotlib.patches import Rectangle

    lo, hi, off = value_limits(values)
    rows, cols = len(layout.groups), len(layout.x_values)
    grid = [[math.nan] * cols for _ in range(rows)]
    for j, (g, x) in enumerate(layout.cells):
        grid[g][x] = hi if j in off else values[j]
    # Grey: no such column in the grid (e.g. a K above a small map's unit count).
    cmap = matplotlib.colormaps["viridis"].with_extremes(bad="0.9")
    image = ax.imshow(grid, norm=LogNorm(vmin=lo, vmax=hi), cmap=cmap, aspect="auto", interpolation="nearest")
    for j in off:
        g, x = layout.cells[j]
        ax.plot(x, g, "x", color="w", ms=7, mew=1.5)
    g, x = layout.cells[j_star]
    ax.add_patch(Rectangle((x - 0.5, g - 0.5), 1, 1, fill=False, ec="r", lw=2))
    ax.set_xticks(range(cols), [_fmt(v) for v in layout.x_values], fontsize=7,
                  rotation=45 if max(len(_fmt(v)) for v in layout.x_values) > 4 else 0)
    # The two panels share their rows: only the left one names them.
    ax.set_yticks(range(rows), layout.groups if row_labels else [], fontsize=7)
    ax.set_xlabel(layout.x_label)
    bar = fig.colorbar(image, ax=ax, fraction=0.05, pad=0.02)
    bar.set_label(f"{symbol} (rad²)", fontsize=8)
    handles = [Line2D([], [], marker="s", ls="", mfc="none", mec="r", mew=2, ms=9, label="selected column j*")]
    if off:
        handles.append(Line2D([], [], marker="x", ls="", color="k", mew=1.5,
                              label="diverged or failed (off scale)"))
    ax.legend(handles=handles, fontsize=7, loc="upper center", bbox_to_anchor=(0.5, -0.12 - 0.4 / max(rows, 1)),
              ncol=len(handles), frameon=False)
