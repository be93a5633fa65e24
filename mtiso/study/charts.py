"""Charts of the sphere study: relative error vs radius, one curve per scheme.

One panel per (value type, aux); a symmetric-log y axis in percent keeps the -100 % of
the smallest spheres from flattening the fractions of a percent of the large ones.
"""

from __future__ import annotations

from collections import defaultdict

import numpy as np

from mtiso.errors import UnavailableError

QUANTITIES = {"volume": "volume_rel_error", "area": "area_rel_error"}
LINEAR_THRESHOLD_PERCENT = 1.0  # symlog: linear within +-1 %, logarithmic beyond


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
            radius = np.array(sorted(by_radius))
            errors = [100.0 * np.asarray(by_radius[r]) for r in radius]
            series[panel][scheme] = (radius, np.array([e.mean() for e in errors]),
                                     np.array([e.min() for e in errors]),
                                     np.array([e.max() for e in errors]))
    return series


def _pyplot():
    try:
        import matplotlib
    except ImportError:
        raise UnavailableError("charts", "matplotlib is not installed; install the plot "
                                         "extra: pip install 'mtiso[plot]'") from None
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def study_figure(rows, quantity):
    """A matplotlib figure of one quantity's relative error vs radius.

    Returns
    -------
    matplotlib.figure.Figure
        One axes per (value type, aux) panel, one line per scheme labelled with its name.
    """
    plt = _pyplot()
    series = chart_series(rows, quantity)
    panels = sorted(series, key=lambda p: (p[0] != "real", p[1] != "linear", p))
    values_types = sorted({p[0] for p in panels}, key=lambda v: v != "real")
    aux_rules = sorted({p[1] for p in panels}, key=lambda a: a != "linear")
    fig, axes = plt.subplots(len(values_types), len(aux_rules), squeeze=False, sharex=True,
                             sharey=True, figsize=(6.5 * len(aux_rules), 4.5 * len(values_types)))
    for (value_type, aux), curves in series.items():
        ax = axes[values_types.index(value_type)][aux_rules.index(aux)]
        for scheme, (radius, mean, low, high) in curves.items():
            line, = ax.plot(radius, mean, label=scheme, linewidth=1.2)
            if np.any(high > low):
                ax.fill_between(radius, low, high, color=line.get_color(), alpha=0.15,
                                linewidth=0)
        ax.axhline(0.0, color="black", linewidth=0.6)
        ax.set_yscale("symlog", linthresh=LINEAR_THRESHOLD_PERCENT)
        ax.set_title(f"{value_type} values, aux {aux}")
        ax.set_xlabel("sphere radius (voxels)")
        ax.set_ylabel(f"relative {quantity} error (%)")
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(title="scheme", fontsize=8, ncol=2)
    fig.suptitle(f"Relative {quantity} error of sphere approximations "
                 f"(symmetric log scale, linear within ±{LINEAR_THRESHOLD_PERCENT:g} %)")
    fig.tight_layout()
    return fig


def write_charts(rows, out_dir):
    """Write ``volume_error.png`` and ``area_error.png`` into ``out_dir``; return the paths."""
    plt = _pyplot()
    paths = {}
    for quantity in QUANTITIES:
        fig = study_figure(rows, quantity)
        path = out_dir / f"{quantity}_error.png"
        fig.savefig(path, dpi=110)
        plt.close(fig)
        paths[quantity] = path
    return paths
