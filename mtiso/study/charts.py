"""Charts of the sphere study: relative error vs radius, one curve per scheme.

One panel per (value type, aux), on log-log axes of the error's magnitude in percent:
errors of smooth surfaces fall as a power of the radius, a straight line there, and
curves of different schemes part where their errors differ. Real values show the mean
over the centre samples of a radius (band: their range); integer values oscillate
with the radius by orders of magnitude, so they show the root mean square over a
window of radii instead, the envelope that says how large the error typically is.
"""

from __future__ import annotations

import io
from collections import defaultdict

import numpy as np

from mtiso.errors import UnavailableError
from mtiso.study.sphere import MC

QUANTITIES = {"volume": "volume_rel_error", "area": "area_rel_error"}
FORMATS = ("png", "svg", "pdf")
RMS_WINDOW = 2.0  # voxels of radius over which integer values' errors are averaged
FLOOR_PERCENT = 1e-4  # errors of exactly 0 are drawn here (a log axis has no 0)
COINCIDE = 0.05  # curves within this fraction of each other everywhere "coincide"
PANEL_SIZE = (6.5, 4.5)  # inches per panel, margins included
# fixed margins (inches) instead of a tight layout, which measured every text twice and
# cost more than drawing the figure: the outer ones hold the tick labels, axis labels
# and the figure title; between panels, a panel title (inner tick labels are hidden)
MARGINS = {"left": 0.85, "right": 0.2, "bottom": 0.6, "top": 0.75, "between_x": 0.35,
           "between_y": 0.45}
DPI = 110


def chart_series(rows, quantity):
    """The study's errors by panel and scheme.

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
        Refined surfaces' rows are a panel of their own, aux ``"<aux> refined"``; the
        marching cubes rows (scheme ``"mc"``) are in every panel of their value type.
    """
    column = QUANTITIES[quantity]
    grouped = defaultdict(lambda: defaultdict(lambda: defaultdict(list)))
    references = [row for row in rows if row["scheme"] == MC]
    for row in rows:
        if row["scheme"] != MC:
            aux = f"{row['aux']} refined" if row.get("refined") else row["aux"]
            grouped[(row["values"], aux)][row["scheme"]][row["radius"]].append(row[column])
    for row in references:
        for value_type, aux in list(grouped):
            if value_type == row["values"]:
                grouped[(value_type, aux)][MC][row["radius"]].append(row[column])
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


def plotted_curve(value_type, radius, mean, low, high):
    """A curve as the chart draws it: ``(radius, y, band_low, band_high)`` of the error's
    magnitude in percent (at least :data:`FLOOR_PERCENT`); for real values the mean's
    magnitude, with the range of the samples' magnitudes as the band; for integer
    values the root mean square of the means within +-RMS_WINDOW / 2 of each radius,
    without a band."""
    if value_type == "int":
        near = np.abs(radius[:, None] - radius[None, :]) <= RMS_WINDOW / 2
        y = np.sqrt((near * mean[None, :] ** 2).sum(axis=1) / near.sum(axis=1))
        return radius, np.maximum(y, FLOOR_PERCENT), None, None
    magnitudes = np.abs(np.stack([low, high]))
    crosses = (low < 0) & (high > 0)  # the band reaches 0 where the samples change sign
    band_low = np.where(crosses, FLOOR_PERCENT, magnitudes.min(axis=0))
    band_high = magnitudes.max(axis=0)
    return (radius, np.maximum(np.abs(mean), FLOOR_PERCENT),
            np.maximum(band_low, FLOOR_PERCENT), np.maximum(band_high, FLOOR_PERCENT))


def coincide(curves) -> bool:
    """True when every curve (``scheme -> (radius, y, ...)`` of :func:`plotted_curve`,
    same radii) is within :data:`COINCIDE` of every other at every radius."""
    ys = np.array([curve[1] for curve in curves.values()])
    return len(ys) > 1 and bool(np.all(ys.max(axis=0) <= (1 + COINCIDE) * ys.min(axis=0)))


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
        One axes per (value type, aux) panel, log-log, one line per scheme labelled with
        its name (see :func:`plotted_curve`); a panel whose curves :func:`coincide` says so.
    """
    plt = pyplot()
    series = chart_series(rows, quantity)
    panels = sorted(series, key=lambda p: (p[0] != "real", p[1] != "linear", p))
    values_types = sorted({p[0] for p in panels}, key=lambda v: v != "real")
    aux_rules = sorted({p[1] for p in panels},
                       key=lambda a: (a.endswith("refined"), not a.startswith("linear")))
    n_rows, n_cols = len(values_types), len(aux_rules)
    fig, axes = plt.subplots(n_rows, n_cols, squeeze=False, sharex=True, sharey=True,
                             figsize=(PANEL_SIZE[0] * n_cols, PANEL_SIZE[1] * n_rows))
    narrow = n_cols == 1  # the title takes two lines
    _adjust(fig, n_rows, n_cols, extra_top=0.2 if narrow else 0.0)
    for (value_type, aux), curves in series.items():
        row, col = values_types.index(value_type), aux_rules.index(aux)
        ax = axes[row][col]
        drawn = {scheme: plotted_curve(value_type, *curve) for scheme, curve in curves.items()}
        for scheme, (radius, y, band_low, band_high) in drawn.items():
            if scheme == MC:  # the reference: the same dashed line in every panel
                ax.plot(radius, y, label="marching cubes", color="0.3", linestyle="--",
                        linewidth=1.2)
                continue
            line, = ax.plot(radius, y, label=scheme, linewidth=1.2)
            if band_low is not None and np.any(band_high > band_low):
                ax.fill_between(radius, band_low, band_high, color=line.get_color(),
                                alpha=0.15, linewidth=0)
        if coincide({k: v for k, v in drawn.items() if k != MC}):
            ax.text(0.03, 0.04, f"all schemes within {COINCIDE:.0%} of each other",
                    transform=ax.transAxes, fontsize=9)
        ax.set_xscale("log")
        ax.set_yscale("log")
        ax.set_title(f"{value_type} values, aux {aux}")
        if row == n_rows - 1:
            ax.set_xlabel("sphere radius (voxels)")
        if col == 0:
            ax.set_ylabel(f"|relative {quantity} error| (%)")
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(title="scheme", fontsize=8, ncol=2)
    fig.suptitle(f"Relative {quantity} error of sphere approximations"
                 + ("\n" if narrow else " ")
                 + f"(integer values: root mean square over {RMS_WINDOW:g} voxels of radius)")
    return fig


def chart_images(rows, formats=("png",)) -> dict:
    """``{"volume_error.png": bytes, "area_error.png": bytes, ...}``: the charts, in each
    of ``formats`` (:data:`FORMATS`)."""
    plt = pyplot()
    images = {}
    for quantity in QUANTITIES:
        fig = study_figure(rows, quantity)
        for kind in formats:
            data = io.BytesIO()
            fig.savefig(data, format=kind, dpi=DPI)
            images[f"{quantity}_error.{kind}"] = data.getvalue()
        plt.close(fig)
    return images
