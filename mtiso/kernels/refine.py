"""The tricubic reconstruction of a volume and the root of the level along tet edges
(``mtiso.refine``), jitted: a vertex at a time, 64 samples per evaluation.

On each axis, in a cell with a sample on both sides, the Catmull-Rom cubic through the
four nearest samples; in the first and last cell, the line through the two (the
kernels' cubic aux rule at midpoints). Compiled per volume dtype and order on the
first ``refine`` (small: a few seconds).
"""

import math

import numpy as np

from mtiso.kernels import jit

ITERATIONS = 40  # at most: Illinois converges superlinearly, most edges in under 10
TOLERANCE = 1e-12  # relative to the bracket's values: as close as float64 gets


@jit(inline="always")
def _weights(x, n, w):
    """The first of the 4 samples along an axis of ``n`` at coordinate ``x`` (clamped
    later), their weights in ``w``."""
    base = min(max(int(math.floor(x)), 0), n - 2)
    t = x - base
    if base >= 1 and base + 2 <= n - 1:
        t2 = t * t
        t3 = t2 * t
        w[0] = -0.5 * t3 + t2 - 0.5 * t
        w[1] = 1.5 * t3 - 2.5 * t2 + 1.0
        w[2] = -1.5 * t3 + 2.0 * t2 + 0.5 * t
        w[3] = 0.5 * t3 - 0.5 * t2
    else:
        w[0] = 0.0
        w[1] = 1.0 - t
        w[2] = t
        w[3] = 0.0
    return base - 1


@jit(cache=True, nogil=True)
def _value(volume, x, y, z, w):
    """The reconstruction at index-space (x, y, z); ``w`` (3, 4) scratch."""
    n0, n1, n2 = volume.shape
    first_i = _weights(x, n0, w[0])
    first_j = _weights(y, n1, w[1])
    first_k = _weights(z, n2, w[2])
    total = 0.0
    for a in range(4):
        if w[0, a] == 0.0:  # the linear rule's unused taps (0 x inf would be NaN)
            continue
        i = min(max(first_i + a, 0), n0 - 1)
        along_j = 0.0
        for b in range(4):
            if w[1, b] == 0.0:
                continue
            j = min(max(first_j + b, 0), n1 - 1)
            along_k = 0.0
            for c in range(4):
                if w[2, c] != 0.0:
                    along_k += w[2, c] * float(volume[i, j, min(max(first_k + c, 0), n2 - 1)])
            along_j += w[1, b] * along_k
        total += w[0, a] * along_j
    return total


@jit(cache=True, nogil=True)
def interpolate_points(volume, points, out):
    """``out[p]`` = the reconstruction at ``points[p]`` (index space)."""
    w = np.empty((3, 4))
    for p in range(points.shape[0]):
        out[p] = _value(volume, points[p, 0], points[p, 1], points[p, 2], w)


@jit(cache=True, nogil=True)
def edge_roots(volume, level, a, b, start, out, done):
    """For each edge ``a[e] -> b[e]`` (index space) whose ends the reconstruction puts on
    both sides of ``level``, its crossing in ``out[e]`` and ``done[e]`` set (Illinois'
    regula falsi, from the bracket that ``start[e]``, the kernels' crossing as a fraction
    of the edge, splits off)."""
    w = np.empty((3, 4))
    for e in range(a.shape[0]):
        fa = _value(volume, a[e, 0], a[e, 1], a[e, 2], w) - level
        fb = _value(volume, b[e, 0], b[e, 1], b[e, 2], w) - level
        if not (fa * fb < 0.0 and math.isfinite(fa) and math.isfinite(fb)):
            continue  # no bracket, or NaN or infinity at an end: the vertex stays
        lo, hi, kept = 0.0, 1.0, 0
        t = min(max(start[e], 0.0), 1.0)
        ft = _value(volume, a[e, 0] + t * (b[e, 0] - a[e, 0]), a[e, 1] + t * (b[e, 1] - a[e, 1]),
                    a[e, 2] + t * (b[e, 2] - a[e, 2]), w) - level
        finite = math.isfinite(ft)
        if (ft < 0.0) == (fa < 0.0):
            lo, fa = t, ft
        else:
            hi, fb = t, ft
        for _ in range(ITERATIONS if finite else 0):
            t = min(max(lo - fa * (hi - lo) / (fb - fa), lo), hi)
            ft = _value(volume, a[e, 0] + t * (b[e, 0] - a[e, 0]),
                        a[e, 1] + t * (b[e, 1] - a[e, 1]),
                        a[e, 2] + t * (b[e, 2] - a[e, 2]), w) - level
            if not math.isfinite(ft):  # a tap at NaN or infinity inside the edge
                finite = False
                break
            if abs(ft) <= TOLERANCE * (abs(fa) + abs(fb)):
                break
            if (ft < 0.0) == (fa < 0.0):  # the crossing is in (t, hi]
                if kept == 1:
                    fb *= 0.5
                lo, fa, kept = t, ft, 1
            else:
                if kept == -1:
                    fa *= 0.5
                hi, fb, kept = t, ft, -1
        if not finite:
            continue
        for axis in range(3):
            out[e, axis] = a[e, axis] + t * (b[e, axis] - a[e, axis])
        done[e] = True
