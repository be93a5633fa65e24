"""Data range, automatic iso-levels (Otsu's threshold), and label maps given a level."""

from __future__ import annotations

import warnings

import numpy as np

from mtiso.errors import InputError


def data_range(data, *, source="<array>") -> tuple[float, float]:
    """Smallest and largest finite value.

    Parameters
    ----------
    data : ndarray, any shape
    source : str
        Named in the error message.

    Raises
    ------
    InputError
        When ``data`` holds no finite value (empty, or NaN/inf only).
    """
    data = np.asarray(data)
    if data.size == 0:
        raise InputError(source, "the volume holds no voxels")
    if data.dtype.kind in "biu":
        return float(data.min()), float(data.max())
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # all NaN
        low, high = np.nanmin(data), np.nanmax(data)
    if np.isfinite(low) and np.isfinite(high):  # 15x faster than masking first
        return float(low), float(high)
    finite = data[np.isfinite(data)]
    if finite.size == 0:
        raise InputError(source, "the volume holds no finite values (NaN/inf only)")
    return float(finite.min()), float(finite.max())


def otsu_threshold(data, *, bins=256, source="<array>") -> float:
    """Otsu's threshold of the histogram of the finite values.

    The value between the two classes that maximises the between-class variance
    of a ``bins``-bin histogram over the data range; ties take the middle of the
    best bins. Integer data with fewer distinct values than ``bins`` uses one bin
    per value, so the threshold falls halfway between two data values.

    Parameters
    ----------
    data : ndarray, any shape
    bins : int, keyword-only
        Number of histogram bins (>= 2).
    source : str, keyword-only
        Named in the error message.

    Returns
    -------
    float
        The threshold, inside the data range.

    Raises
    ------
    InputError
        No finite values, or all values equal (no threshold separates anything).
    ValueError
        ``bins`` < 2.
    """
    if int(bins) < 2:
        raise ValueError(f"bins must be at least 2, got {bins}")
    low, high = data_range(data, source=source)
    if low == high:
        raise InputError(source, f"all values are {low:g}: no threshold separates them")
    data = np.asarray(data)
    values = data.ravel() if data.dtype.kind in "biu" else data[np.isfinite(data)]
    if values.dtype == np.float16:  # float16 bin edges are too coarse, and overflow
        values = values.astype(np.float32)
    if data.dtype.kind in "biu" and high - low + 1 <= bins:
        counts = np.bincount((values.astype(np.int64) - int(low)), minlength=int(high - low) + 1)
        centres = low + np.arange(len(counts), dtype=np.float64)
        edges_after = centres + 0.5  # threshold between value c and c + 1
    else:
        counts, edges = np.histogram(values, bins=int(bins), range=(low, high))
        edges = edges.astype(np.float64)  # the sums below overflow near float32's maximum
        centres = 0.5 * (edges[:-1] + edges[1:])
        edges_after = edges[1:]
    counts = counts.astype(np.float64)
    weight_below = np.cumsum(counts)[:-1]
    weight_above = counts.sum() - weight_below
    mass_below = np.cumsum(counts * centres)[:-1]
    mean_below = mass_below / np.maximum(weight_below, 1e-300)
    mean_above = (np.dot(counts, centres) - mass_below) / np.maximum(weight_above, 1e-300)
    between = weight_below * weight_above * (mean_below - mean_above) ** 2
    best = np.flatnonzero(between == between.max())
    return float(0.5 * (edges_after[best[0]] + edges_after[best[-1]]))


def encloses_nothing(surface, *, chunk=1 << 14) -> bool:
    """True when the surface encloses no volume although it has triangles.

    That happens when every inside point is exactly at the level, as at a level equal
    to the data maximum: every crossing then sits on a lattice or auxiliary point, and
    the triangles are those of isolated points (no area) or of sheets one point thin
    (double-sided, no volume); a plateau at the level still encloses its volume. The
    scan stops at the first vertex off those points, the first for an ordinary surface.

    Parameters
    ----------
    surface : Surface
    chunk : int, keyword-only
        Vertices tested at a time.
    """
    to_index = np.linalg.inv(surface.affine)
    for start in range(0, len(surface.vertices), chunk):
        doubled = 2 * (surface.vertices[start:start + chunk] @ to_index[:3, :3].T
                       + to_index[:3, 3])  # lattice and auxiliary points: integers
        if np.abs(doubled - np.round(doubled)).max() > 1e-6:
            return False
    area = surface.area
    return area == 0 or abs(surface.volume) <= 1e-9 * area ** 1.5  # a ball has 0.094


LABEL_MAP_VALUES = 128  # at most this many distinct values: a label map (FreeSurfer's aseg
# has about 45, TotalSegmentator 118; an intensity image has hundreds or thousands)


def label_map_values(data, level, *, most=LABEL_MAP_VALUES, slab=1 << 22) -> int | None:
    """The number of distinct values of an integer volume that looks like a label map at
    ``level``: ``level`` is one of at most ``most`` distinct values. None otherwise.

    Extracting one value of a label map meshes it together with every label above it;
    the caller warns and points to label extraction. Counts slab by slab (about
    ``slab`` voxels at a time), so memory stays small, and stops at ``most + 1``.
    """
    data = np.asarray(data)
    if data.dtype.kind not in "iu" or data.size == 0 or level != np.floor(level):
        return None
    low, high = int(data.min()), int(data.max())
    if not low <= level <= high or high - low >= 1 << 16:  # a bincount per slab stays small
        return None
    present = np.zeros(high - low + 1, dtype=bool)
    rows = max(1, slab // max(1, data[0].size))
    for start in range(0, data.shape[0], rows):
        values = data[start:start + rows].ravel()
        present |= np.bincount(values.astype(np.intp) - low, minlength=len(present)) > 0
        if np.count_nonzero(present) > most:
            return None
    return int(np.count_nonzero(present)) if present[int(level) - low] else None
