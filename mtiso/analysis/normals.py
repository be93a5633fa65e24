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


@numba.njit(cache=True)
def _interpolated_gradients(data, points):
    n0, n1, n2 = data.shape
    out = np.zeros((points.shape[0], 3))
    for p in range(points.shape[0]):
        x, y, z = points[p, 0], points[p, 1], points[p, 2]
        i = min(max(int(np.floor(x)), 0), max(n0 - 2, 0))
        j = min(max(int(np.floor(y)), 0), max(n1 - 2, 0))
        k = min(max(int(np.floor(z)), 0), max(n2 - 2, 0))
        fx, fy, fz = x - i, y - j, z - k
        for dx in range(2):
            wx = fx if dx else 1.0 - fx
            for dy in range(2):
                wy = fy if dy else 1.0 - fy
                for dz in range(2):
                    wz = fz if dz else 1.0 - fz
                    w = wx * wy * wz
                    a, b, c = min(i + dx, n0 - 1), min(j + dy, n1 - 1), min(k + dz, n2 - 1)
                    for axis in range(3):
                        out[p, axis] += w * _central_difference(data, a, b, c, axis)
    return out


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
    linear = affine[:3, :3]
    inverse = np.linalg.inv(linear)
    index_points = (points - affine[:3, 3]) @ inverse.T
    grad_index = _interpolated_gradients(data, np.ascontiguousarray(index_points))
    # d f / d world = inverse(linear)^T  d f / d index
    grad_world = -grad_index @ inverse
    norm = np.linalg.norm(grad_world, axis=1)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(norm[:, None] > 0, grad_world / norm[:, None], 0.0)
