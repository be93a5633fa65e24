"""Charts of the sphere study: relative error vs radius, one curve per scheme.

One panel per (value type, aux); a symmetric-log y axis in percent keeps the -100 % of
the smallest spheres from flattening the fractions of a percent of the large ones.
"""

from __future__ import annotations

import io
from collections import defaultdict

import numpy as np

from mtiso.errors import UnavailableError

QUANTITIES = {"volume": "volume_rel_error", "area": "area_rel_error"}
LINEAR_THRESHOLD_PERCENT = 1.0  # symlog: linear within +-1 %, logarithmic beyond
PANEL_SIZE = (6.5, 4.5)  # inches per panel, margins included
# fixed margins (inches) instead of a tight layout, which measured every text twice and
# cost more than drawing the figure: the outer ones hold the tick labels, axis labels
# and the figure title; between panels, a panel title (inner tick labels are hidden)
MARGINS = {"left": 0.85, "right": 0.2, "bottom": 0.6, "top": 0.75, "between_x": 0.35,
           "between_y": 0.45}
DPI = 110


def chart_series(rows, quantity):
    """The curves of one chart, as the plot draws them.

    Parameters
    ----------
    rows : list of dict
        Study rows (see :data:`mtiso.study.sphere.COLUMNS`).
    quantity : {"volume", "area"}

    Returns
    -------
    dict
        ``(values, aux) -> {scheme: (radius, mean, low, high)}``, arrays of shape (n,):
        relative error in percent, mean and range over the centre samples of a radius.
    """
    column = QUANTITIES[quantity]
    grouped = defaultdict(lambda: defaultdict(lambda: defaultdict(list)))
    for row in rows:
        grouped[(row["values"], row["aux"])][row["scheme"]][row["radius"]].append(row[column])
    series = {}
    for panel, by_scheme in grouped.items():
        series[panel] = {}
        for scheme, by_radius in by_scheme.items():
            radius = sorted(by_radius)
            errors = [[100.0 * e for e in by_radius[r]] for r in radius]
            series[panel][scheme] = (np.array(radius),
                                     np.array([sum(e) / len(e) for e in errors]),
                                     np.array([min(e) for e in errors]),
                                     np.array([max(e) for e in errors]))
    return series


def pyplot():
    """matplotlib.pyplot on the Agg backend (no display), or UnavailableError naming
    the extra that installs it."""
    try:
        import matplotlib
    except ImportError:
        raise UnavailableError("charts", "matplotlib is not installed; install the plot "
                                         "extra: pip install 'mtiso[plot]'") from None
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _percent_ticks(value, _position):
    """A y tick label: the percentage as a plain number (no mathtext to lay out)."""
    return f"{value:g}".replace("-", "\N{MINUS SIGN}")


def _adjust(fig, n_rows, n_cols, extra_top=0.0):
    """Place the panels with the fixed :data:`MARGINS` (``extra_top`` inches more on top)."""
    width, height = fig.get_size_inches()
    top = MARGINS["top"] + extra_top
    panel_w = (width - MARGINS["left"] - MARGINS["right"]
               - (n_cols - 1) * MARGINS["between_x"]) / n_cols
    panel_h = (height - MARGINS["bottom"] - top
               - (n_rows - 1) * MARGINS["between_y"]) / n_rows
    fig.subplots_adjust(left=MARGINS["left"] / width, right=1 - MARGINS["right"] / width,
                        bottom=MARGINS["bottom"] / height, top=1 - top / height,
                        wspace=MARGINS["between_x"] / panel_w,
                        hspace=MARGINS["between_y"] / panel_h)


def study_figure(rows, quantity):
    """A matplotlib figure of one quantity's relative error vs radius.

    Returns
    -------
    matplotlib.figure.Figure
        One axes per (value type, aux) panel, one line per scheme labelled with its name.
    """
    plt = pyplot()
    series = chart_series(rows, quantity)
    panels = sorted(series, key=lambda p: (p[0] != "real", p[1] != "linear", p))
    values_types = sorted({p[0] for p in panels}, key=lambda v: v != "real")
    aux_rules = sorted({p[1] for p in panels}, key=lambda a: a != "linear")
    n_rows, n_cols = len(values_types), len(aux_rules)
    fig, axes = plt.subplots(n_rows, n_cols, squeeze=False, sharex=True, sharey=True,
                             figsize=(PANEL_SIZE[0] * n_cols, PANEL_SIZE[1] * n_rows))
    narrow = n_cols == 1  # the title takes two lines
    _adjust(fig, n_rows, n_cols, extra_top=0.2 if narrow else 0.0)
    for (value_type, aux), curves in series.items():
        row, col = values_types.index(value_type), aux_rules.index(aux)
        ax = axes[row][col]
        for scheme, (radius, mean, low, high) in curves.items():
            line, = ax.plot(radius, mean, label=scheme, linewidth=1.2)
            if np.any(high > low):
                ax.fill_between(radius, low, high, color=line.get_color(), alpha=0.15,
                                linewidth=0)
        ax.axhline(0.0, color="black", linewidth=0.6)
        ax.set_yscale("symlog", linthresh=LINEAR_THRESHOLD_PERCENT)
        ax.yaxis.set_major_formatter(_percent_ticks)  # plain 100, 10, 1, 0, -1, ...
        ax.set_title(f"{value_type} values, aux {aux}")
        if row == n_rows - 1:
            ax.set_xlabel("sphere radius (voxels)")
        if col == 0:
            ax.set_ylabel(f"relative {quantity} error (%)")
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(title="scheme", fontsize=8, ncol=2)
    fig.suptitle(f"Relative {quantity} error of sphere approximations"
                 + ("\n" if narrow else " ")
                 + f"(symmetric log scale, linear within ±{LINEAR_THRESHOLD_PERCENT:g} %)")
    return fig


def chart_images(rows) -> dict:
    """``{"volume_error.png": png_bytes, "area_error.png": png_bytes}``: the charts."""
    plt = pyplot()
    images = {}
    for quantity in QUANTITIES:
        fig = study_figure(rows, quantity)
        png = io.BytesIO()
        fig.savefig(png, format="png", dpi=DPI)
        plt.close(fig)
        images[f"{quantity}_error.png"] = png.getvalue()
    return images
