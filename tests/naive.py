"""Slow, obviously correct references for the kernels (pure numpy, no numba).

* ``doubled_grid``: the value at every doubled-lattice point, built by upsampling
  one axis at a time (SCHEMES.md's aux rules, independently of the kernels' code).
* ``enclosed_volume``: the sum over every tet of every cell of the exact volume of
  ``{linear interpolant >= level}`` in that tet.
* ``mesh_edges_ok``: every undirected edge used by exactly two faces, every directed
  edge once (a closed, consistently wound 2-manifold).
* ``edge_uses`` and ``at_level``: the same when parts of the surface touch along
  points at exactly the level (edges in 2k faces, both ends at such points).
* ``label_grid``, ``label_tet_volumes``, ``label_volumes`` and ``label_triangles``: label
  maps (SCHEMES.md, "Label maps"), per tet and per label.
"""

import functools
import itertools
from collections import Counter

import numpy as np

from mtiso import SCHEMES


def _upsample_axis(a, axis, aux):
    """Insert midpoints along ``axis``: linear means, or Catmull-Rom where 4 taps exist."""
    a = np.moveaxis(a, axis, 0)
    n = a.shape[0]
    out = np.empty((2 * n - 1,) + a.shape[1:])
    out[0::2] = a
    for m in range(n - 1):
        b, c = a[m], a[m + 1]
        if aux == "cubic" and m - 1 >= 0 and m + 2 <= n - 1:
            out[2 * m + 1] = (9 * (b + c) - (a[m - 1] + a[m + 2])) / 16
        else:
            out[2 * m + 1] = (b + c) / 2
    return np.moveaxis(out, 0, axis)


def doubled_grid(volume, aux):
    """Values at all doubled-lattice points, shape (2 n0 - 1, 2 n1 - 1, 2 n2 - 1).

    The axes are upsampled in the order SCHEMES.md's values are defined in (2, then 1,
    then 0), so that rounding agrees with the kernels and a value equal to the level
    here is equal there (``touching_edges`` relies on it)."""
    grid = np.asarray(volume, dtype=np.float64)
    for axis in (2, 1, 0):
        grid = _upsample_axis(grid, axis, aux)
    return grid


def _tet_volume(p):
    """|det(p1 - p0, p2 - p0, p3 - p0)| / 6, the determinant by cofactors (np.linalg.det
    takes 25 us a call, most of the label references' time)."""
    (a, b, c), (d, e, f), (g, h, i) = (p[1:] - p[0]).tolist()
    return abs(a * (e * i - f * h) - b * (d * i - f * g) + c * (d * h - e * g)) / 6.0


def _cut(pa, pb, fa, fb, level):
    with np.errstate(invalid="ignore"):
        t = (level - fa) / (fb - fa)
    if not 0.0 <= t <= 1.0:  # a NaN (outside) endpoint: mtiso cuts at the midpoint
        t = 0.5
    return pa + t * (pb - pa)


def tet_inside_volume(points, values, level):
    """Exact volume of ``{linear interpolant >= level}`` in the tet ``points`` (4, 3)."""
    inside = [v for v in range(4) if values[v] >= level]
    outside = [v for v in range(4) if not values[v] >= level]
    whole = _tet_volume(points)
    if len(inside) in (0, 4):
        return whole * (len(inside) == 4)
    cut = lambda u, v: _cut(points[u], points[v], values[u], values[v], level)  # noqa: E731
    if len(inside) == 1:
        a = inside[0]
        return _tet_volume(np.array([points[a]] + [cut(a, o) for o in outside]))
    if len(inside) == 3:
        b = outside[0]
        return whole - _tet_volume(np.array([points[b]] + [cut(b, i) for i in inside]))
    # a prism with ends (a, ac, ad) and (b, bc, bd), split into 3 tets
    (a, b), (c, d) = inside, outside
    p0, p1, p2 = points[a], cut(a, c), cut(a, d)
    q0, q1, q2 = points[b], cut(b, c), cut(b, d)
    return (_tet_volume(np.array([p0, p1, p2, q0])) + _tet_volume(np.array([p1, p2, q0, q1]))
            + _tet_volume(np.array([p2, q0, q1, q2])))


def enclosed_volume(volume, level, scheme, aux):
    """Sum over all tets of the exact inside volume, in index units."""
    grid = doubled_grid(volume, aux)
    tets = {parity: SCHEMES[scheme].tet_points(parity) for parity in (0, 1)}
    total = 0.0
    n0, n1, n2 = np.asarray(volume).shape
    for i in range(n0 - 1):
        for j in range(n1 - 1):
            for k in range(n2 - 1):
                block = grid[2 * i:2 * i + 3, 2 * j:2 * j + 3, 2 * k:2 * k + 3] >= level
                if block.all() or not block.any():  # the tets fill the cell
                    total += float(block.all())
                    continue
                for tet in tets[(i + j + k) % 2]:
                    g = tet + 2 * np.array([i, j, k])
                    vals = grid[g[:, 0], g[:, 1], g[:, 2]]
                    if (vals >= level).any():  # NaN compares False: outside
                        total += tet_inside_volume(g / 2.0, vals, level)
    return total


def mesh_edges_ok(faces):
    """(undirected edges all used twice, directed edges all distinct)."""
    directed = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])
    undirected = np.sort(directed, axis=1)
    _, counts = np.unique(undirected, axis=0, return_counts=True)
    n_directed = len(np.unique(directed, axis=0))
    return bool((counts == 2).all()), n_directed == len(directed)


def edge_uses(faces):
    """(undirected edges as sorted vertex pairs, faces using each, uses in the direction
    low -> high minus uses high -> low). A surface is closed and consistently wound iff
    every balance is 0; a 2-manifold besides iff every count is 2."""
    directed = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])
    forward = directed[:, 0] < directed[:, 1]
    edges, index, counts = np.unique(np.sort(directed, axis=1), axis=0, return_inverse=True,
                                     return_counts=True)
    balance = np.bincount(index.ravel(), weights=np.where(forward, 1, -1), minlength=len(edges))
    return edges, counts, balance


def at_level(vertices, volume, level, aux):
    """Whether each vertex (in index space) is a doubled-lattice point of value ``level``.

    Where two inside parts meet only along points at exactly the level, both surfaces
    pass through them: the edges there are in 2k faces and have both ends at such
    points."""
    grid = doubled_grid(volume, aux)
    doubled = 2 * np.asarray(vertices)
    on_lattice = np.all(doubled == np.round(doubled), axis=1)
    result = np.zeros(len(vertices), dtype=bool)
    g = doubled[on_lattice].astype(np.int64)
    result[on_lattice] = grid[g[:, 0], g[:, 1], g[:, 2]] == level
    return result


def label_grid(labels):
    """The label at every doubled-lattice point: the most frequent label among the lattice
    points it is the mean of, ties to the smaller."""
    labels = np.asarray(labels)
    shape = tuple(2 * n - 1 for n in labels.shape)
    grid = np.empty(shape, dtype=np.int64)
    for g in itertools.product(*(range(n) for n in shape)):
        around = itertools.product(*([c // 2] if c % 2 == 0 else [c // 2, c // 2 + 1] for c in g))
        counts = Counter(int(labels[p]) for p in around)
        grid[g] = min(counts, key=lambda label: (-counts[label], label))
    return grid


def _label_tets(labels, scheme):
    """(doubled corners (4, 3), their 4 labels) of every tet of every cell, and the
    labels of cells whose points all share one (then the tets fill the cell)."""
    grid = label_grid(labels)
    tets = {parity: SCHEMES[scheme].tet_points(parity) for parity in (0, 1)}
    n0, n1, n2 = np.asarray(labels).shape
    for i, j, k in itertools.product(range(n0 - 1), range(n1 - 1), range(n2 - 1)):
        block = grid[2 * i:2 * i + 3, 2 * j:2 * j + 3, 2 * k:2 * k + 3]
        if (block == block[0, 0, 0]).all():
            yield None, [int(block[0, 0, 0])]
            continue
        for tet in tets[(i + j + k) % 2]:
            g = tet + 2 * np.array([i, j, k])
            yield g, [int(x) for x in grid[g[:, 0], g[:, 1], g[:, 2]]]


def label_tet_volumes(points, labels):
    """Volume of each label's region in the tet ``points`` (4, 3) with corner labels
    ``labels``, from tets: with 2 labels the inside of one label's indicator at 0.5;
    with 3 or 4 a quarter of the tet per corner (its barycentric cell), and on each face
    with 2 labels the tet (centroid, the 2 midpoints and the centroid of the face around
    the lone corner) goes from the lone corner's label to the others'."""
    points = np.asarray(points, dtype=float)
    whole = _tet_volume(points)
    distinct = sorted(set(labels))
    if len(distinct) <= 2:
        return {label: tet_inside_volume(points, [float(x == label) for x in labels], 0.5)
                for label in distinct}
    volumes = {label: 0.0 for label in distinct}
    for label in labels:
        volumes[label] += whole / 4
    centroid = points.mean(axis=0)
    for face in itertools.combinations(range(4), 3):
        face_labels = [labels[v] for v in face]
        if len(set(face_labels)) != 2:
            continue
        lone = next(v for v in face if face_labels.count(labels[v]) == 1)
        w, x = [v for v in face if v != lone]
        piece = _tet_volume(np.array([centroid, (points[lone] + points[w]) / 2,
                                      points[list(face)].mean(axis=0),
                                      (points[lone] + points[x]) / 2]))
        volumes[labels[lone]] -= piece
        volumes[labels[w]] += piece
    return volumes


@functools.lru_cache(maxsize=None)
def _pattern_volumes(corners, pattern):
    """``label_tet_volumes`` of the tet with doubled corners ``corners`` (relative to its
    first) and corner labels ``pattern`` (0, 1, ... in order of first appearance): a
    region's volume depends on the tet's shape and on which corners share a label, not
    on where the tet is nor on the labels' values, so the references compute each of the
    few such pairs once (they were most of the label tests' time)."""
    return label_tet_volumes(np.array(corners) / 2.0, list(pattern))


def label_volumes(labels, scheme):
    """Per label, the sum over all tets of its region's volume (index units)."""
    total = Counter()
    for points, tet_labels in _label_tets(labels, scheme):
        if points is None:
            total[tet_labels[0]] += 1.0
            continue
        distinct = list(dict.fromkeys(tet_labels))  # the labels in order of first appearance
        pattern = tuple(distinct.index(label) for label in tet_labels)
        corners = tuple(map(tuple, (points - points[0]).tolist()))
        for index, volume in _pattern_volumes(corners, pattern).items():
            total[distinct[index]] += volume
    return dict(total)


def _positive(triangle, away_from):
    """``triangle`` (3 points) wound so that its normal points away from ``away_from``."""
    a, b, c = (np.array(p) for p in triangle)
    if np.cross(b - a, c - a) @ (np.array(away_from) - a) > 0:
        return (triangle[0], triangle[2], triangle[1])
    return tuple(triangle)


def label_triangles(labels, scheme):
    """Per label, its separating triangles as triples of vertex positions (24 times the
    index coordinates, tuples of ints), wound outward from the label, tet by tet.

    A 2-2 quad is split along its shorter diagonal, on a tie the one between the first
    and third cut edges of mtiso's marching table for the label (what ``extract`` does:
    that rule is the kernels' own, not re-derived here)."""
    from mtiso.schemes.tables import TET_EDGES, marching_table

    kind, ring_edges = marching_table()
    out = {}
    for points, tet_labels in _label_tets(labels, scheme):
        if points is None:
            continue
        doubled = [tuple(int(c) for c in p) for p in points]
        mid = lambda u, v: tuple(6 * (a + b) for a, b in zip(doubled[u], doubled[v]))  # noqa: E731
        centroid = tuple(3 * sum(c) for c in zip(*doubled))
        corner = lambda v: tuple(12 * c for c in doubled[v])  # noqa: E731
        distinct = set(tet_labels)
        if len(distinct) == 2:
            for label in distinct:
                inside = [v for v in range(4) if tet_labels[v] == label]
                outside = [v for v in range(4) if tet_labels[v] != label]
                if len(inside) != 2:
                    lone = inside[0] if len(inside) == 1 else outside[0]
                    tris = [[mid(lone, v) for v in range(4) if v != lone]]
                else:
                    mask = sum(1 << v for v in inside)
                    ring = [mid(*TET_EDGES[e]) for e in ring_edges[mask]]
                    d02 = np.subtract(ring[0], ring[2])
                    d13 = np.subtract(ring[1], ring[3])
                    if d02 @ d02 <= d13 @ d13:
                        tris = [[ring[0], ring[1], ring[2]], [ring[0], ring[2], ring[3]]]
                    else:
                        tris = [[ring[0], ring[1], ring[3]], [ring[1], ring[2], ring[3]]]
                out.setdefault(label, []).extend(_positive(t, corner(inside[0])) for t in tris)
            continue
        for face in itertools.combinations(range(4), 3):
            face_labels = [tet_labels[v] for v in face]
            if len(set(face_labels)) == 2:
                lone = next(v for v in face if face_labels.count(tet_labels[v]) == 1)
                w, x = [v for v in face if v != lone]
                pairs = [((centroid, mid(lone, w), mid(lone, x)), lone, w)]
            elif len(set(face_labels)) == 3:
                face_centre = tuple(4 * sum(c) for c in zip(*(doubled[v] for v in face)))
                pairs = [((centroid, mid(u, w), face_centre), u, w)
                         for u, w in itertools.combinations(face, 2)]
            else:
                continue
            for triangle, u, w in pairs:
                for side in (u, w):
                    out.setdefault(tet_labels[side], []).append(
                        _positive(triangle, corner(side)))
    return out


def catmull_rom(volume, points):
    """The tricubic reconstruction of mtiso.refine at index-space points (P, 3), by its
    definition: per axis the Catmull-Rom cubic of the 4 nearest samples (a = -1/2), or
    the line through 2 in the first and last cell; tensor product, all 64 taps."""
    return _tensor_product(volume, points, _catmull_rom_axis)


def _catmull_rom_axis(x, n):
    """The taps and weights of one axis of :func:`catmull_rom` at x (n samples)."""
    base = min(max(int(np.floor(x)), 0), n - 2)
    t = x - base
    if 1 <= base <= n - 3:
        return [base - 1, base, base + 1, base + 2], [
            (-t ** 3 + 2 * t ** 2 - t) / 2, (3 * t ** 3 - 5 * t ** 2 + 2) / 2,
            (-3 * t ** 3 + 4 * t ** 2 + t) / 2, (t ** 3 - t ** 2) / 2]
    return [base, base + 1], [1 - t, t]


def _tensor_product(volume, points, axis_weights):
    """sum over the taps of w_i w_j w_k v[i, j, k] at each point, the taps and weights of
    each axis from ``axis_weights(x, n)``."""
    volume = np.asarray(volume, dtype=np.float64)
    out = np.empty(len(points))
    for p, point in enumerate(points):
        (ti, wi), (tj, wj), (tk, wk) = (axis_weights(x, n) for x, n in zip(point, volume.shape))
        out[p] = sum(wi[a] * wj[b] * wk[c] * volume[ti[a], tj[b], tk[c]]
                     for a in range(len(ti)) for b in range(len(tj)) for c in range(len(tk)))
    return out


def keys_six(volume, points):
    """The a-posteriori estimate's reconstruction (mtiso.kernels.estimate) at index-space
    points (P, 3), by its definition: per axis Keys' 6-point cubic convolution kernel
    (Keys 1981) in a cell with 3 samples on each side, else :func:`catmull_rom`'s rule;
    tensor product."""
    def kernel(s):
        s = abs(s)
        if s < 1:
            return 4 / 3 * s ** 3 - 7 / 3 * s ** 2 + 1
        if s < 2:
            return -7 / 12 * s ** 3 + 3 * s ** 2 - 59 / 12 * s + 15 / 6
        return 1 / 12 * s ** 3 - 2 / 3 * s ** 2 + 7 / 4 * s - 3 / 2 if s < 3 else 0.0

    def axis(x, n):
        base = min(max(int(np.floor(x)), 0), n - 2)
        if 2 <= base <= n - 4:
            taps = list(range(base - 2, base + 4))
            return taps, [kernel(x - tap) for tap in taps]
        return _catmull_rom_axis(x, n)

    return _tensor_product(volume, points, axis)

