"""Topology and shape measures of a triangle mesh: edges, components, angles.

The topology is that of the mesh after merging vertices at equal positions (what a
reader of the file that merges them, as every STL reader does, sees). All of it is
linear in the number of faces (a hash of the positions, no sort of the edge list), and
keeps no per-face array but the faces around each vertex. The work is split in up to
:data:`PIECES` pieces of at least :data:`PIECE_MIN` items, fixed by the size of the mesh
whatever the number of threads, run by a pool of ``numba.get_num_threads()`` threads
(the kernels release the GIL; a thread that the machine slows down only delays the
pieces it takes, as in :func:`mtiso.extract`); each piece keeps its own partial sums and
histograms and they are added in piece order, and the serial passes (the merge, the
fans, the components) go in vertex and face order, so the results do not depend on the
thread count.
"""

from __future__ import annotations

import contextlib
from concurrent.futures import ThreadPoolExecutor

import numba
import numpy as np

from mtiso.analysis.angles import BIN_WIDTH, N_BINS, asin_ratio
from mtiso.analysis.normals import cell_at, corner_differences, interpolated_normal

PIECES = 16  # the work partition: at most this many pieces ...
PIECE_MIN = 4096  # ... of at least this many items (faces, vertices, voxels)
# up to this many faces (with finite vertices) surface_statistics runs in plain numpy
# (mtiso.analysis.smallmesh): the same results, in up to ~0.2 s more than the kernels
# (measured: 0.12 s against 0.02 s at 11k faces), without their ~10 s of compilation
# on a first run
SMALL_MESH = 20_000


def piece_bounds(n):
    """The pieces ``(lo, hi)`` of ``range(n)``: a function of ``n`` only."""
    pieces = max(1, min(PIECES, n // PIECE_MIN))
    return [(piece * n // pieces, (piece + 1) * n // pieces) for piece in range(pieces)]


def _pool(n):
    """A context giving a pool of ``numba.get_num_threads()`` threads for work on ``n``
    items, or None (all in this thread) for one thread or a single piece."""
    threads = numba.get_num_threads()
    if threads == 1 or len(piece_bounds(n)) == 1:
        return contextlib.nullcontext()
    return ThreadPoolExecutor(max_workers=threads)


def _each_piece(pool, work, n):
    """``[work(piece, lo, hi) for each piece lo:hi of range(n)]``, run by ``pool``."""
    pieces = list(enumerate(piece_bounds(n)))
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
def _match_buckets(start, entry, lo, hi, pairs, out):
    """Unique edges of buckets ``lo:hi``, how many faces share each, and the face pairs
    of their 2-face edges.

    Matches inside each bucket by a linear scan (buckets hold ~6 entries on an
    isosurface), marking the matched entries (``entry`` is consumed). The two faces of
    each 2-face edge are written to ``pairs`` from row ``out`` on. Returns the counts of
    edges, boundary edges, non-manifold edges and pairs.
    """
    n_edges = boundary = nonmanifold = n_pairs = 0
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
                pairs[out + n_pairs, 0] = e & 0xFFFFFFFF
                pairs[out + n_pairs, 1] = partner & 0xFFFFFFFF
                n_pairs += 1
            else:
                nonmanifold += 1
    return n_edges, boundary, nonmanifold, n_pairs


def _check_size(n_faces, n_vertices):
    if n_faces >= 2 ** 31 or n_vertices >= 2 ** 31:
        raise ValueError("the edge table packs vertex and face numbers in 32 bits each")


def edge_table(faces, n_vertices):
    """Edge statistics of a triangle mesh, by vertex index (no position merge).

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
    n_vertices = int(n_vertices)
    _check_size(len(faces), n_vertices)
    start, entry = _sort_edges(faces, n_vertices)
    # each piece writes its pairs from row start[first bucket] // 2 on (room enough: a
    # pair takes two entries); they are then moved together, in bucket order
    pairs = np.empty((len(entry) // 2, 2), np.int64)
    with _pool(n_vertices) as pool:
        results = _each_piece(pool, lambda _, lo, hi: _match_buckets(
            start, entry, lo, hi, pairs, start[lo] // 2), n_vertices)
    counts = np.array(results, dtype=np.int64).reshape(-1, 4)
    pairs = np.concatenate([pairs[start[lo] // 2:start[lo] // 2 + n]
                            for (lo, _), n in zip(piece_bounds(n_vertices), counts[:, 3])])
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


_asin_ratio = numba.njit(cache=True, inline="always")(asin_ratio)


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
def degrees_and_bin(cosine):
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


@numba.njit(cache=True, inline="always")
def _face_normal(vertices, faces, f):
    """The unit normal (zero without area) and the area of face ``f``."""
    a, b, c = faces[f, 0], faces[f, 1], faces[f, 2]
    ux, uy, uz = (vertices[b, 0] - vertices[a, 0], vertices[b, 1] - vertices[a, 1],
                  vertices[b, 2] - vertices[a, 2])
    vx, vy, vz = (vertices[c, 0] - vertices[a, 0], vertices[c, 1] - vertices[a, 1],
                  vertices[c, 2] - vertices[a, 2])
    nx, ny, nz = uy * vz - uz * vy, uz * vx - ux * vz, ux * vy - uy * vx
    double_area = np.sqrt(nx * nx + ny * ny + nz * nz)
    if double_area > 0:
        return nx / double_area, ny / double_area, nz / double_area, 0.5 * double_area
    return 0.0, 0.0, 0.0, 0.0


@numba.njit(cache=True, nogil=True)
def _measure_faces(vertices, faces, lo, hi, reference, data, inverse, translation,
                   degenerate_area, quality_hist, accuracy_hist):
    """Everything per face that needs no neighbour, for faces ``lo:hi``.

    Adds to the two angle histograms of the piece; returns its area, accuracy weight and
    weighted angle sums and its degenerate and sliver counts.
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
        ex, ey, ez, area = _face_normal(vertices, faces, f)
        area_sum += area
        degenerate += area <= degenerate_area  # two corners at one position: area 0
        # the smallest angle is opposite the shortest side (law of cosines)
        s0 = np.sqrt((cx - bx) ** 2 + (cy - by) ** 2 + (cz - bz) ** 2)
        s1 = np.sqrt(vx * vx + vy * vy + vz * vz)
        s2 = np.sqrt(ux * ux + uy * uy + uz * uz)
        short = min(s0, min(s1, s2))
        long_ = max(s0, max(s1, s2))
        mid = s0 + s1 + s2 - short - long_
        smallest, bin_ = 0.0, 0
        if mid * long_ > 0:
            smallest, bin_ = degrees_and_bin(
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
            angle, bin_ = degrees_and_bin(ex * rx + ey * ry + ez * rz)
            weight_sum += area
            angle_sum += area * angle
            accuracy_hist[bin_] += area
    return area_sum, weight_sum, angle_sum, degenerate, slivers


_NEGATIVE_ZERO = np.uint64(1 << 63)  # the bits of -0.0, which equals 0.0


@numba.njit(cache=True, nogil=True)
def _merge_positions(vertices, bits):
    """The merged number of each vertex (0.. in order of first occurrence: vertices at
    equal positions share one) and how many there are, by an open-addressing hash of
    the coordinates' bits; one pass in vertex order, so the numbering is fixed."""
    n = vertices.shape[0]
    size = 16
    while size < 2 * n:
        size *= 2
    mask = np.uint64(size - 1)
    table = np.full(size, -1, np.int32)  # the first vertex seen at a position
    merged = np.empty(n, np.int32)
    count = 0
    for v in range(n):
        h = np.uint64(0x9E3779B97F4A7C15)
        for k in range(3):
            word = bits[v, k]
            if word == _NEGATIVE_ZERO:
                word = np.uint64(0)
            h = (h ^ word) * np.uint64(0xFF51AFD7ED558CCD)
            h ^= h >> np.uint64(33)
        slot = h & mask
        while True:
            first = table[slot]
            if first < 0:
                table[slot] = v
                merged[v] = count
                count += 1
                break
            if (vertices[first, 0] == vertices[v, 0] and vertices[first, 1] == vertices[v, 1]
                    and vertices[first, 2] == vertices[v, 2]):
                merged[v] = merged[first]
                break
            slot = (slot + np.uint64(1)) & mask
    return merged, count


def merge_positions(vertices):
    """Number the vertices by position: vertices at equal positions get one number.

    Parameters
    ----------
    vertices : ndarray, shape (n, 3)

    Returns
    -------
    merged : ndarray of int32, shape (n,)
        The number of each vertex's position, 0.. in order of first occurrence.
        Positions are equal when their three float64 coordinates are (-0.0 equals 0.0;
        NaN equals nothing), as a reader that merges vertices sees them.
    count : int
        How many distinct positions.
    """
    vertices = np.ascontiguousarray(vertices, dtype=np.float64)
    _check_size(0, len(vertices))
    merged, count = _merge_positions(vertices, vertices.view(np.uint64))
    return merged, int(count)


@numba.njit(cache=True, nogil=True)
def _vertex_fans(faces, merged, count):
    """The faces around each merged vertex, in face order: those of ``u`` are
    ``fan[start[u]:start[u + 1]]`` (a face with two corners at ``u`` is listed once)."""
    start = np.zeros(count + 1, np.int64)
    for f in range(faces.shape[0]):
        a, b, c = merged[faces[f, 0]], merged[faces[f, 1]], merged[faces[f, 2]]
        start[a + 1] += 1
        start[b + 1] += b != a
        start[c + 1] += c != a and c != b
    for u in range(count):
        start[u + 1] += start[u]
    fan = np.empty(start[count], np.int32)
    # start[u] is the fill point of u's faces, and ends as start[u + 1]: shifted back after
    for f in range(faces.shape[0]):
        a, b, c = merged[faces[f, 0]], merged[faces[f, 1]], merged[faces[f, 2]]
        fan[start[a]] = f
        start[a] += 1
        if b != a:
            fan[start[b]] = f
            start[b] += 1
        if c != a and c != b:
            fan[start[c]] = f
            start[c] += 1
    for u in range(count, 0, -1):
        start[u] = start[u - 1]
    start[0] = 0
    return start, fan


@numba.njit(cache=True, nogil=True)
def _merged_components(vertices, faces, merged, count):
    """Connected components through shared (merged) vertices, numbered in order of their
    first face; per component, in face order, the number of faces and the sums of the
    faces' areas and signed cone volumes about the first vertex of its first face."""
    parent = np.arange(count, dtype=np.int32)
    for f in range(faces.shape[0]):
        a = _find(parent, merged[faces[f, 0]])
        for k in (1, 2):
            b = _find(parent, merged[faces[f, k]])
            if a < b:
                parent[b] = a
            elif b < a:
                parent[a] = b
                a = b
    label = np.full(count, -1, np.int32)  # of each root
    n = 0
    for f in range(faces.shape[0]):
        root = _find(parent, merged[faces[f, 0]])
        if label[root] < 0:
            label[root] = n
            n += 1
    n_faces = np.zeros(n, np.int64)
    volume = np.zeros(n)
    area = np.zeros(n)
    origins = np.empty((n, 3))
    for f in range(faces.shape[0]):
        k = label[_find(parent, merged[faces[f, 0]])]
        a, b, c = faces[f, 0], faces[f, 1], faces[f, 2]
        if n_faces[k] == 0:  # by element: a row assignment costs numba seconds to compile
            for axis in range(3):
                origins[k, axis] = vertices[a, axis]
        n_faces[k] += 1
        ax, ay, az = vertices[a, 0], vertices[a, 1], vertices[a, 2]
        ux, uy, uz = vertices[b, 0] - ax, vertices[b, 1] - ay, vertices[b, 2] - az
        vx, vy, vz = vertices[c, 0] - ax, vertices[c, 1] - ay, vertices[c, 2] - az
        nx, ny, nz = uy * vz - uz * vy, uz * vx - ux * vz, ux * vy - uy * vx
        area[k] += 0.5 * np.sqrt(nx * nx + ny * ny + nz * nz)
        # a . (b x c) about the component's origin o, as (a - o) . ((b - a) x (c - a))
        volume[k] += ((ax - origins[k, 0]) * nx + (ay - origins[k, 1]) * ny
                      + (az - origins[k, 2]) * nz) / 6.0
    return n_faces, volume, area


@numba.njit(cache=True, nogil=True)
def _sort_keys(keys, n):
    """Sort ``keys[:n]`` in place: a Shell sort (insertion sort for the few of a usual
    fan). Not np.sort, whose quicksort takes numba seconds to compile on a first run."""
    gap = 1
    while gap < n // 3:
        gap = 3 * gap + 1
    while gap:
        for i in range(gap, n):
            key = keys[i]
            j = i - gap
            while j >= 0 and keys[j] > key:
                keys[j + gap] = keys[j]
                j -= gap
            keys[j + gap] = key
        gap //= 3


@numba.njit(cache=True, nogil=True)
def _measure_fans(vertices, faces, merged, start, fan, lo, hi, hist, defects):
    """The edges and the fans of merged vertices ``lo:hi``.

    For each vertex ``u``, the face corners at ``u`` give its edges ``(u, w)``, each as
    the faces that run ``u -> w`` or ``w -> u``. An edge, counted at its smaller end, is
    a boundary edge in one face, manifold in two that run it both ways (the angle
    between their normals, weighted by the smaller area, goes to ``hist``), misoriented
    in two that run it the same way, non-manifold in more. Faces around ``u`` sharing an
    edge are joined; more than one group is a non-manifold vertex (two surfaces that
    touch at a point). When ``defects`` has room, the vertices of each defect (both ends
    of a bad edge) are marked in it. Returns the counts of used vertices, edges,
    boundary, non-manifold and misoriented edges, non-manifold vertices, and the weight
    and weighted angle sums.
    """
    widest = 1
    for u in range(lo, hi):
        widest = max(widest, start[u + 1] - start[u])
    # w << 32 | 2 x the fan position + 1 for u -> w (w and 2 x the degree < 2 ** 32)
    keys = np.empty(2 * widest, np.int64)
    parent = np.empty(widest, np.int64)
    mark = defects.shape[0] > 0
    used = n_edges = boundary = nonmanifold = misoriented = pinched = 0
    weight_sum = angle_sum = 0.0
    for u in range(lo, hi):
        first, degree = start[u], start[u + 1] - start[u]
        if degree == 0:
            continue
        used += 1
        n = 0
        for i in range(degree):
            f = fan[first + i]
            parent[i] = i
            for k in range(3):
                if merged[faces[f, k]] == u:
                    w = merged[faces[f, (k + 1) % 3]]
                    if w != u:
                        keys[n] = (np.int64(w) << 32) | (2 * i + 1)
                        n += 1
                    w = merged[faces[f, (k + 2) % 3]]
                    if w != u:
                        keys[n] = (np.int64(w) << 32) | (2 * i)
                        n += 1
        _sort_keys(keys, n)
        j = 0
        while j < n:
            w = keys[j] >> 32
            end = j + 1
            while end < n and keys[end] >> 32 == w:
                end += 1
            forward = 0
            root = _find(parent, (keys[j] & 0xFFFFFFFF) >> 1)
            for t in range(j, end):
                forward += keys[t] & 1
                other = _find(parent, (keys[t] & 0xFFFFFFFF) >> 1)
                parent[other] = root
            if w > u:
                n_edges += 1
                faces_on_edge = end - j
                bad = faces_on_edge != 2 or forward != 1
                if mark and bad:  # the same value from any thread: no race on the result
                    defects[u] = defects[w] = 1
                if faces_on_edge == 1:
                    boundary += 1
                elif faces_on_edge > 2:
                    nonmanifold += 1
                elif forward != 1:
                    misoriented += 1
                else:
                    f = fan[first + ((keys[j] & 0xFFFFFFFF) >> 1)]
                    g = fan[first + ((keys[j + 1] & 0xFFFFFFFF) >> 1)]
                    fx, fy, fz, f_area = _face_normal(vertices, faces, f)
                    gx, gy, gz, g_area = _face_normal(vertices, faces, g)
                    weight = min(f_area, g_area)  # 0: a degenerate face
                    if weight > 0:
                        angle, bin_ = degrees_and_bin(fx * gx + fy * gy + fz * gz)
                        weight_sum += weight
                        angle_sum += weight * angle
                        hist[bin_] += weight
            j = end
        groups = 0
        for i in range(degree):
            groups += _find(parent, i) == i
        pinched += groups > 1
        if mark and groups > 1:
            defects[u] = 1
    return used, n_edges, boundary, nonmanifold, misoriented, pinched, weight_sum, angle_sum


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


def _topology(vertices, faces):
    """The serial passes: the position merge, the fans and the components."""
    merged, count = _merge_positions(vertices, vertices.view(np.uint64))
    start, fan = _vertex_fans(faces, merged, count)
    return merged, count, start, fan, _merged_components(vertices, faces, merged, count)


def surface_statistics(vertices, faces, *, reference=None, data=None, affine=None,
                       degenerate_area=0.0):
    """Topology, components, measures and angle statistics of a triangle mesh, as a
    reader that merges vertices at equal positions sees it.

    Up to :data:`SMALL_MESH` faces, in plain numpy (:mod:`mtiso.analysis.smallmesh`,
    the same results, nothing to compile). Otherwise the serial passes (the position
    merge, the faces around each merged vertex, the components) run beside a parallel
    one over the faces; then a parallel one over the fans of the merged vertices finds
    the edges, their faces and the angles across the manifold ones. Memory: about 12
    bytes a face and 20 a vertex, besides the input (and ``reference``); no per-face
    array is returned.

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
        Faces of at most this area count as degenerate (a face with two corners at
        one position has area 0).

    Returns
    -------
    dict
        After merging vertices at equal positions (:func:`merge_positions`):
        ``merged_vertices`` (distinct positions), ``used_vertices`` (of them, those in
        a face), ``edges`` (unique, between two distinct positions), ``boundary_edges``
        (in one face), ``nonmanifold_edges`` (in more than two, or in two that run it
        the same way), ``misoriented_edges`` (the latter alone),
        ``nonmanifold_vertices`` (whose faces form more than one fan: surfaces touching
        at a point), ``components`` (faces joined through shared positions).
        And ``degenerate_faces``, ``area`` (total), ``component_faces``,
        ``component_volume``, ``component_area`` (arrays, components numbered in the
        order of their first face; volumes signed, by the divergence theorem about the
        first vertex of the component's first face), and in degrees: ``accuracy``
        (area-weighted angle to the reference normal; faces without area or reference
        skipped), ``smoothness`` (angle across manifold edges, weighted by the smaller
        face area) and ``quality`` (the smallest angle of each face), each ``(mean,
        [p95])``, quality ``(share under 10 degrees, [p5, p50, p95])``. Percentiles are
        upper edges of 0.01-degree bins; None when nothing is weighted.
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
    quality_hist = np.zeros((len(piece_bounds(m)), N_BINS + 1), np.int64)
    accuracy_hist = np.zeros((len(piece_bounds(m)), N_BINS + 1))
    if m <= SMALL_MESH and np.isfinite(vertices).all():
        from mtiso.analysis import smallmesh

        normals = smallmesh.face_normals(vertices, faces)
        face_sums = smallmesh.measure_faces(
            vertices, faces, normals, reference, np.asarray(data), inverse, translation,
            float(degenerate_area), quality_hist, accuracy_hist, piece_bounds(m))
        merged, count = smallmesh.merge_positions(vertices)
        components = smallmesh.merged_components(vertices, faces, merged, count)
        smooth_hist = np.zeros((len(piece_bounds(count)), N_BINS + 1))
        fan_sums = smallmesh.measure_fans(faces, merged, count, normals, smooth_hist,
                                          piece_bounds(count))
        del merged, normals
    else:
        with _pool(max(m, n_vertices)) as pool:
            # the serial passes beside the faces' parallel one, which needs none of them
            serial = pool and pool.submit(_topology, vertices, faces)
            face_sums = _each_piece(pool, lambda piece, lo, hi: _measure_faces(
                vertices, faces, lo, hi, reference, data, inverse, translation,
                float(degenerate_area), quality_hist[piece], accuracy_hist[piece]), m)
            merged, count, start, fan, components = (serial.result() if pool
                                                     else _topology(vertices, faces))
            smooth_hist = np.zeros((len(piece_bounds(count)), N_BINS + 1))
            fan_sums = _fan_sums(vertices, faces, merged, count, start, fan, pool,
                                 smooth_hist, np.empty(0, np.int8))
        del merged, start, fan
    (used, n_edges, boundary, nonmanifold, misoriented, pinched), (
        pair_weight, pair_angle) = _add_fan_sums(fan_sums)
    comp_faces, comp_volume, comp_area = components
    # the pieces' partial sums added in piece order
    area, weight, weighted_angle = np.array([r[:3] for r in face_sums]).sum(axis=0)
    degenerate, slivers = np.array([r[3:] for r in face_sums], dtype=np.int64).sum(axis=0)
    accuracy = _histogram_stats(accuracy_hist.sum(axis=0), weight, weighted_angle, (0.95,))
    smoothness = _histogram_stats(smooth_hist.sum(axis=0), pair_weight, pair_angle, (0.95,))
    _, quantiles = _histogram_stats(quality_hist.sum(axis=0), m, 0.0, (0.05, 0.5, 0.95))
    return {"merged_vertices": int(count), "used_vertices": used, "edges": n_edges,
            "boundary_edges": boundary, "nonmanifold_edges": nonmanifold + misoriented,
            "misoriented_edges": misoriented, "nonmanifold_vertices": pinched,
            "components": len(comp_faces), "degenerate_faces": int(degenerate),
            "area": float(area), "component_faces": comp_faces,
            "component_volume": comp_volume, "component_area": comp_area,
            "accuracy": accuracy, "smoothness": smoothness,
            "quality": (float(slivers / m) if m else None, quantiles)}


def _fan_sums(vertices, faces, merged, count, start, fan, pool, hist, defects):
    """:func:`_measure_fans` over the pieces of the merged vertices: each piece's sums."""
    return _each_piece(pool, lambda piece, lo, hi: _measure_fans(
        vertices, faces, merged, start, fan, lo, hi, hist[piece], defects), count)


def _add_fan_sums(sums):
    """The pieces' fan counts and sums, added in piece order."""
    counts = np.array([r[:6] for r in sums], dtype=np.int64).reshape(-1, 6).sum(axis=0)
    return [int(n) for n in counts], np.array([r[6:] for r in sums]).reshape(-1, 2).sum(axis=0)


def mesh_topology(vertices, faces, *, degenerate_area=0.0, defects=False):
    """The topology of a mesh after merging vertices at equal positions, alone.

    Parameters
    ----------
    vertices : ndarray, shape (n, 3)
    faces : ndarray of int, shape (m, 3)
    degenerate_area : float, keyword-only
        Faces of at most this area count as degenerate.
    defects : bool, keyword-only
        Also return where the defects are.

    Returns
    -------
    dict
        ``faces`` and the topological counts of :func:`surface_statistics`
        (``merged_vertices``, ``used_vertices``, ``edges``, ``boundary_edges``, ``nonmanifold_edges``,
        ``misoriented_edges``, ``nonmanifold_vertices``, ``components``,
        ``degenerate_faces``), as ints; with ``defects``, ``defect_vertices``: the
        vertices at the end of a boundary or non-manifold edge, at a non-manifold
        vertex or at a corner of a degenerate face.
    """
    vertices = np.ascontiguousarray(vertices, dtype=np.float64)
    faces = np.ascontiguousarray(faces, dtype=np.int64)
    _check_size(len(faces), len(vertices))
    merged, count, start, fan, (comp_faces, _, _) = _topology(vertices, faces)
    marks = np.zeros(count if defects else 0, np.int8)
    with _pool(count) as pool:
        (used, n_edges, boundary, nonmanifold, misoriented, pinched), _ = _add_fan_sums(
            _fan_sums(vertices, faces, merged, count, start, fan, pool,
                      np.zeros((len(piece_bounds(count)), N_BINS + 1)), marks))
    p, q, r = (vertices[faces[:, k]] for k in range(3))
    degenerate = 0.5 * np.linalg.norm(np.cross(q - p, r - p), axis=1) <= degenerate_area
    found = {}
    if defects:
        marks[merged[faces[degenerate].ravel()]] = 1
        found["defect_vertices"] = np.flatnonzero(marks[merged])
    return found | {"faces": len(faces), "merged_vertices": int(count), "used_vertices": used,
            "edges": n_edges, "boundary_edges": boundary,
            "nonmanifold_edges": nonmanifold + misoriented, "misoriented_edges": misoriented,
            "nonmanifold_vertices": pinched, "components": len(comp_faces),
            "degenerate_faces": int(np.count_nonzero(degenerate))}


def mesh_summary(topology, n_vertices, n_faces):
    """The report's ``mesh`` entry from the counts of :func:`mesh_topology` (or
    :func:`surface_statistics`): watertight means every edge, once vertices at equal
    positions are merged, in exactly two faces that run it both ways."""
    return {
        "vertices": int(n_vertices),
        "faces": int(n_faces),
        "watertight": bool(n_faces > 0 and topology["boundary_edges"] == 0
                           and topology["nonmanifold_edges"] == 0),
        "manifold": bool(topology["nonmanifold_edges"] == 0
                         and topology["nonmanifold_vertices"] == 0),
        "duplicate_vertices": int(n_vertices - topology["merged_vertices"]),
        "boundary_edges": int(topology["boundary_edges"]),
        "nonmanifold_edges": int(topology["nonmanifold_edges"]),
        "misoriented_edges": int(topology["misoriented_edges"]),
        "nonmanifold_vertices": int(topology["nonmanifold_vertices"]),
        "components": int(topology["components"]),
        "euler_characteristic": int(topology["used_vertices"] - topology["edges"] + n_faces),
        "degenerate_faces": int(topology["degenerate_faces"]),
    }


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
