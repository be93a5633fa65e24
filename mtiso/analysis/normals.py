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


@numba.njit(cache=True, parallel=True)
def _gradient_normals(data, inverse, translation, points):
    n0, n1, n2 = data.shape
    out = np.zeros((points.shape[0], 3))
    for p in numba.prange(points.shape[0]):
        # the point in index space: inverse @ (world - translation)
        d0 = points[p, 0] - translation[0]
        d1 = points[p, 1] - translation[1]
        d2 = points[p, 2] - translation[2]
        x = inverse[0, 0] * d0 + inverse[0, 1] * d1 + inverse[0, 2] * d2
        y = inverse[1, 0] * d0 + inverse[1, 1] * d1 + inverse[1, 2] * d2
        z = inverse[2, 0] * d0 + inverse[2, 1] * d1 + inverse[2, 2] * d2
        i = min(max(int(np.floor(x)), 0), max(n0 - 2, 0))
        j = min(max(int(np.floor(y)), 0), max(n1 - 2, 0))
        k = min(max(int(np.floor(z)), 0), max(n2 - 2, 0))
        fx, fy, fz = x - i, y - j, z - k
        g0 = g1 = g2 = 0.0
        # away from the border every difference is central: read it directly (same
        # arithmetic as _central_difference, 1.5x faster on a large mesh)
        interior = 1 <= i and i + 2 < n0 and 1 <= j and j + 2 < n1 and 1 <= k and k + 2 < n2
        for dx in range(2):
            wx = fx if dx else 1.0 - fx
            for dy in range(2):
                wy = fy if dy else 1.0 - fy
                for dz in range(2):
                    w = wx * wy * (fz if dz else 1.0 - fz)
                    if interior:
                        a, b, c = i + dx, j + dy, k + dz
                        g0 += w * ((float(data[a + 1, b, c]) - float(data[a - 1, b, c])) / 2)
                        g1 += w * ((float(data[a, b + 1, c]) - float(data[a, b - 1, c])) / 2)
                        g2 += w * ((float(data[a, b, c + 1]) - float(data[a, b, c - 1])) / 2)
                        continue
                    a, b, c = min(i + dx, n0 - 1), min(j + dy, n1 - 1), min(k + dz, n2 - 1)
                    g0 += w * _central_difference(data, a, b, c, 0)
                    g1 += w * _central_difference(data, a, b, c, 1)
                    g2 += w * _central_difference(data, a, b, c, 2)
        # d f / d world = inverse^T (d f / d index); outward is towards lower values
        o0 = -(inverse[0, 0] * g0 + inverse[1, 0] * g1 + inverse[2, 0] * g2)
        o1 = -(inverse[0, 1] * g0 + inverse[1, 1] * g1 + inverse[2, 1] * g2)
        o2 = -(inverse[0, 2] * g0 + inverse[1, 2] * g1 + inverse[2, 2] * g2)
        norm = np.sqrt(o0 * o0 + o1 * o1 + o2 * o2)
        if norm > 0:  # NaN data fail this test too and stay zero
            out[p, 0] = o0 / norm
            out[p, 1] = o1 / norm
            out[p, 2] = o2 / norm
    return out


@numba.njit(cache=True, parallel=True)
def _angles(u, v):
    out = np.empty(u.shape[0])
    for p in numba.prange(u.shape[0]):
        dot = u[p, 0] * v[p, 0] + u[p, 1] * v[p, 1] + u[p, 2] * v[p, 2]
        out[p] = np.degrees(np.arccos(min(1.0, max(-1.0, dot))))
    return out


def angles_between(u, v):
    """Angle in degrees between rows of two arrays of unit vectors (n, 3); shape (n,)."""
    return _angles(np.ascontiguousarray(u, dtype=np.float64),
                   np.ascontiguousarray(v, dtype=np.float64))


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
    affine = np.asarray(affine, dtype=np.float64)
    return _gradient_normals(data, np.linalg.inv(affine[:3, :3]), affine[:3, 3].copy(),
                             np.ascontiguousarray(points, dtype=np.float64))
