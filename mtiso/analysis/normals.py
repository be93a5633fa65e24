"""Reference normals: the direction the true surface faces at a point.

For data without an analytic surface, the outward normal is minus the gradient of the
volume: central differences at the lattice points, trilinearly interpolated at the query
point (index space), then mapped to the world by the inverse-transpose of the affine.
"""

from __future__ import annotations

import numba
import numpy as np


@numba.njit(cache=True)
def _central_difference(data, i, j, k, axis):
    n = data.shape[axis]
    c = (i, j, k)[axis]
    lo, hi = max(c - 1, 0), min(c + 1, n - 1)
    if hi == lo:
        return 0.0
    if axis == 0:
        return (float(data[hi, j, k]) - float(data[lo, j, k])) / (hi - lo)
    if axis == 1:
        return (float(data[i, hi, k]) - float(data[i, lo, k])) / (hi - lo)
    return (float(data[i, j, hi]) - float(data[i, j, lo])) / (hi - lo)


@numba.njit(cache=True, inline="always")
def cell_at(data, inverse, translation, px, py, pz):
    """The lattice cell ``(i, j, k)`` of world point ``(px, py, pz)`` and the point's
    fractional position ``(fx, fy, fz)`` in it (index space, clamped to the volume)."""
    n0, n1, n2 = data.shape
    # the point in index space: inverse @ (world - translation)
    d0 = px - translation[0]
    d1 = py - translation[1]
    d2 = pz - translation[2]
    x = inverse[0, 0] * d0 + inverse[0, 1] * d1 + inverse[0, 2] * d2
    y = inverse[1, 0] * d0 + inverse[1, 1] * d1 + inverse[1, 2] * d2
    z = inverse[2, 0] * d0 + inverse[2, 1] * d1 + inverse[2, 2] * d2
    i = min(max(int(np.floor(x)), 0), max(n0 - 2, 0))
    j = min(max(int(np.floor(y)), 0), max(n1 - 2, 0))
    k = min(max(int(np.floor(z)), 0), max(n2 - 2, 0))
    return i, j, k, x - i, y - j, z - k


@numba.njit(cache=True)
def corner_differences(data, i, j, k, out):
    """Central differences ``out[corner, axis]`` at the 8 lattice points of cell (i, j, k)."""
    n0, n1, n2 = data.shape
    # away from the border every difference is central: read it directly (same
    # arithmetic as _central_difference)
    interior = 1 <= i and i + 2 < n0 and 1 <= j and j + 2 < n1 and 1 <= k and k + 2 < n2
    corner = 0
    for dx in range(2):
        for dy in range(2):
            for dz in range(2):
                if interior:
                    a, b, c = i + dx, j + dy, k + dz
                    out[corner, 0] = (float(data[a + 1, b, c]) - float(data[a - 1, b, c])) / 2
                    out[corner, 1] = (float(data[a, b + 1, c]) - float(data[a, b - 1, c])) / 2
                    out[corner, 2] = (float(data[a, b, c + 1]) - float(data[a, b, c - 1])) / 2
                else:
                    a, b, c = min(i + dx, n0 - 1), min(j + dy, n1 - 1), min(k + dz, n2 - 1)
                    for axis in range(3):
                        out[corner, axis] = _central_difference(data, a, b, c, axis)
                corner += 1


@numba.njit(cache=True, inline="always")
def interpolated_normal(differences, inverse, fx, fy, fz):
    """Minus the trilinearly interpolated gradient, mapped to the world, unit length
    (0 where it vanishes)."""
    g0 = g1 = g2 = 0.0
    corner = 0
    for dx in range(2):
        wx = fx if dx else 1.0 - fx
        for dy in range(2):
            wy = fy if dy else 1.0 - fy
            for dz in range(2):
                w = wx * wy * (fz if dz else 1.0 - fz)
                g0 += w * differences[corner, 0]
                g1 += w * differences[corner, 1]
                g2 += w * differences[corner, 2]
                corner += 1
    # d f / d world = inverse^T (d f / d index); outward is towards lower values
    o0 = -(inverse[0, 0] * g0 + inverse[1, 0] * g1 + inverse[2, 0] * g2)
    o1 = -(inverse[0, 1] * g0 + inverse[1, 1] * g1 + inverse[2, 1] * g2)
    o2 = -(inverse[0, 2] * g0 + inverse[1, 2] * g1 + inverse[2, 2] * g2)
    norm = np.sqrt(o0 * o0 + o1 * o1 + o2 * o2)
    if norm > 0:  # NaN data fail this test too and stay zero
        return o0 / norm, o1 / norm, o2 / norm
    return 0.0, 0.0, 0.0


@numba.njit(cache=True)
def _gradient_normals(data, inverse, translation, points):
    out = np.empty((points.shape[0], 3))
    # consecutive points often lie in one cell: its differences are read once
    differences = np.empty((8, 3))
    ci = cj = ck = -1
    for p in range(points.shape[0]):
        i, j, k, fx, fy, fz = cell_at(data, inverse, translation,
                                    points[p, 0], points[p, 1], points[p, 2])
        if i != ci or j != cj or k != ck:
            corner_differences(data, i, j, k, differences)
            ci, cj, ck = i, j, k
        out[p, 0], out[p, 1], out[p, 2] = interpolated_normal(differences, inverse, fx, fy, fz)
    return out


def index_map(affine):
    """The inverse linear part and the translation of an index-to-world affine.

    Parameters
    ----------
    affine : ndarray, shape (4, 4)

    Returns
    -------
    inverse : ndarray, shape (3, 3)
    translation : ndarray, shape (3,)
        So that ``index = inverse @ (world - translation)``.
    """
    affine = np.asarray(affine, dtype=np.float64)
    return np.linalg.inv(affine[:3, :3]), affine[:3, 3].copy()


def gradient_normals(data, affine, points):
    """Outward unit normals (towards lower values) of a volume at world points.

    Parameters
    ----------
    data : ndarray, shape (n0, n1, n2)
    affine : ndarray, shape (4, 4)
        Index-to-world matrix.
    points : ndarray, shape (n, 3)
        World coordinates.

    Returns
    -------
    ndarray, shape (n, 3)
        Unit vectors; zero where the gradient vanishes or is not a number.
    """
    inverse, translation = index_map(affine)
    return _gradient_normals(data, inverse, translation,
                             np.ascontiguousarray(points, dtype=np.float64))
