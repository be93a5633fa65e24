"""The a-posteriori error estimate's kernels (``mtiso.analysis.estimate``), jitted: a
separable piecewise-cubic reconstruction of the samples with its gradient, the
projection of points onto its level set, and the per-face sums.

The reconstruction: on each axis, Keys' 6-point cubic convolution (exact for cubics,
O(h^4): the level set of the Catmull-Rom rule of ``mtiso.refine``, O(h^3), was itself off
by a third of a gyroid's mesh error) in a cell with 3 samples on each side, the
Catmull-Rom cubic in the cells with only 2, the line in the first and last cell. It is
read through a virtual view of the volume the extraction meshed:
``sign * volume`` (``sign`` -1 for ``inside="below"``, which negated it), padded by ``pad``
layers of ``background`` (``close=True``), without making that volume. The gradient is
that of the same piecewise cubic (the derivative of the weights). A tap of zero weight is
not read. A ``noise`` other than 0 adds that much synthetic noise to every lattice point
of the view (:func:`_lattice_noise`): the estimate's measure of what the samples' own
noise adds to the area (``docs/ESTIMATE.md``).

Status codes of a projected point: :data:`MOVED` (converged), :data:`UNCONVERGED` (the
last Newton step was still above the tolerance, or Newton went more than :data:`REACH`
voxels away: then not moved), :data:`NONFINITE` (NaN or infinity in its value or
gradient: not moved), :data:`FLAT` (zero gradient: not moved).
"""

import math

import numpy as np

from mtiso.kernels import jit

MOVED, UNCONVERGED, NONFINITE, FLAT = 0, 1, 2, 3
REACH = 2.0  # voxels: a point that Newton takes further finds no crossing nearby
# the per-face counters of face_sums, columns of ``counts``
COUNT_NAMES = ("skipped_nonfinite", "skipped_flat", "unconverged", "far", "flipped",
               "thin", "gap", "sampled")


@jit(inline="always")
def _weights(x, n, w, dw):
    """The first of the 6 taps along an axis of ``n`` samples at ``x``, their weights in
    ``w`` and the weights' derivatives in ``dw``: Keys' 6-point cubic (exact for cubics,
    O(h^4)) in a cell with 3 samples on each side; the Catmull-Rom cubic of the 4 nearest
    (``mtiso.kernels.refine``'s) in a cell with 2; the line through the 2 in the first
    and last cell. The taps they do not use weigh exactly 0."""
    base = min(max(int(math.floor(x)), 0), n - 2)
    t = x - base
    for tap in range(6):
        w[tap] = 0.0
        dw[tap] = 0.0
    if base >= 2 and base + 3 <= n - 1:
        # the taps base - 2 .. base + 3 are at distances t + 2, t + 1, t, 1 - t, 2 - t, 3 - t
        for tap in range(6):
            s = t + 2.0 - tap if tap < 3 else tap - 2.0 - t
            sign = 1.0 if tap < 3 else -1.0  # d s / d t
            if s < 1.0:
                w[tap] = (4.0 / 3.0 * s - 7.0 / 3.0) * s * s + 1.0
                dw[tap] = sign * (4.0 * s - 14.0 / 3.0) * s
            elif s < 2.0:
                w[tap] = ((-7.0 / 12.0 * s + 3.0) * s - 59.0 / 12.0) * s + 2.5
                dw[tap] = sign * ((-7.0 / 4.0 * s + 6.0) * s - 59.0 / 12.0)
            else:
                w[tap] = ((1.0 / 12.0 * s - 2.0 / 3.0) * s + 1.75) * s - 1.5
                dw[tap] = sign * ((0.25 * s - 4.0 / 3.0) * s + 1.75)
    elif base >= 1 and base + 2 <= n - 1:
        t2 = t * t
        t3 = t2 * t
        w[1] = -0.5 * t3 + t2 - 0.5 * t
        w[2] = 1.5 * t3 - 2.5 * t2 + 1.0
        w[3] = -1.5 * t3 + 2.0 * t2 + 0.5 * t
        w[4] = 0.5 * t3 - 0.5 * t2
        dw[1] = -1.5 * t2 + 2.0 * t - 0.5
        dw[2] = 4.5 * t2 - 5.0 * t
        dw[3] = -4.5 * t2 + 4.0 * t + 0.5
        dw[4] = 1.5 * t2 - t
    else:
        w[2] = 1.0 - t
        w[3] = t
        dw[2] = -1.0
        dw[3] = 1.0
    return base - 2


# splitmix64's constants: the synthetic noise of a lattice point is a hash of its indices
_MIX_I = np.uint64(0x9E3779B97F4A7C15)
_MIX_J = np.uint64(0xC2B2AE3D27D4EB4F)
_MIX_K = np.uint64(0x165667B19E3779F9)
_MIX_1 = np.uint64(0xBF58476D1CE4E5B9)
_MIX_2 = np.uint64(0x94D049BB133111EB)
_UNIFORM_SCALE = math.sqrt(12.0) * 2.0 ** -53  # 53 random bits -> unit variance


@jit(inline="always")
def _lattice_noise(i, j, k):
    """A pseudo-random value of mean 0 and variance 1 (uniform) at lattice point (i, j, k):
    a function of the point alone, so the same for any thread and evaluation order."""
    z = (np.uint64(i) * _MIX_I) ^ (np.uint64(j) * _MIX_J) ^ (np.uint64(k) * _MIX_K)
    z = (z ^ (z >> np.uint64(30))) * _MIX_1
    z = (z ^ (z >> np.uint64(27))) * _MIX_2
    z = z ^ (z >> np.uint64(31))
    return (float(z >> np.uint64(11)) - 2.0 ** 52) * _UNIFORM_SCALE


@jit(inline="always")
def _viewed(volume, sign, pad, background, i, j, k):
    """The viewed volume's value at its lattice point (i, j, k) (already clamped)."""
    i -= pad
    j -= pad
    k -= pad
    if (i < 0 or j < 0 or k < 0 or i >= volume.shape[0] or j >= volume.shape[1]
            or k >= volume.shape[2]):
        return background
    return sign * float(volume[i, j, k])


@jit(inline="always")
def _tap(volume, sign, pad, background, noise, i, j, k):
    """:func:`_viewed`, plus ``noise`` times the point's :func:`_lattice_noise` (when
    ``noise`` is not 0)."""
    if noise != 0.0:
        return (_viewed(volume, sign, pad, background, i, j, k)
                + noise * _lattice_noise(i, j, k))
    return _viewed(volume, sign, pad, background, i, j, k)


@jit(cache=True, nogil=True)
def value_gradient(volume, sign, pad, background, noise, x, y, z, w, out):
    """The reconstruction at index-space (x, y, z) in ``out[0]``, its index-space gradient
    in ``out[1:4]``; ``w`` (6, 6) scratch. A tap of zero weight does not enter the value
    (nor one of zero derivative weight the gradient): 0 x inf would be NaN."""
    taps = w.shape[1]  # 6: a bound unknown at compile time, so the loops stay loops
    n0 = volume.shape[0] + 2 * pad
    n1 = volume.shape[1] + 2 * pad
    n2 = volume.shape[2] + 2 * pad
    first_i = _weights(x, n0, w[0], w[3])
    first_j = _weights(y, n1, w[1], w[4])
    first_k = _weights(z, n2, w[2], w[5])
    total = gx = gy = gz = 0.0
    if (min(first_i, first_j, first_k) >= pad and first_i + 5 < volume.shape[0] + pad
            and first_j + 5 < volume.shape[1] + pad and first_k + 5 < volume.shape[2] + pad
            and w[0, 0] != 0.0 and w[1, 0] != 0.0 and w[2, 0] != 0.0
            and w[0, 5] != 0.0 and w[1, 5] != 0.0 and w[2, 5] != 0.0):
        # every tap in the volume, every weight non-zero: no branch per tap (the same sums)
        i0, j0, k0 = first_i - pad, first_j - pad, first_k - pad
        for a in range(taps):
            along_j = d_along_j = along_j_dk = 0.0
            for b in range(taps):
                along_k = d_along_k = 0.0
                for c in range(taps):
                    v = sign * float(volume[i0 + a, j0 + b, k0 + c])
                    if noise != 0.0:
                        v += noise * _lattice_noise(first_i + a, first_j + b, first_k + c)
                    along_k += w[2, c] * v
                    d_along_k += w[5, c] * v
                along_j += w[1, b] * along_k
                along_j_dk += w[1, b] * d_along_k
                d_along_j += w[4, b] * along_k
            total += w[0, a] * along_j
            gy += w[0, a] * d_along_j
            gz += w[0, a] * along_j_dk
            gx += w[3, a] * along_j
        out[0] = total
        out[1] = gx
        out[2] = gy
        out[3] = gz
        return
    for a in range(taps):
        if w[0, a] == 0.0 and w[3, a] == 0.0:
            continue
        i = min(max(first_i + a, 0), n0 - 1)
        along_j = d_along_j = along_j_dk = 0.0
        for b in range(taps):
            if w[1, b] == 0.0 and w[4, b] == 0.0:
                continue
            j = min(max(first_j + b, 0), n1 - 1)
            along_k = d_along_k = 0.0
            for c in range(taps):
                wc, dc = w[2, c], w[5, c]
                if wc == 0.0 and dc == 0.0:
                    continue
                v = _tap(volume, sign, pad, background, noise, i, j,
                         min(max(first_k + c, 0), n2 - 1))
                if wc != 0.0:
                    along_k += wc * v
                if dc != 0.0:
                    d_along_k += dc * v
            if w[1, b] != 0.0:
                along_j += w[1, b] * along_k
                along_j_dk += w[1, b] * d_along_k
            if w[4, b] != 0.0:
                d_along_j += w[4, b] * along_k
        if w[0, a] != 0.0:
            total += w[0, a] * along_j
            gy += w[0, a] * d_along_j
            gz += w[0, a] * along_j_dk
        if w[3, a] != 0.0:
            gx += w[3, a] * along_j
    out[0] = total
    out[1] = gx
    out[2] = gy
    out[3] = gz


@jit(cache=True, nogil=True)
def sample_points(volume, sign, pad, background, noise, points, out):
    """``out[p]`` = (value, gradient) of the reconstruction at ``points[p]`` (index space)."""
    w = np.empty((6, 6))
    for p in range(points.shape[0]):
        value_gradient(volume, sign, pad, background, noise, points[p, 0], points[p, 1],
                       points[p, 2], w, out[p])


@jit(inline="always")
def _project(volume, sign, pad, background, noise, level, inverse_metric, voxel, steps, tolerance,
             p0, p1, p2, w, vg, out):
    """Move index-space point p along the world gradient to the level set: up to ``steps``
    Newton steps, each after the first only while the last one exceeded ``tolerance``
    voxels. The new point in ``out[0:3]`` (p itself when it cannot move), the distance
    moved in voxels in ``out[3]`` (signed: > 0 outward, the point was inside); returns the
    status code."""
    x0, x1, x2 = p0, p1, p2
    moved = 0.0
    status = UNCONVERGED
    taken = 0
    for _ in range(steps):
        value_gradient(volume, sign, pad, background, noise, x0, x1, x2, w, vg)
        r = vg[0] - level
        g0, g1, g2 = vg[1], vg[2], vg[3]
        if not (math.isfinite(r) and math.isfinite(g0) and math.isfinite(g1)
                and math.isfinite(g2)):
            status = NONFINITE
            break
        # G g: the index-space step of a unit world step along the world gradient
        h0 = inverse_metric[0, 0] * g0 + inverse_metric[0, 1] * g1 + inverse_metric[0, 2] * g2
        h1 = inverse_metric[1, 0] * g0 + inverse_metric[1, 1] * g1 + inverse_metric[1, 2] * g2
        h2 = inverse_metric[2, 0] * g0 + inverse_metric[2, 1] * g1 + inverse_metric[2, 2] * g2
        norm2 = g0 * h0 + g1 * h1 + g2 * h2  # |world gradient|^2
        if not norm2 > 0.0:
            status = FLAT
            break
        s = -r / norm2
        x0 += s * h0
        x1 += s * h1
        x2 += s * h2
        distance = r / math.sqrt(norm2) / voxel  # world distance of this step, in voxels
        moved += distance
        taken += 1
        if abs(moved) > REACH:  # no crossing near: the point stays
            out[0], out[1], out[2], out[3] = p0, p1, p2, 0.0
            return UNCONVERGED
        if abs(distance) <= tolerance:
            status = MOVED
            break
    if status >= NONFINITE:
        if taken == 0:  # nothing to go on: the point stays
            out[0], out[1], out[2], out[3] = p0, p1, p2, 0.0
            return status
        status = UNCONVERGED  # a later step met it: keep the last good point
    out[0], out[1], out[2], out[3] = x0, x1, x2, moved
    return status


@jit(cache=True, nogil=True)
def project_vertices(volume, sign, pad, background, noise, level, inverse_metric, voxel, steps,
                     tolerance, points, lo, hi, out, moved, status):
    """Project ``points[lo:hi]`` (index space) onto the level set: positions in ``out``,
    signed distances moved (voxels) in ``moved``, status codes in ``status``."""
    w = np.empty((6, 6))
    vg = np.empty(4)
    res = np.empty(4)
    for v in range(lo, hi):
        status[v] = _project(volume, sign, pad, background, noise, level, inverse_metric, voxel,
                             steps, tolerance, points[v, 0], points[v, 1], points[v, 2], w, vg,
                             res)
        out[v, 0], out[v, 1], out[v, 2] = res[0], res[1], res[2]
        moved[v] = res[3]


@jit(inline="always")
def _cone(linear, o, a0, a1, a2, b0, b1, b2, c0, c1, c2, sums):
    """Add the world-space triangle (a, b, c)'s 6 x cone volume about ``o`` and twice its
    area to ``sums[0:2]`` (a, b, c in index space, mapped by ``linear``; o in world)."""
    pa0 = linear[0, 0] * a0 + linear[0, 1] * a1 + linear[0, 2] * a2 - o[0]
    pa1 = linear[1, 0] * a0 + linear[1, 1] * a1 + linear[1, 2] * a2 - o[1]
    pa2 = linear[2, 0] * a0 + linear[2, 1] * a1 + linear[2, 2] * a2 - o[2]
    pb0 = linear[0, 0] * b0 + linear[0, 1] * b1 + linear[0, 2] * b2 - o[0]
    pb1 = linear[1, 0] * b0 + linear[1, 1] * b1 + linear[1, 2] * b2 - o[1]
    pb2 = linear[2, 0] * b0 + linear[2, 1] * b1 + linear[2, 2] * b2 - o[2]
    pc0 = linear[0, 0] * c0 + linear[0, 1] * c1 + linear[0, 2] * c2 - o[0]
    pc1 = linear[1, 0] * c0 + linear[1, 1] * c1 + linear[1, 2] * c2 - o[1]
    pc2 = linear[2, 0] * c0 + linear[2, 1] * c1 + linear[2, 2] * c2 - o[2]
    u0, u1, u2 = pb0 - pa0, pb1 - pa1, pb2 - pa2
    v0, v1, v2 = pc0 - pa0, pc1 - pa1, pc2 - pa2
    n0, n1, n2 = u1 * v2 - u2 * v1, u2 * v0 - u0 * v2, u0 * v1 - u1 * v0
    sums[0] += pa0 * n0 + pa1 * n1 + pa2 * n2
    sums[1] += math.sqrt(n0 * n0 + n1 * n1 + n2 * n2)
    return n0, n1, n2


@jit(inline="always")
def _count_point(status, moved, far, counts):
    """Count a projected point in a face's ``counts``: skipped (NaN or infinity, a flat
    gradient), unconverged, far (moved more than ``far`` voxels)."""
    if status == NONFINITE:
        counts[0] += 1
    elif status == FLAT:
        counts[1] += 1
    elif status == UNCONVERGED:
        counts[2] += 1
    if abs(moved) > far:
        counts[3] += 1


@jit(cache=True, nogil=True)
def face_sums(volume, sign, pad, background, noise, level, inverse_metric, voxel, steps, tolerance,
              linear, origin, far, thin, stride, index_vertices, projected, moved, status,
              faces, lo, hi, delta, counts):
    """For faces ``lo:hi``: ``delta[f]`` = the face's (volume, area) and those of the
    estimated true surface over it minus the face's (volumes as cones about ``origin``,
    in world coordinates less the affine's translation), and ``counts[f]``
    the face's :data:`COUNT_NAMES` (corners and edge midpoints skipped, unconverged or
    moved more than ``far`` voxels, sub-triangles flipped against the face, and for every
    ``stride``-th face the inward / outward ray test over ``thin`` voxels).

    The estimated surface over a face: P1, the triangle of its projected corners
    (``projected``, by :func:`project_vertices`), and P2, P1 split in 4 at its edge
    midpoints projected; both interpolate the level set, with chord errors in the ratio
    4 : 1, so Richardson's (4 P2 - P1) / 3 extrapolates their volume and area."""
    w = np.empty((6, 6))
    vg = np.empty(4)
    res = np.empty(4)
    mid = np.empty((3, 3))
    s0 = np.zeros(2)
    s1 = np.zeros(2)
    s2 = np.zeros(2)
    for f in range(lo, hi):
        for k in range(counts.shape[1]):
            counts[f, k] = 0
        a, b, c = faces[f, 0], faces[f, 1], faces[f, 2]
        s0[:] = 0.0
        s1[:] = 0.0
        s2[:] = 0.0
        m0, m1, m2 = _cone(linear, origin, index_vertices[a, 0], index_vertices[a, 1],
                           index_vertices[a, 2], index_vertices[b, 0], index_vertices[b, 1],
                           index_vertices[b, 2], index_vertices[c, 0], index_vertices[c, 1],
                           index_vertices[c, 2], s0)
        _cone(linear, origin, projected[a, 0], projected[a, 1], projected[a, 2],
              projected[b, 0], projected[b, 1], projected[b, 2], projected[c, 0],
              projected[c, 1], projected[c, 2], s1)
        for corner in range(3):
            v = faces[f, corner]
            _count_point(status[v], moved[v], far, counts[f])
        for e in range(3):  # midpoint of the edge opposite corner e+2: ab, bc, ca
            u = faces[f, e]
            v = faces[f, (e + 1) % 3]
            # the midpoint of P1's edge: the same bits from both faces of the edge
            st = _project(volume, sign, pad, background, noise, level, inverse_metric, voxel,
                          steps, tolerance, 0.5 * (projected[u, 0] + projected[v, 0]),
                          0.5 * (projected[u, 1] + projected[v, 1]),
                          0.5 * (projected[u, 2] + projected[v, 2]), w, vg, res)
            _count_point(st, res[3], far, counts[f])
            mid[e, 0], mid[e, 1], mid[e, 2] = res[0], res[1], res[2]
        # P2: corner triangles (a, ab, ca), (ab, b, bc), (ca, bc, c) and the middle one
        for t in range(4):
            if t == 0:
                p, q, r = projected[a], mid[0], mid[2]
            elif t == 1:
                p, q, r = mid[0], projected[b], mid[1]
            elif t == 2:
                p, q, r = mid[2], mid[1], projected[c]
            else:
                p, q, r = mid[0], mid[1], mid[2]
            n0, n1, n2 = _cone(linear, origin, p[0], p[1], p[2], q[0], q[1], q[2], r[0], r[1],
                               r[2], s2)
            if n0 * m0 + n1 * m1 + n2 * m2 < 0.0:
                counts[f, 4] += 1
        # Richardson: (4 P2 - P1) / 3, less the face
        delta[f, 0] = s0[0] / 6.0
        delta[f, 1] = s0[1] / 2.0
        delta[f, 2] = ((4.0 * s2[0] - s1[0]) / 3.0 - s0[0]) / 6.0
        delta[f, 3] = ((4.0 * s2[1] - s1[1]) / 3.0 - s0[1]) / 2.0
        if stride > 0 and f % stride == 0:
            counts[f, 7] = 1
            _thin_test(volume, sign, pad, background, noise, level, inverse_metric, voxel, thin,
                       projected, a, b, c, w, vg, counts[f])
    return 0


@jit(inline="always")
def _thin_test(volume, sign, pad, background, noise, level, inverse_metric, voxel, thin, projected,
               a, b, c, w, vg, count):
    """From the centroid of the projected corners, along the world gradient: ``count[5]``
    = 1 if going inward leaves the inside within ``thin`` voxels (at 1, 2, ... and
    ``thin`` voxels), ``count[6]`` = 1 if going outward re-enters it so soon."""
    x0 = (projected[a, 0] + projected[b, 0] + projected[c, 0]) / 3.0
    x1 = (projected[a, 1] + projected[b, 1] + projected[c, 1]) / 3.0
    x2 = (projected[a, 2] + projected[b, 2] + projected[c, 2]) / 3.0
    value_gradient(volume, sign, pad, background, noise, x0, x1, x2, w, vg)
    g0, g1, g2 = vg[1], vg[2], vg[3]
    h0 = inverse_metric[0, 0] * g0 + inverse_metric[0, 1] * g1 + inverse_metric[0, 2] * g2
    h1 = inverse_metric[1, 0] * g0 + inverse_metric[1, 1] * g1 + inverse_metric[1, 2] * g2
    h2 = inverse_metric[2, 0] * g0 + inverse_metric[2, 1] * g1 + inverse_metric[2, 2] * g2
    norm2 = g0 * h0 + g1 * h1 + g2 * h2
    if not (norm2 > 0.0 and math.isfinite(norm2)):
        return
    scale = voxel / math.sqrt(norm2)  # index step of one voxel (world) up the gradient
    n = int(math.ceil(thin))
    for direction in (1.0, -1.0):  # inward (up the gradient), then outward
        for m in range(1, n + 1):
            s = direction * scale * min(float(m), thin)
            value_gradient(volume, sign, pad, background, noise, x0 + s * h0, x1 + s * h1,
                           x2 + s * h2, w, vg)
            v = vg[0]
            if direction > 0.0 and v < level:
                count[5] = 1
                break
            if direction < 0.0 and v >= level:
                count[6] = 1
                break


@jit(cache=True, nogil=True)
def component_sums(labels, n_components, delta, counts, out_delta, out_counts):
    """Per component, in face order: the sums of ``delta`` and of ``counts``."""
    for f in range(labels.shape[0]):
        k = labels[f]
        for j in range(delta.shape[1]):
            out_delta[k, j] += delta[f, j]
        for j in range(counts.shape[1]):
            out_counts[k, j] += counts[f, j]
