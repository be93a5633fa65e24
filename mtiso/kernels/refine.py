"""The tricubic reconstruction of a volume and the root of the level along tet edges
(``mtiso.refine``), jitted: a value at a time (64 samples), and a vertex at a time (the
reconstruction on its edge as a polynomial: 4, 16 or 64 samples read once).

On each axis, in a cell with a sample on both sides, the Catmull-Rom cubic through the
four nearest samples; in the first and last cell, the line through the two (the
kernels' cubic aux rule at midpoints). Compiled per volume dtype and order on the
first ``refine`` (small: a few seconds).
"""

import math

import numpy as np

from mtiso.kernels import jit

ITERATIONS = 60  # at most: Newton from the kernels' crossing takes 3 to 5 steps
STEP_TOLERANCE = 1e-15  # of the edge's parameter: as close as float64 gets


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


# the Catmull-Rom weights of the 4 taps as cubics A u^3 + B u^2 + C u + D of the position
# u in the cell (the rows of ``_weights``)
_CUBIC = np.array([[-0.5, 1.0, -0.5, 0.0], [1.5, -2.5, 0.0, 1.0], [-1.5, 2.0, 0.5, 0.0],
                   [0.5, -0.5, 0.0, 0.0]])


@jit(inline="always")
def _edge_weights(x, step, n, w):
    """Along one axis of ``n`` samples, on the segment ``x + t step`` (t in [0, 1]): the
    weights of the 4 taps as polynomials in t, ``w[tap, power]``; returns (first tap, the
    range of the taps of non-zero weight, the degree: 0, 1 or 3). A fixed axis (``step``
    0) takes ``_weights``' values at x; a moving one the cubic (or, in the first and last
    cell, the line) of the cell the segment lies in, composed with u = x - cell + t step.
    The taps of non-zero weight are in range: those that ``_value`` reads."""
    if step == 0.0:
        first = _weights(x, n, w[:, 0])
        lo, hi = 4, 0
        for tap in range(4):
            w[tap, 1] = w[tap, 2] = w[tap, 3] = 0.0
            if w[tap, 0] != 0.0:
                lo, hi = min(lo, tap), tap + 1
        return first, lo, hi, 0
    base = min(max(int(math.floor(min(x, x + step))), 0), n - 2)
    u = x - base
    if base >= 1 and base + 2 <= n - 1:
        for tap in range(4):
            a, b, c, d = _CUBIC[tap, 0], _CUBIC[tap, 1], _CUBIC[tap, 2], _CUBIC[tap, 3]
            w[tap, 0] = ((a * u + b) * u + c) * u + d
            w[tap, 1] = ((3.0 * a * u + 2.0 * b) * u + c) * step
            w[tap, 2] = (3.0 * a * u + b) * step * step
            w[tap, 3] = a * step * step * step
        return base - 1, 0, 4, 3
    for tap in range(4):
        w[tap, 0] = w[tap, 1] = w[tap, 2] = w[tap, 3] = 0.0
    w[1, 0], w[1, 1] = 1.0 - u, -step
    w[2, 0], w[2, 1] = u, step
    return base - 1, 1, 3, 1


@jit(inline="always")
def _edge_polynomial(volume, a0, a1, a2, s0, s1, s2, w, p):
    """The reconstruction on the segment ``a + t s`` as a polynomial in t: its 10
    coefficients in ``p`` (by power); returns its degree (3 per moving axis, 1 per
    moving axis in a first or last cell). The taps are summed in ``_value``'s nesting,
    and only those of non-zero weight are read; ``w`` (3, 4, 4) scratch. The partial
    sums are scalars, so that they stay in registers."""
    n0, n1, n2 = volume.shape
    fi, ilo, ihi, di = _edge_weights(a0, s0, n0, w[0])
    fj, jlo, jhi, dj = _edge_weights(a1, s1, n1, w[1])
    fk, klo, khi, dk = _edge_weights(a2, s2, n2, w[2])
    p0 = p1 = p2 = p3 = p4 = p5 = p6 = p7 = p8 = p9 = 0.0
    for a in range(ilo, ihi):
        h0 = h1 = h2 = h3 = h4 = h5 = h6 = 0.0
        for b in range(jlo, jhi):
            g0 = g1 = g2 = g3 = 0.0
            for c in range(klo, khi):
                v = float(volume[fi + a, fj + b, fk + c])
                g0 += w[2, c, 0] * v
                g1 += w[2, c, 1] * v
                g2 += w[2, c, 2] * v
                g3 += w[2, c, 3] * v
            y0, y1, y2, y3 = w[1, b, 0], w[1, b, 1], w[1, b, 2], w[1, b, 3]
            h0 += y0 * g0
            h1 += y0 * g1 + y1 * g0
            h2 += y0 * g2 + y1 * g1 + y2 * g0
            h3 += y0 * g3 + y1 * g2 + y2 * g1 + y3 * g0
            h4 += y1 * g3 + y2 * g2 + y3 * g1
            h5 += y2 * g3 + y3 * g2
            h6 += y3 * g3
        x0, x1, x2, x3 = w[0, a, 0], w[0, a, 1], w[0, a, 2], w[0, a, 3]
        p0 += x0 * h0
        p1 += x0 * h1 + x1 * h0
        p2 += x0 * h2 + x1 * h1 + x2 * h0
        p3 += x0 * h3 + x1 * h2 + x2 * h1 + x3 * h0
        p4 += x0 * h4 + x1 * h3 + x2 * h2 + x3 * h1
        p5 += x0 * h5 + x1 * h4 + x2 * h3 + x3 * h2
        p6 += x0 * h6 + x1 * h5 + x2 * h4 + x3 * h3
        p7 += x1 * h6 + x2 * h5 + x3 * h4
        p8 += x2 * h6 + x3 * h5
        p9 += x3 * h6
    p[0], p[1], p[2], p[3], p[4] = p0, p1, p2, p3, p4
    p[5], p[6], p[7], p[8], p[9] = p5, p6, p7, p8, p9
    return di + dj + dk


@jit(inline="always")
def _divmod(x, n, inverse):
    """``divmod(x, n)`` for 0 <= x < 2^52, by a float product and a correction (an
    integer division costs about as much as the rest of a vertex's setup)."""
    q = int(x * inverse)
    r = x - q * n
    if r < 0:
        q -= 1
        r += n
    elif r >= n:
        q += 1
        r -= n
    return q, r


@jit(inline="always")
def _horner(p, degree, t):
    """The polynomial ``p`` of ``degree`` and its derivative at t."""
    value = p[degree]
    slope = 0.0
    for q in range(degree - 1, -1, -1):
        slope = slope * t + value
        value = value * t + p[q]
    return value, slope


@jit(cache=True, nogil=True)
def edge_roots(volume, level, edge_ids, slot_coords, to_index, to_world, vertices, lo, hi,
               done):
    """Move the vertices ``lo:hi`` on an edge (``edge_ids >= 0``: owner cell and slot, of
    a volume of ``volume``'s shape, whose slot's end points have the doubled local
    coordinates ``slot_coords[slot]`` (2, 3)) whose ends the reconstruction puts on both
    sides of ``level`` to its crossing, in place, and set ``done[v]``. ``vertices`` are
    in the space that the (3, 4) affine maps ``to_index`` and ``to_world`` leave and
    return to (world coordinates; index space for identities).

    On the edge a + t (b - a) the reconstruction is a polynomial in t (of degree 3, 6 or
    9 as 1, 2 or 3 coordinates change along it), built once from the taps. Its root is
    found by Newton's method from the vertex (the kernels' crossing), kept in the part
    of the bracket [0, 1] that the vertex splits off (a step that leaves it bisects
    instead), until a step is below :data:`STEP_TOLERANCE`."""
    w = np.empty((3, 4, 4))
    p = np.empty(10)
    n_slots = slot_coords.shape[0]
    n1, n2 = volume.shape[1], volume.shape[2]
    per_slot, per_j, per_k = 1.0 / n_slots, 1.0 / n1, 1.0 / n2
    for e in range(lo, hi):
        if edge_ids[e] < 0:
            continue  # a vertex at a point: it stays
        cell, slot = _divmod(edge_ids[e], n_slots, per_slot)
        row, k0 = _divmod(cell, n2, per_k)
        i0, j0 = _divmod(row, n1, per_j)
        a0 = i0 + 0.5 * slot_coords[slot, 0, 0]
        a1 = j0 + 0.5 * slot_coords[slot, 0, 1]
        a2 = k0 + 0.5 * slot_coords[slot, 0, 2]
        s0 = 0.5 * (slot_coords[slot, 1, 0] - slot_coords[slot, 0, 0])
        s1 = 0.5 * (slot_coords[slot, 1, 1] - slot_coords[slot, 0, 1])
        s2 = 0.5 * (slot_coords[slot, 1, 2] - slot_coords[slot, 0, 2])
        degree = _edge_polynomial(volume, a0, a1, a2, s0, s1, s2, w, p)
        p[0] -= level
        fa = p[0]
        fb = _horner(p, degree, 1.0)[0]
        if not (fa * fb < 0.0 and math.isfinite(fa) and math.isfinite(fb)):
            continue  # no bracket, or NaN or infinity at an end: the vertex stays
        finite = True
        for q in range(degree + 1):
            finite = finite and math.isfinite(p[q])
        if not finite:  # a tap at NaN or infinity inside the edge
            continue
        x0, x1, x2 = vertices[e, 0], vertices[e, 1], vertices[e, 2]
        v0 = to_index[0, 0] * x0 + to_index[0, 1] * x1 + to_index[0, 2] * x2 + to_index[0, 3]
        v1 = to_index[1, 0] * x0 + to_index[1, 1] * x1 + to_index[1, 2] * x2 + to_index[1, 3]
        v2 = to_index[2, 0] * x0 + to_index[2, 1] * x1 + to_index[2, 2] * x2 + to_index[2, 3]
        t = (((v0 - a0) * s0 + (v1 - a1) * s1 + (v2 - a2) * s2)
             / (s0 * s0 + s1 * s1 + s2 * s2))
        t = min(max(t, 0.0), 1.0)
        ft, slope = _horner(p, degree, t)
        low, high = 0.0, 1.0
        if (ft < 0.0) == (fa < 0.0):
            low = t
        else:
            high = t
        for _ in range(ITERATIONS):
            if ft == 0.0:
                break
            nxt = t - ft / slope if slope != 0.0 else math.inf
            if not (low < nxt < high):
                nxt = 0.5 * (low + high)
            if abs(nxt - t) <= STEP_TOLERANCE:
                t = nxt
                break
            t = nxt
            ft, slope = _horner(p, degree, t)
            if (ft < 0.0) == (fa < 0.0):
                low = t
            else:
                high = t
        v0, v1, v2 = a0 + t * s0, a1 + t * s1, a2 + t * s2
        for axis in range(3):
            vertices[e, axis] = (to_world[axis, 0] * v0 + to_world[axis, 1] * v1
                                 + to_world[axis, 2] * v2 + to_world[axis, 3])
        done[e] = True
