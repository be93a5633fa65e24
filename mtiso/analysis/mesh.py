"""Topology and shape measures of a triangle mesh: edges, components, angles.

All of it is linear in the number of faces (no sort of the edge list). The work is split
in up to :data:`PIECES` pieces of at least :data:`PIECE_MIN` items, fixed by the size of
the mesh whatever the number of threads, run by a pool of ``numba.get_num_threads()``
threads (the kernels release the GIL; a thread that the machine slows down only delays
the pieces it takes, as in :func:`mtiso.extract`); each piece keeps its own partial sums
and histograms and they are added in piece order, so the results do not depend on the
thread count.
"""

from __future__ import annotations

import contextlib
from concurrent.futures import ThreadPoolExecutor

import numba
import numpy as np

from mtiso.analysis.normals import cell_at, corner_differences, interpolated_normal

PIECES = 16  # the work partition: at most this many pieces ...
PIECE_MIN = 4096  # ... of at least this many items (faces, vertices, voxels)
BIN_WIDTH = 0.01  # degrees: the angle histograms the percentiles are read from
N_BINS = 18000  # 0 to 180 degrees (plus one bin for 180 itself)


def _bounds(n):
    """The pieces ``(lo, hi)`` of ``range(n)``: a function of ``n`` only."""
    pieces = max(1, min(PIECES, n // PIECE_MIN))
    return [(piece * n // pieces, (piece + 1) * n // pieces) for piece in range(pieces)]


def _pool(n):
    """A context giving a pool of ``numba.get_num_threads()`` threads for work on ``n``
    items, or None (all in this thread) for one thread or a single piece."""
    threads = numba.get_num_threads()
    if threads == 1 or len(_bounds(n)) == 1:
        return contextlib.nullcontext()
    return ThreadPoolExecutor(max_workers=threads)


def _each_piece(pool, work, n):
    """``[work(piece, lo, hi) for each piece lo:hi of range(n)]``, run by ``pool``."""
    pieces = list(enumerate(_bounds(n)))
    if pool is None or len(pieces) == 1:
        return [work(piece, lo, hi) for piece, (lo, hi) in pieces]
    return [future.result() for future in [pool.submit(work, piece, lo, hi)
                                            for piece, (lo, hi) in pieces]]


@numba.njit(cache=True, nogil=True)
def _sort_edges(faces, n_vertices):
    """The 3m face edges bucketed by their smaller vertex (a counting sort).

    Returns ``start`` (bucket ``u`` is ``entry[start[u]:start[u + 1]]``) and ``entry``:
    the larger vertex << 32 | the face, in face order inside each bucket.
    """
    m = faces.shape[0]
    start = np.zeros(n_vertices + 1, np.int64)
    for f in range(m):
        a, b, c = faces[f, 0], faces[f, 1], faces[f, 2]
        start[min(a, b) + 1] += 1
        start[min(b, c) + 1] += 1
        start[min(c, a) + 1] += 1
    for u in range(n_vertices):
        start[u + 1] += start[u]
    fill = start[:-1].copy()
    entry = np.empty(3 * m, np.int64)
    for f in range(m):
        for k in range(3):
            a, b = faces[f, k], faces[f, (k + 1) % 3]
            u = min(a, b)
            entry[fill[u]] = (max(a, b) << 32) | f
            fill[u] += 1
    return start, entry


@numba.njit(cache=True, nogil=True)
def _match_buckets(start, entry, lo, hi, pairs, out, normals, areas, hist):
    """Unique edges of buckets ``lo:hi``, how many faces share each, and the face pairs
    of their 2-face edges.

    Matches inside each bucket by a linear scan (buckets hold ~6 entries on an
    isosurface), marking the matched entries (``entry`` is consumed). The two faces of
    each 2-face edge are written to ``pairs`` from row ``out`` on when ``pairs`` has
    rows; when ``normals`` has rows, the angle between their normals is measured,
    weighted by the smaller face area, into ``hist``. Returns the counts of edges,
    boundary edges, non-manifold edges and pairs, and the weight and weighted angle sums.
    """
    record, measure = pairs.shape[0] > 0, normals.shape[0] > 0
    n_edges = boundary = nonmanifold = n_pairs = 0
    weight_sum = angle_sum = 0.0
    for u in range(lo, hi):
        end = start[u + 1]
        for i in range(start[u], end):
            e = entry[i]
            if e < 0:
                continue
            other = e >> 32
            n_edges += 1
            multiplicity = 1
            partner = 0
            for j in range(i + 1, end):
                if entry[j] >> 32 == other:
                    multiplicity += 1
                    partner = entry[j]
                    entry[j] = -1
            if multiplicity == 1:
                boundary += 1
            elif multiplicity == 2:
                f, g = e & 0xFFFFFFFF, partner & 0xFFFFFFFF
                if record:
                    pairs[out + n_pairs, 0] = f
                    pairs[out + n_pairs, 1] = g
                n_pairs += 1
                weight = min(areas[f], areas[g]) if measure else 0.0  # 0: a degenerate face
                if weight > 0:
                    angle, bin_ = _degrees_and_bin(normals[f, 0] * normals[g, 0]
                                                   + normals[f, 1] * normals[g, 1]
                                                   + normals[f, 2] * normals[g, 2])
                    weight_sum += weight
                    angle_sum += weight * angle
                    hist[bin_] += weight
            else:
                nonmanifold += 1
    return n_edges, boundary, nonmanifold, n_pairs, weight_sum, angle_sum


def _match_edges(pool, start, entry, n_vertices, record, normals, areas):
    """:func:`_match_buckets` over the pieces of the vertices.

    With ``record``, each piece writes its pairs from row ``start[first bucket] // 2`` on
    (room enough: a pair takes two entries), and they are then moved together, in bucket
    order. Returns the counts and sums of :func:`_match_buckets` per piece, the pairs
    (none without ``record``) and the angle histograms per piece.
    """
    pairs = np.empty((len(entry) // 2 if record else 0, 2), np.int64)
    hist = np.zeros((len(_bounds(n_vertices)), N_BINS + 1))
    results = _each_piece(pool, lambda piece, lo, hi: _match_buckets(
        start, entry, lo, hi, pairs, start[lo] // 2, normals, areas, hist[piece]), n_vertices)
    counts = np.array([r[:4] for r in results], dtype=np.int64)
    sums = np.array([r[4:] for r in results], dtype=np.float64)
    if record:
        pairs = np.concatenate([pairs[start[lo] // 2:start[lo] // 2 + n]
                                for (lo, _), n in zip(_bounds(n_vertices), counts[:, 3])])
    return counts, pairs, sums, hist


def _check_size(n_faces, n_vertices):
    if n_faces >= 2 ** 31 or n_vertices >= 2 ** 31:
        raise ValueError("the edge table packs vertex and face numbers in 32 bits each")


def edge_table(faces, n_vertices):
    """Edge statistics of a triangle mesh.

    Parameters
    ----------
    faces : ndarray of int64, shape (m, 3)
    n_vertices : int

    Returns
    -------
    n_edges, boundary_edges, nonmanifold_edges : int
    pairs : ndarray of int64, shape (p, 2)
        The two faces of every edge shared by exactly two faces.
    """
    faces = np.ascontiguousarray(faces, dtype=np.int64)
    _check_size(len(faces), n_vertices)
    start, entry = _sort_edges(faces, int(n_vertices))
    with _pool(n_vertices) as pool:
        counts, pairs, _, _ = _match_edges(pool, start, entry, int(n_vertices), True,
                                           np.empty((0, 3)), np.empty(0))
    n_edges, boundary, nonmanifold, _ = (int(n) for n in counts.sum(axis=0))
    return n_edges, boundary, nonmanifold, pairs


@numba.njit(cache=True)
def _find(parent, x):
    while parent[x] != x:
        parent[x] = parent[parent[x]]
        x = parent[x]
    return x


@numba.njit(cache=True, nogil=True)
def _face_components(faces, n_vertices):
    """Connected-component label (0..k-1, in order of first face) of each face, through
    shared vertices; and the first vertex of each component's first face."""
    parent = np.arange(n_vertices, dtype=np.int32)
    for f in range(faces.shape[0]):
        a = _find(parent, faces[f, 0])
        for k in (1, 2):
            b = _find(parent, faces[f, k])
            if a < b:
                parent[b] = a
            elif b < a:
                parent[a] = b
                a = b
    label = np.full(n_vertices, -1, np.int64)
    first = np.empty(n_vertices, np.int64)
    k = 0
    out = np.empty(faces.shape[0], np.int64)
    for f in range(faces.shape[0]):
        root = _find(parent, faces[f, 0])
        if label[root] < 0:
            label[root] = k
            first[k] = faces[f, 0]
            k += 1
        out[f] = label[root]
    return out, k, first[:k]


def face_components(faces, n_vertices):
    """Label faces by connected component (faces sharing a vertex are connected).

    Returns
    -------
    labels : ndarray of int64, shape (m,)
        Components numbered in the order of their first face.
    count : int
    """
    faces = np.ascontiguousarray(faces, dtype=np.int64)
    labels, count, _ = _face_components(faces, int(n_vertices))
    return labels, int(count)


@numba.njit(cache=True, inline="always")
def _asin_ratio(z):
    """fdlibm's rational approximation R(z) of (asin(sqrt(z)) - sqrt(z)) / sqrt(z)^3."""
    p = z * (1.66666666666666657415e-01 + z * (-3.25565818622400915405e-01 + z * (
        2.01212532134862925881e-01 + z * (-4.00555345006794114027e-02 + z * (
            7.91534994289814532176e-04 + z * 3.47933107596021167570e-05)))))
    q = 1.0 + z * (-2.40339491173441421878e+00 + z * (2.02094576023350569471e+00 + z * (
        -6.88283971605453293030e-01 + z * 7.70381505559019352791e-02)))
    return p / q


@numba.njit(cache=True, inline="always")
def _acos(x):
    """arccos of x in [-1, 1] by fdlibm's rational approximation, inlined where the C
    library's acos is a call costing more than all else done per face. Within an ulp
    of it (the ``x > 0.5`` branch skips fdlibm's last correction, a division)."""
    if abs(x) < 0.5:
        return 1.57079632679489655800e+00 - (x - (6.12323399573676603587e-17
                                                 - x * _asin_ratio(x * x)))
    if x < 0:
        z = (1.0 + x) * 0.5
        s = np.sqrt(z)
        return 3.14159265358979311600e+00 - 2.0 * (s + (_asin_ratio(z) * s
                                                         - 6.12323399573676603587e-17))
    z = (1.0 - x) * 0.5
    s = np.sqrt(z)
    return 2.0 * (s + s * _asin_ratio(z))


@numba.njit(cache=True, inline="always")
def _degrees_and_bin(cosine):
    """The angle (degrees) of a cosine, and its 0.01-degree histogram bin.

    The bin is the one ``np.degrees(np.arccos(cosine)) / BIN_WIDTH`` falls in: where
    the fast :func:`_acos` lands within 1e-9 bins of an edge (it is within ~1e-11 of
    the library's value), the library's acos decides.
    """
    c = min(1.0, max(-1.0, cosine))
    if c == 1.0:
        return 0.0, 0
    angle = np.degrees(_acos(c))
    scaled = angle * (1.0 / BIN_WIDTH)
    if abs(scaled - np.rint(scaled)) < 1e-9:
        angle = np.degrees(np.arccos(c))
        return angle, min(int(angle / BIN_WIDTH), N_BINS)
    return angle, min(int(scaled), N_BINS)


@numba.njit(cache=True, nogil=True)
def _measure_faces(vertices, faces, lo, hi, labels, origins, reference, data, inverse,
                translation, degenerate_area, normals, areas, volumes, quality_hist,
                accuracy_hist):
    """Everything per face, for faces ``lo:hi``.

    Writes the unit normals and areas (for the pair angles) and the signed volume of
    each face's cone from its component's origin; adds to the two angle histograms of
    the piece; returns its area, accuracy weight and weighted angle sums and its
    degenerate and sliver counts.
    """
    analytic = reference.shape[0] > 0
    area_sum = weight_sum = angle_sum = 0.0
    degenerate = slivers = 0
    # consecutive faces often lie in one lattice cell: its differences are read once
    differences = np.empty((8, 3))
    ci = cj = ck = -1
    for f in range(lo, hi):
        a, b, c = faces[f, 0], faces[f, 1], faces[f, 2]
        ax, ay, az = vertices[a, 0], vertices[a, 1], vertices[a, 2]
        bx, by, bz = vertices[b, 0], vertices[b, 1], vertices[b, 2]
        cx, cy, cz = vertices[c, 0], vertices[c, 1], vertices[c, 2]
        ux, uy, uz = bx - ax, by - ay, bz - az
        vx, vy, vz = cx - ax, cy - ay, cz - az
        nx, ny, nz = uy * vz - uz * vy, uz * vx - ux * vz, ux * vy - uy * vx
        double_area = np.sqrt(nx * nx + ny * ny + nz * nz)
        area = 0.5 * double_area
        areas[f] = area
        area_sum += area
        degenerate += area <= degenerate_area
        ex = ey = ez = 0.0
        if double_area > 0:
            ex, ey, ez = nx / double_area, ny / double_area, nz / double_area
        normals[f, 0], normals[f, 1], normals[f, 2] = ex, ey, ez
        # a . (b x c) about the component's origin o, as (a - o) . ((b - a) x (c - a))
        k = labels[f]
        volumes[f] = ((ax - origins[k, 0]) * nx + (ay - origins[k, 1]) * ny
                      + (az - origins[k, 2]) * nz) / 6.0
        # the smallest angle is opposite the shortest side (law of cosines)
        s0 = np.sqrt((cx - bx) ** 2 + (cy - by) ** 2 + (cz - bz) ** 2)
        s1 = np.sqrt(vx * vx + vy * vy + vz * vz)
        s2 = np.sqrt(ux * ux + uy * uy + uz * uz)
        short = min(s0, min(s1, s2))
        long_ = max(s0, max(s1, s2))
        mid = s0 + s1 + s2 - short - long_
        smallest, bin_ = 0.0, 0
        if mid * long_ > 0:
            smallest, bin_ = _degrees_and_bin(
                (mid * mid + long_ * long_ - short * short) / (2.0 * mid * long_))
        quality_hist[bin_] += 1
        slivers += smallest < 10.0
        # accuracy against the reference normal at the centroid
        if analytic:
            rx, ry, rz = reference[f, 0], reference[f, 1], reference[f, 2]
        else:
            i, j, l, fx, fy, fz = cell_at(data, inverse, translation, (ax + bx + cx) / 3.0,
                                        (ay + by + cy) / 3.0, (az + bz + cz) / 3.0)
            if i != ci or j != cj or l != ck:
                corner_differences(data, i, j, l, differences)
                ci, cj, ck = i, j, l
            rx, ry, rz = interpolated_normal(differences, inverse, fx, fy, fz)
        # skip faces without a direction: zero area, or where the gradient vanishes
        if area > 0 and rx * rx + ry * ry + rz * rz > 0.25:
            angle, bin_ = _degrees_and_bin(ex * rx + ey * ry + ez * rz)
            weight_sum += area
            angle_sum += area * angle
            accuracy_hist[bin_] += area
    return area_sum, weight_sum, angle_sum, degenerate, slivers


@numba.njit(cache=True)
def _component_sums(labels, count, volumes, areas):
    """Per component, in face order: the number of faces and the sums of their cone
    volumes and areas."""
    n_faces = np.zeros(count, np.int64)
    volume = np.zeros(count)
    area = np.zeros(count)
    for f in range(labels.shape[0]):
        k = labels[f]
        n_faces[k] += 1
        volume[k] += volumes[f]
        area[k] += areas[f]
    return n_faces, volume, area


def _histogram_stats(hist, total, weighted_sum, quantiles):
    """Weighted mean and quantiles (upper bin edges) from an angle histogram."""
    if total <= 0:
        return None, [None] * len(quantiles)
    cumulative = np.cumsum(hist)
    values = [(int(np.searchsorted(cumulative, q * total)) + 1) * BIN_WIDTH for q in quantiles]
    return float(weighted_sum / total), values


def face_centroids(vertices, faces):
    """The centroid of each face.

    Parameters
    ----------
    vertices : ndarray, shape (n, 3)
    faces : ndarray of int, shape (m, 3)

    Returns
    -------
    ndarray, shape (m, 3)
        ``(a + b + c) / 3`` (in that order: the centroid the gradient is taken at).
    """
    vertices = np.asarray(vertices, dtype=np.float64)
    faces = np.asarray(faces)
    return (vertices[faces[:, 0]] + vertices[faces[:, 1]] + vertices[faces[:, 2]]) / 3.0


def surface_statistics(vertices, faces, *, reference=None, data=None, affine=None,
                       degenerate_area=0.0):
    """Topology, components, measures and angle statistics of a triangle mesh.

    Two serial passes side by side (the edges bucketed by vertex, the component labels),
    then two parallel ones: over the faces, and over the edge buckets, which also
    measures the angles across manifold edges. No per-face array is returned.

    Parameters
    ----------
    vertices : ndarray, shape (n, 3)
    faces : ndarray of int, shape (m, 3)
        Wound outward.
    reference : ndarray, shape (m, 3), optional
        The true outward unit normal at each face centroid. Without it, minus the
        gradient of ``data`` (index-to-world ``affine``) at the centroid is used.
    data : ndarray, shape (n0, n1, n2), optional
        Needed without ``reference``.
    affine : ndarray, shape (4, 4), optional
        Index-to-world matrix of ``data``.
    degenerate_area : float
        Faces of at most this area count as degenerate.

    Returns
    -------
    dict
        ``edges``, ``boundary_edges``, ``nonmanifold_edges``, ``components``,
        ``degenerate_faces``, ``area`` (total), ``component_faces``,
        ``component_volume``, ``component_area`` (arrays, components numbered in the
        order of their first face; volumes signed, by the divergence theorem about the
        component's first vertex), and in degrees: ``accuracy`` (area-weighted angle to
        the reference normal; faces without area or reference skipped), ``smoothness``
        (angle across manifold edges, weighted by the smaller face area) and
        ``quality`` (the smallest angle of each face), each ``(mean, [p95])``, quality
        ``(share under 10 degrees, [p5, p50, p95])``. Percentiles are upper edges of
        0.01-degree bins; None when nothing is weighted.
    """
    from mtiso.analysis.normals import index_map

    vertices = np.ascontiguousarray(vertices, dtype=np.float64)
    faces = np.ascontiguousarray(faces, dtype=np.int64)
    n_vertices, m = len(vertices), len(faces)
    _check_size(m, n_vertices)
    if reference is None:
        reference = np.empty((0, 3))
        inverse, translation = index_map(affine)
    else:
        reference = np.ascontiguousarray(reference, dtype=np.float64)
        data, inverse, translation = np.zeros((1, 1, 1)), np.eye(3), np.zeros(3)
    normals, areas, volumes = np.empty((m, 3)), np.empty(m), np.empty(m)
    quality_hist = np.zeros((len(_bounds(m)), N_BINS + 1), np.int64)
    accuracy_hist = np.zeros((len(_bounds(m)), N_BINS + 1))
    with _pool(m) as pool:
        # the two serial passes side by side; the faces need the component labels
        buckets = pool and pool.submit(_sort_edges, faces, n_vertices)
        labels, count, first = _face_components(faces, n_vertices)
        origins = vertices[first]
        face_sums = _each_piece(pool, lambda piece, lo, hi: _measure_faces(
            vertices, faces, lo, hi, labels, origins, reference, data, inverse, translation,
            float(degenerate_area), normals, areas, volumes, quality_hist[piece],
            accuracy_hist[piece]), m)
        start, entry = buckets.result() if pool else _sort_edges(faces, n_vertices)
        edge_counts, _, pair_sums, smooth_hist = _match_edges(pool, start, entry, n_vertices,
                                                              False, normals, areas)
    comp_faces, comp_volume, comp_area = _component_sums(labels, count, volumes, areas)
    # the pieces' partial sums added in piece order
    area, weight, weighted_angle = np.array([r[:3] for r in face_sums]).sum(axis=0)
    degenerate, slivers = np.array([r[3:] for r in face_sums], dtype=np.int64).sum(axis=0)
    (n_edges, boundary, nonmanifold, _), (pair_weight, pair_angle) = (
        edge_counts.sum(axis=0), pair_sums.sum(axis=0))
    accuracy = _histogram_stats(accuracy_hist.sum(axis=0), weight, weighted_angle, (0.95,))
    smoothness = _histogram_stats(smooth_hist.sum(axis=0), pair_weight, pair_angle, (0.95,))
    _, quantiles = _histogram_stats(quality_hist.sum(axis=0), m, 0.0, (0.05, 0.5, 0.95))
    return {"edges": int(n_edges), "boundary_edges": int(boundary),
            "nonmanifold_edges": int(nonmanifold), "components": int(count),
            "degenerate_faces": int(degenerate), "area": float(area),
            "component_faces": comp_faces, "component_volume": comp_volume,
            "component_area": comp_area, "accuracy": accuracy, "smoothness": smoothness,
            "quality": (float(slivers / m) if m else None, quantiles)}


@numba.njit(cache=True, nogil=True)
def _count_at_least(flat, level, lo, hi):
    n = 0
    for i in range(lo, hi):
        n += flat[i] >= level  # NaN is not
    return n


def count_at_least(data, level):
    """How many values of a volume are at least ``level``, without a mask array.

    Parameters
    ----------
    data : ndarray
        Any numeric dtype and memory order.
    level : float

    Returns
    -------
    int
        The number of values ``>= level``, compared in float64 as :func:`mtiso.extract`
        decides what is inside; NaN is not.
    """
    data = np.asarray(data)
    if data.flags.f_contiguous:
        data = data.T
    flat = np.ascontiguousarray(data).reshape(-1)
    level = float(level)
    with _pool(flat.size) as pool:
        return int(sum(_each_piece(pool, lambda _, lo, hi: _count_at_least(flat, level, lo, hi),
                                   flat.size)))
