"""The passes of :func:`mtiso.analysis.mesh.surface_statistics` in plain numpy, for small
meshes: the same numbers, bit for bit, without the seconds numba takes to compile its
kernels on a first run (the README's quick start makes a mesh of this size).

Every sum is taken in the kernels' order (np.cumsum and np.bincount add in element
order), the arithmetic is the kernels' operation by operation, and the work is split in
the same pieces, so the results are equal, not just close; tests/test_analysis.py runs
both on the same meshes and compares every field. It keeps several arrays per face
and is several times slower than the kernels, which is why only small meshes take it.
"""

from __future__ import annotations

import math

import numpy as np

from mtiso.analysis.angles import BIN_WIDTH, N_BINS, asin_ratio


def _sequential_sum(values):
    """``sum(values)`` added in order, as a kernel's loop adds (numpy's sum pairs)."""
    return float(np.cumsum(values)[-1]) if len(values) else 0.0


def _acos(x):
    """:func:`mtiso.analysis.mesh._acos`, elementwise, for x in [-1, 1]."""
    middle = 1.57079632679489655800e+00 - (x - (6.12323399573676603587e-17
                                                - x * asin_ratio(x * x)))
    z = (1.0 + x) * 0.5
    s = np.sqrt(z)
    negative = 3.14159265358979311600e+00 - 2.0 * (s + (asin_ratio(z) * s
                                                         - 6.12323399573676603587e-17))
    z = (1.0 - x) * 0.5
    s = np.sqrt(z)
    positive = 2.0 * (s + s * asin_ratio(z))
    return np.where(np.abs(x) < 0.5, middle, np.where(x < 0, negative, positive))


def degrees_and_bin(cosine):
    """:func:`mtiso.analysis.mesh.degrees_and_bin`, elementwise (finite cosines)."""
    c = np.minimum(1.0, np.maximum(-1.0, cosine))
    angle = np.degrees(_acos(c))
    scaled = angle * (1.0 / BIN_WIDTH)
    bins = np.minimum(scaled.astype(np.int64), N_BINS)
    edge = np.flatnonzero(np.abs(scaled - np.rint(scaled)) < 1e-9)
    if len(edge):  # the library's acos decides, as in the kernel (math.acos is it)
        exact = np.degrees(np.array([math.acos(value) for value in c[edge]]))
        angle[edge] = exact
        bins[edge] = np.minimum((exact / BIN_WIDTH).astype(np.int64), N_BINS)
    one = c == 1.0
    angle[one], bins[one] = 0.0, 0
    return angle, bins


def _components(n, a, b):
    """The root (smallest node) of each of nodes ``0..n-1``'s connected component, the
    graph's links being ``a[i] - b[i]``: smallest labels hooked across the links, then
    pointer jumping, until nothing moves."""
    label = np.arange(n)
    while True:
        ends_a, ends_b = label[a], label[b]
        smaller = np.minimum(ends_a, ends_b)
        hooked = label.copy()
        np.minimum.at(hooked, ends_a, smaller)
        np.minimum.at(hooked, ends_b, smaller)
        while True:
            jumped = hooked[hooked]
            if np.array_equal(jumped, hooked):
                break
            hooked = jumped
        if np.array_equal(hooked, label):
            return label
        label = hooked


def merge_positions(vertices):
    """:func:`mtiso.analysis.mesh.merge_positions` of finite vertices, by sorting them
    (-0.0 equals 0.0 there too)."""
    n = len(vertices)
    order = np.lexsort(vertices.T[::-1])  # stable: the first vertex of a position first
    ordered = vertices[order]
    new = np.ones(n, bool)
    new[1:] = (ordered[1:] != ordered[:-1]).any(axis=1)
    position = np.cumsum(new) - 1
    first = order[new]
    rank = np.empty(len(first), np.int64)
    rank[np.argsort(first)] = np.arange(len(first))
    merged = np.empty(n, np.int64)
    merged[order] = rank[position]
    return merged, len(first)


def _corners(vertices, faces):
    """The three corners' coordinates, as 9 arrays ax, ay, az, bx, ..., cz."""
    return [vertices[faces[:, k], axis] for k in range(3) for axis in range(3)]


def face_normals(vertices, faces):
    """:func:`mtiso.analysis.mesh._face_normal` of every face: unit normals, areas."""
    ax, ay, az, bx, by, bz, cx, cy, cz = _corners(vertices, faces)
    ux, uy, uz = bx - ax, by - ay, bz - az
    vx, vy, vz = cx - ax, cy - ay, cz - az
    nx, ny, nz = uy * vz - uz * vy, uz * vx - ux * vz, ux * vy - uy * vx
    double_area = np.sqrt(nx * nx + ny * ny + nz * nz)
    has_area = double_area > 0
    safe = np.where(has_area, double_area, 1.0)
    return (np.where(has_area, nx / safe, 0.0), np.where(has_area, ny / safe, 0.0),
            np.where(has_area, nz / safe, 0.0), np.where(has_area, 0.5 * double_area, 0.0))


def _gradient_reference(vertices, faces, data, inverse, translation):
    """The reference normal of each face where the kernel computes it: minus the
    trilinearly interpolated central differences of ``data`` at the centroid
    (:mod:`mtiso.analysis.normals`, the same arithmetic)."""
    ax, ay, az, bx, by, bz, cx, cy, cz = _corners(vertices, faces)
    d = ((ax + bx + cx) / 3.0 - translation[0], (ay + by + cy) / 3.0 - translation[1],
         (az + bz + cz) / 3.0 - translation[2])
    cell, fraction = [], []
    for axis in range(3):
        x = inverse[axis, 0] * d[0] + inverse[axis, 1] * d[1] + inverse[axis, 2] * d[2]
        i = np.minimum(np.maximum(np.floor(x).astype(np.int64), 0),
                       max(data.shape[axis] - 2, 0))
        cell.append(i)
        fraction.append(x - i)
    # numba's float() keeps a float32 a float32: the kernel subtracts in the data's
    # floating type, and in float64 only integers
    wide = np.float64 if data.dtype.kind != "f" else data.dtype
    g = [np.zeros(len(faces)) for _ in range(3)]
    for dx in range(2):
        wx = fraction[0] if dx else 1.0 - fraction[0]
        for dy in range(2):
            wy = fraction[1] if dy else 1.0 - fraction[1]
            for dz in range(2):
                w = wx * wy * (fraction[2] if dz else 1.0 - fraction[2])
                point = [np.minimum(cell[axis] + step, data.shape[axis] - 1)
                         for axis, step in enumerate((dx, dy, dz))]
                for axis in range(3):
                    lo, hi = list(point), list(point)
                    lo[axis] = np.maximum(point[axis] - 1, 0)
                    hi[axis] = np.minimum(point[axis] + 1, data.shape[axis] - 1)
                    steps = hi[axis] - lo[axis]
                    with np.errstate(invalid="ignore", divide="ignore"):
                        difference = np.where(steps > 0, (
                            data[tuple(hi)].astype(wide) - data[tuple(lo)].astype(wide)
                        ).astype(np.float64) / steps, 0.0)
                    g[axis] += w * difference
    o = [-(inverse[0, axis] * g[0] + inverse[1, axis] * g[1] + inverse[2, axis] * g[2])
         for axis in range(3)]
    norm = np.sqrt(o[0] * o[0] + o[1] * o[1] + o[2] * o[2])
    has_norm = norm > 0  # NaN data fail this test too and stay zero
    safe = np.where(has_norm, norm, 1.0)
    return [np.where(has_norm, component / safe, 0.0) for component in o]


def measure_faces(vertices, faces, normals, reference, data, inverse, translation,
                  degenerate_area, quality_hist, accuracy_hist, pieces):
    """:func:`mtiso.analysis.mesh._measure_faces` over ``pieces`` (the face ranges
    ``(lo, hi)`` of mesh.piece_bounds): the list of each piece's sums; the histograms
    ``(piece, bin)`` are filled."""
    ex, ey, ez, area = normals
    ax, ay, az, bx, by, bz, cx, cy, cz = _corners(vertices, faces)
    ux, uy, uz = bx - ax, by - ay, bz - az
    vx, vy, vz = cx - ax, cy - ay, cz - az
    s0 = np.sqrt((cx - bx) ** 2 + (cy - by) ** 2 + (cz - bz) ** 2)
    s1 = np.sqrt(vx * vx + vy * vy + vz * vz)
    s2 = np.sqrt(ux * ux + uy * uy + uz * uz)
    short = np.minimum(s0, np.minimum(s1, s2))
    long_ = np.maximum(s0, np.maximum(s1, s2))
    mid = s0 + s1 + s2 - short - long_
    has_angle = mid * long_ > 0
    safe = np.where(has_angle, 2.0 * mid * long_, 1.0)
    smallest, quality_bin = degrees_and_bin(
        np.where(has_angle, (mid * mid + long_ * long_ - short * short) / safe, 1.0))
    if len(reference):
        rx, ry, rz = reference[:, 0], reference[:, 1], reference[:, 2]
    else:
        rx, ry, rz = _gradient_reference(vertices, faces, data, inverse, translation)
    with np.errstate(invalid="ignore"):  # NaN reference normals are skipped
        directed = (area > 0) & (rx * rx + ry * ry + rz * rz > 0.25)
    accuracy, accuracy_bin = degrees_and_bin(
        np.where(directed, ex * rx + ey * ry + ez * rz, 1.0))
    sums = []
    for piece, (lo, hi) in enumerate(pieces):
        quality_hist[piece] += np.bincount(quality_bin[lo:hi], minlength=N_BINS + 1)
        keep = lo + np.flatnonzero(directed[lo:hi])
        accuracy_hist[piece] += np.bincount(accuracy_bin[keep], area[keep], N_BINS + 1)
        sums.append((_sequential_sum(area[lo:hi]), _sequential_sum(area[keep]),
                     _sequential_sum(area[keep] * accuracy[keep]),
                     int(np.count_nonzero(area[lo:hi] <= degenerate_area)),
                     int(np.count_nonzero(smallest[lo:hi] < 10.0))))
    return sums


def measure_fans(faces, merged, count, normals, hist, pieces):
    """:func:`mtiso.analysis.mesh._measure_fans` over ``pieces`` (ranges of the merged
    vertices, of mesh.piece_bounds; no defect marks): the list of each piece's counts
    and sums; ``hist`` ``(piece, bin)`` is filled."""
    m = len(faces)
    corner = merged[faces]
    # half-edge k of a face runs from its corner k (number 3 f + k) to corner k + 1
    start, end = corner.ravel(), corner[:, [1, 2, 0]].ravel()
    tail = np.arange(3 * m)
    head = tail - tail % 3 + (tail + 1) % 3
    keep = start != end
    start, end, tail, head = start[keep], end[keep], tail[keep], head[keep]
    lo, hi = np.minimum(start, end), np.maximum(start, end)
    order = np.argsort(lo * count + hi, kind="stable")  # by edge, then face
    start, lo, hi, tail, head = start[order], lo[order], hi[order], tail[order], head[order]
    owner = tail // 3
    first = np.ones(len(lo), bool)
    first[1:] = (lo[1:] != lo[:-1]) | (hi[1:] != hi[:-1])
    edge = np.cumsum(first) - 1
    begin = np.flatnonzero(first)
    faces_on_edge = np.bincount(edge, minlength=len(begin))
    forward = np.bincount(edge, start == lo, len(begin))
    # the faces around each vertex u, as their corners at u, joined across each edge
    # (u, w) (the corner of each face on it to that of the edge's first), and joined
    # within a face with two corners at u
    at_lo, at_hi = np.where(start == lo, tail, head), np.where(start == lo, head, tail)
    same = corner == corner[:, [1, 2, 0]]
    pairs = np.flatnonzero(same.ravel())
    root = _components(3 * m, np.concatenate([at_lo, at_hi, pairs]),
                       np.concatenate([at_lo[begin[edge]], at_hi[begin[edge]],
                                       pairs - pairs % 3 + (pairs + 1) % 3]))
    groups = np.bincount(corner.ravel()[root == np.arange(3 * m)], minlength=count)
    edge_vertex = lo[begin]
    manifold = np.flatnonzero((faces_on_edge == 2) & (forward == 1))
    f, g = owner[begin[manifold]], owner[begin[manifold] + 1]
    (fx, fy, fz, area), (gx, gy, gz) = normals, (normals[k][g] for k in range(3))
    weight = np.minimum(area[f], area[g])  # 0: a degenerate face
    angle, bins = degrees_and_bin(fx[f] * gx + fy[f] * gy + fz[f] * gz)
    used = np.bincount(corner.ravel(), minlength=count) > 0
    manifold_vertex = edge_vertex[manifold]
    sums = []
    for piece, (first_vertex, last_vertex) in enumerate(pieces):
        edges = (first_vertex <= edge_vertex) & (edge_vertex < last_vertex)
        on = faces_on_edge[edges]
        keep = np.flatnonzero((first_vertex <= manifold_vertex)
                              & (manifold_vertex < last_vertex) & (weight > 0))
        hist[piece] += np.bincount(bins[keep], weight[keep], N_BINS + 1)
        sums.append((int(np.count_nonzero(used[first_vertex:last_vertex])),
                     int(np.count_nonzero(edges)), int(np.count_nonzero(on == 1)),
                     int(np.count_nonzero(on > 2)),
                     int(np.count_nonzero((on == 2) & (forward[edges] != 1))),
                     int(np.count_nonzero(groups[first_vertex:last_vertex] > 1)),
                     _sequential_sum(weight[keep]), _sequential_sum(weight[keep] * angle[keep])))
    return sums


def merged_components(vertices, faces, merged, count):
    """:func:`mtiso.analysis.mesh._merged_components`."""
    corner = merged[faces]
    root = _components(count, np.concatenate([corner[:, 0], corner[:, 0]]),
                       np.concatenate([corner[:, 1], corner[:, 2]]))[corner[:, 0]]
    _, first_face, label = np.unique(root, return_index=True, return_inverse=True)
    rank = np.empty(len(first_face), np.int64)
    rank[np.argsort(first_face)] = np.arange(len(first_face))
    label = rank[label.ravel()]
    n = len(first_face)
    origin = vertices[faces[np.sort(first_face), 0]][label]
    ax, ay, az, bx, by, bz, cx, cy, cz = _corners(vertices, faces)
    ux, uy, uz = bx - ax, by - ay, bz - az
    vx, vy, vz = cx - ax, cy - ay, cz - az
    nx, ny, nz = uy * vz - uz * vy, uz * vx - ux * vz, ux * vy - uy * vx
    area = 0.5 * np.sqrt(nx * nx + ny * ny + nz * nz)
    cone = ((ax - origin[:, 0]) * nx + (ay - origin[:, 1]) * ny
            + (az - origin[:, 2]) * nz) / 6.0
    return (np.bincount(label, minlength=n), np.bincount(label, cone, n),
            np.bincount(label, area, n))
