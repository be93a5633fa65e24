"""The validation of the a-posteriori error estimate (:mod:`mtiso.analysis.estimate`) on
shapes of known truth: the case generator, the scoring, the table and the chart of
``mtiso study estimate`` and ``benchmarks/validate_estimate.py``.

Each case is an analytic field sampled on a lattice of unit voxels with the object at a
sub-voxel position: a sphere, an ellipsoid and a torus (randomly rotated; analytic
volume and area), and two folded shapes: a gyroid network inside a ball and a sum of
Gaussian blobs, whose truth is Richardson's extrapolation of :func:`mtiso.measure` of
the same field sampled 2x and 4x finer (errors of O(h^2): ``(4 M4 - M2) / 3``). The
values are the real field (float32), its rounding to integers at
:data:`INT_STEPS` steps a voxel of distance (int16), or the real field with Gaussian
noise of :data:`NOISE` voxel of distance. The true error of a mesh is ``(mesh - truth) /
truth``; a case hits when the estimate is within :data:`HIT` of it (relative to it), and
has the right sign when both have it.
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass

import numpy as np

from mtiso.extract import extract, measure

FAMILIES = ("sphere", "ellipsoid", "torus", "gyroid", "blobs")
ANALYTIC = ("sphere", "ellipsoid", "torus")
VALUES = ("real", "int", "noisy")
SIZES = (4.0, 6.0, 9.0)  # the object's scale in voxels (a sphere's radius)
INT_STEPS = 16  # integer steps per voxel of distance of the rounded fields
NOISE = 0.02  # the noise's standard deviation, in voxels of distance
HIT = 0.25  # the goal: within 25 % of the true error ...
MIN_THICKNESS = 3.0  # ... for objects at least this many voxels thick
MARGIN = 3  # voxels between the object and the border
COLUMNS = ("family", "size", "position", "values", "scheme", "aux", "thickness", "faces",
           "true_volume_error", "est_volume_error", "cal_volume_error",
           "true_area_error", "est_area_error", "cal_area_error", "trustworthy", "reasons")


@dataclass
class Field:
    """An analytic field: inside is ``value(points) >= 0``; points in voxel units."""

    family: str
    size: float
    centre: np.ndarray
    extent: np.ndarray  # the half-size of the box that holds the object
    value: object  # callable, (P, 3) -> (P,)
    truth: tuple | None  # (volume, area), when analytic
    thickness: float  # the object's design thickness (voxels)


def _rotation(rng):
    """A uniformly random rotation matrix."""
    q, r = np.linalg.qr(rng.standard_normal((3, 3)))
    q *= np.sign(np.diag(r))
    return q if np.linalg.det(q) > 0 else -q


def ellipsoid_area(a, b, c):
    """The surface area of the ellipsoid of semi-axes a, b, c (Legendre's form)."""
    from scipy.special import ellipeinc, ellipkinc

    a, b, c = sorted((float(a), float(b), float(c)), reverse=True)
    if a == c:
        return 4.0 * math.pi * a * a
    phi = math.acos(c / a)
    m = (a * a * (b * b - c * c)) / (b * b * (a * a - c * c))
    s = math.sin(phi)
    return 2.0 * math.pi * (c * c + a * b / s * (ellipeinc(phi, m) * s * s
                                                   + ellipkinc(phi, m) * math.cos(phi) ** 2))


def make_field(family, size, rng) -> Field:
    """The field of one shape of scale ``size`` voxels, its random parts from ``rng``."""
    centre = np.zeros(3)
    if family == "sphere":
        r = size
        return Field(family, size, centre, np.full(3, r),
                     lambda p: r - np.sqrt(np.einsum("ij,ij->i", p, p)),
                     (4.0 / 3.0 * math.pi * r ** 3, 4.0 * math.pi * r ** 2), 2.0 * r)
    if family == "ellipsoid":
        axes = size * np.array([1.0, 0.75, 0.5]) * 1.2
        rot = _rotation(rng)
        small = axes.min()

        def value(p):
            q = (p @ rot) / axes
            return small * (1.0 - np.sqrt(np.einsum("ij,ij->i", q, q)))

        a, b, c = axes
        return Field(family, size, centre, np.full(3, axes.max()), value,
                     (4.0 / 3.0 * math.pi * a * b * c, ellipsoid_area(a, b, c)), 2.0 * small)
    if family == "torus":
        big, small = 1.1 * size, 0.45 * size
        rot = _rotation(rng)

        def value(p):
            q = p @ rot
            ring = np.sqrt(q[:, 0] ** 2 + q[:, 1] ** 2) - big
            return small - np.sqrt(ring ** 2 + q[:, 2] ** 2)

        return Field(family, size, centre, np.full(3, big + small), value,
                     (2.0 * math.pi ** 2 * big * small ** 2, 4.0 * math.pi ** 2 * big * small),
                     2.0 * small)
    if family == "gyroid":
        # the network G >= 0.3 of period 4 size / 3, inside a ball of radius 2 size, closed
        # smoothly by the envelope
        period, radius = 4.0 * size / 3.0, 2.0 * size
        k = 2.0 * math.pi / period
        shift = rng.uniform(0, period, 3)

        def value(p):
            x, y, z = ((p + shift) * k).T
            g = np.sin(x) * np.cos(y) + np.sin(y) * np.cos(z) + np.sin(z) * np.cos(x)
            w = np.exp(-(np.einsum("ij,ij->i", p, p) / radius ** 2) ** 4)
            return (g - 0.3) * w + (w - 1.0) * 1.3

        return Field(family, size, centre, np.full(3, 1.1 * radius), value, None,
                     0.39 * period)  # the largest inscribed ball's diameter, measured
    if family == "blobs":
        # 6 Gaussian blobs in a ball of radius 1.2 size, level 1/2 of a lone blob's peak
        sigma = 0.6 * size
        centres = rng.standard_normal((6, 3)) * 0.5 * size

        def value(p):
            d2 = ((p[:, None, :] - centres[None]) ** 2).sum(axis=2)
            return np.exp(-d2 / (2 * sigma ** 2)).sum(axis=1) - 0.5

        reach = np.abs(centres).max() + 2.5 * sigma
        return Field(family, size, centre, np.full(3, reach), value, None,
                     2.0 * sigma * math.sqrt(2.0 * math.log(2.0)))
    raise ValueError(f"family must be one of {FAMILIES}, got {family!r}")


def sample(field, offset, *, finer=1, dtype=np.float64):
    """The field on a lattice of ``1 / finer`` voxel with the object's centre at
    ``offset`` (in voxels) from a lattice point: an array of values and its spacing (the
    lattice's origin at the array's index 0). Evaluated a layer at a time."""
    half = np.ceil(field.extent + MARGIN)
    counts = (2 * half * finer + 1).astype(int)
    axes = [np.arange(n) / finer - h - o for n, h, o in zip(counts, half, offset)]
    out = np.empty(tuple(counts), dtype=dtype)
    plane = np.empty((counts[1] * counts[2], 3))
    plane[:, 1] = np.repeat(axes[1], counts[2])
    plane[:, 2] = np.tile(axes[2], counts[1])
    for i, x in enumerate(axes[0]):
        plane[:, 0] = x
        out[i] = field.value(plane).reshape(counts[1], counts[2])
    return out, (1.0 / finer,) * 3


def field_gradient_scale(field, data):
    """The field's typical gradient (value per voxel) at its level set: for scaling the
    rounding and the noise to voxels of distance."""
    g = np.gradient(data)
    norm = np.sqrt(sum(x * x for x in g))
    near = np.abs(data) < 0.5 * np.percentile(norm, 90)
    return float(np.median(norm[near])) if near.any() else 1.0


def finer_truth(field, offset, scheme="6"):
    """(volume, area) by Richardson's extrapolation of the field measured 2x and 4x finer."""
    results = []
    for finer in (2, 4):
        data, spacing = sample(field, offset, finer=finer, dtype=np.float32)
        results.append(measure(data, 0.0, scheme=scheme, spacing=spacing))
    (v2, a2, _), (v4, a4, _) = results
    return (4.0 * v4 - v2) / 3.0, (4.0 * a4 - a2) / 3.0


def values_of(data, kind, scale, rng):
    """The sampled field as ``kind`` values: real (float32), int (rounded, int16) or noisy."""
    if kind == "real":
        return data.astype(np.float32)
    if kind == "int":
        return np.clip(np.rint(data * (INT_STEPS / scale)), -32768, 32767).astype(np.int16)
    if kind == "noisy":
        return (data + rng.normal(0.0, NOISE * scale, data.shape)).astype(np.float32)
    raise ValueError(f"values must be one of {VALUES}, got {kind!r}")


def run_cases(*, families=FAMILIES, sizes=SIZES, positions=3, values=VALUES,
              schemes=(("6", "linear"), ("24", "cubic")), seed=0, progress=None):
    """Run the validation: every family x size x sub-voxel position x value type x
    (scheme, aux), each scored against its truth.

    Returns
    -------
    list of dict
        One row per case, with the :data:`COLUMNS`; errors are fractions.
    """
    from mtiso.analysis import calibration
    from mtiso.analysis.estimate import estimate_errors

    rng = np.random.default_rng(seed)
    rows = []
    for family in families:
        for size in sizes:
            for position in range(positions):
                field = make_field(family, size, rng)
                offset = rng.random(3)
                coarse, _ = sample(field, offset)
                truth = field.truth if field.truth is not None else finer_truth(field, offset)
                scale = field_gradient_scale(field, coarse)
                for kind in values:
                    data = values_of(coarse, kind, scale, rng)
                    level = 0.0
                    for scheme, aux in schemes:
                        with warnings.catch_warnings():
                            warnings.simplefilter("ignore", UserWarning)
                            surface = extract(data, level, scheme=scheme, aux=aux)
                        est = estimate_errors(data, surface, components=False)
                        mesh_volume, mesh_area = est["volume"], est["area"]
                        radius = (3.0 * abs(mesh_volume) / (4.0 * math.pi)) ** (1.0 / 3.0)
                        cal = calibration.estimate(
                            calibration.calibration_table(surface.scheme, aux), radius)
                        rows.append({
                            "family": family, "size": size, "position": position,
                            "values": kind, "scheme": surface.scheme, "aux": aux,
                            "thickness": field.thickness, "faces": len(surface.faces),
                            "true_volume_error": mesh_volume / truth[0] - 1.0,
                            "est_volume_error": est["volume_rel_error"],
                            "cal_volume_error": cal["volume_bias"],
                            "true_area_error": mesh_area / truth[1] - 1.0,
                            "est_area_error": est["area_rel_error"],
                            "cal_area_error": cal["area_bias"],
                            "trustworthy": est["trustworthy"],
                            "reasons": "; ".join(est["reasons"]),
                        })
                        if progress:
                            progress(rows[-1])
    return rows


def score(rows, *, by=("family",), quantity="volume", estimator="est", min_thickness=None):
    """Hit rates per group: the share of cases whose ``estimator`` ("est", the estimate,
    or "cal", the sphere calibration) is within :data:`HIT` of the true error, and the
    share with its sign; and the median of |estimated / true - 1|.

    Returns
    -------
    dict
        ``{group key (tuple): {"cases", "within", "sign", "median_miss"}}``, and the key
        ``("all",)`` over every row.
    """
    groups = {}
    for row in rows:
        if min_thickness is not None and row["thickness"] < min_thickness:
            continue
        for key in (tuple(row[k] for k in by), ("all",)):
            groups.setdefault(key, []).append(row)
    out = {}
    for key, members in groups.items():
        true = np.array([r[f"true_{quantity}_error"] for r in members])
        est = np.array([np.nan if r[f"{estimator}_{quantity}_error"] is None
                        else r[f"{estimator}_{quantity}_error"] for r in members])
        miss = np.abs(est - true)
        out[key] = {"cases": len(members),
                    "within": float(np.mean(miss <= HIT * np.abs(true))),
                    "sign": float(np.mean(np.sign(est) == np.sign(true))),
                    "median_miss": float(np.nanmedian(miss / np.abs(true)))}
    return out


CSV_NAME = "estimate_validation.csv"
CHART_STEM = "estimate_validation"


def csv_text(rows) -> str:
    """Validation rows as CSV with the header :data:`COLUMNS` (floats with 17 digits)."""
    from mtiso.study import csv_text as rows_csv

    return rows_csv(rows, COLUMNS)


def table_text(rows, min_thickness=MIN_THICKNESS) -> str:
    """The hit rates per family (and over all) of the estimate and of the sphere
    calibration, for volume and area, over the objects at least ``min_thickness`` voxels
    thick (None: all): "within" is the share within :data:`HIT` of the true error,
    "miss" the median of |estimated / true - 1|."""
    out = [f"{'family':10} {'cases':>5}  {'vol within':>10} {'vol sign':>8} "
           f"{'vol miss':>8}  {'area within':>11} {'area sign':>9} {'area miss':>9}  "
           f"{'cal vol within':>14} {'cal vol miss':>12} {'cal area miss':>13}"]
    scores = {(q, e): score(rows, quantity=q, estimator=e, min_thickness=min_thickness)
              for q in ("volume", "area") for e in ("est", "cal")}
    for key in [(f,) for f in FAMILIES] + [("all",)]:
        if key not in scores["volume", "est"]:
            continue
        v, a = scores["volume", "est"][key], scores["area", "est"][key]
        cv, ca = scores["volume", "cal"][key], scores["area", "cal"][key]
        out.append(f"{key[0]:10} {v['cases']:5d}  {100 * v['within']:9.1f}% "
                   f"{100 * v['sign']:7.1f}% {100 * v['median_miss']:7.1f}%  "
                   f"{100 * a['within']:10.1f}% {100 * a['sign']:8.1f}% "
                   f"{100 * a['median_miss']:8.1f}%  {100 * cv['within']:13.1f}% "
                   f"{100 * cv['median_miss']:11.1f}% {100 * ca['median_miss']:12.1f}%")
    return "\n".join(out)


def validation_figure(rows):
    """Estimated against true relative error, one point per case (volume and area panels,
    symmetric log axes in percent), coloured by family, flagged cases as crosses, with
    the diagonal and the band within :data:`HIT` of it."""
    from mtiso.study.charts import pyplot

    plt = pyplot()
    fig, axes = plt.subplots(1, 2, figsize=(11, 5.2))
    colors = dict(zip(FAMILIES, ("C0", "C1", "C2", "C3", "C4")))
    for ax, quantity in zip(axes, ("volume", "area")):
        true = np.array([100 * r[f"true_{quantity}_error"] for r in rows])
        est = np.array([np.nan if r[f"est_{quantity}_error"] is None
                        else 100 * r[f"est_{quantity}_error"] for r in rows])
        finite = np.abs(np.concatenate([true, est[np.isfinite(est)]]))
        reach = float(finite.max()) * 1.5 if finite.size else 1.0
        small = max(float(np.percentile(finite[finite > 0], 5)) if (finite > 0).any()
                    else 1e-3, 1e-6)
        side = np.geomspace(small / 10, reach, 400)  # even on the symmetric log axes
        line = np.concatenate([-side[::-1], [0.0], side])
        ax.plot(line, line, color="black", lw=0.8, label="estimate = truth")
        ax.fill_between(line, line * (1 - HIT), line * (1 + HIT), color="0.85", lw=0,
                        label=f"within {100 * HIT:g} %")
        for family in FAMILIES:
            for trusted, marker in ((True, "o"), (False, "x")):
                pick = np.array([r["family"] == family and bool(r["trustworthy"]) == trusted
                                 for r in rows], dtype=bool)
                if pick.any():
                    ax.scatter(true[pick], est[pick], s=14, marker=marker,
                               color=colors.get(family, "C5"), linewidths=0.8,
                               label=family + ("" if trusted else " (flagged)"))
        ax.set_xscale("symlog", linthresh=small)
        ax.set_yscale("symlog", linthresh=small)
        ax.set_xlim(-reach, reach)
        ax.set_ylim(-reach, reach)
        ax.set_xlabel(f"true relative {quantity} error (%)")
        ax.set_ylabel(f"estimated relative {quantity} error (%)")
        ax.set_title(f"{quantity}: {len(rows)} cases")
        ax.grid(True, lw=0.3)
    axes[1].legend(loc="upper left", fontsize=7, frameon=False)
    fig.suptitle("a-posteriori error estimate against the truth (mtiso study estimate)")
    fig.tight_layout()
    return fig


def chart_images(rows, formats=("png",)) -> dict:
    """``{"estimate_validation.png": bytes, ...}``: the validation chart in each format."""
    import io

    from mtiso.study.charts import DPI, pyplot

    fig = validation_figure(rows)
    images = {}
    for kind in formats:
        data = io.BytesIO()
        fig.savefig(data, format=kind, dpi=DPI)
        images[f"{CHART_STEM}.{kind}"] = data.getvalue()
    pyplot().close(fig)
    return images
