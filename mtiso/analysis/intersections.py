"""Self-intersections of a triangle mesh: pairs of faces of which one pierces the other.

In numpy (no kernel to compile). Candidate pairs come from a grid of cubes as wide as the
largest face's bounding box, so that a face meets at most 2 cubes per axis; a pair is
looked at once, in the lowest cube both faces meet. The signs that decide a crossing are
exact: each orientation determinant is computed in float64 with Shewchuk's error bound
for it (``orient3dfast``'s), and those the bound cannot decide are recomputed in
rational arithmetic.
"""

from __future__ import annotations

import numpy as np

# Shewchuk's o3derrboundA: |det| above it times the permanent has the exact det's sign
_ORIENT_BOUND = (7.0 + 56.0 * 2.0 ** -53) * 2.0 ** -53
_PAIRS_PER_CHUNK = 2_000_000  # candidate pairs looked at at once (about 0.5 GB at most)
_EDGES = ((0, 1), (1, 2), (2, 0))


def self_intersections(vertices, faces):
    """The pairs of faces that cross: an edge of one passes through the interior of the
    other, its ends strictly on either side of the other's plane.

    Faces that share a corner position (welded or not) are not a crossing where they
    meet, only if an edge of one that does not end at that corner pierces the other.
    Contacts that are not crossings (an edge through another edge or corner, coplanar
    faces that overlap) are not reported: on a mesh whose faces cross somewhere they
    come with crossings nearby, and alone they are touching, not passing through.

    Parameters
    ----------
    vertices : ndarray, shape (V, 3)
    faces : ndarray of int, shape (F, 3)

    Returns
    -------
    ndarray of int64, shape (K, 2)
        The crossing pairs ``(f, g)`` with ``f < g``, sorted.

    Raises
    ------
    ValueError
        For vertices that are not finite numbers of shape (V, 3), and for faces that are
        not integers of shape (F, 3) indexing them.
    """
    vertices = np.asarray(vertices)
    if (vertices.ndim != 2 or vertices.shape[1] != 3 or vertices.dtype.kind not in "iuf"
            or not np.isfinite(vertices).all()):
        raise ValueError(f"vertices must be finite numbers of shape (V, 3), got "
                         f"{vertices.dtype} of shape {vertices.shape}")
    faces = np.asarray(faces)
    if (faces.ndim != 2 or faces.shape[1] != 3 or faces.dtype.kind not in "iu"
            or (faces.size and not (0 <= faces.min() and faces.max() < len(vertices)))):
        raise ValueError(f"faces must be integers of shape (F, 3) indexing the "
                         f"{len(vertices)} vertices, got {faces.dtype} of shape {faces.shape}")
    vertices = np.ascontiguousarray(vertices, dtype=np.float64)
    faces = faces.astype(np.int64)
    if len(faces) < 2:
        return np.zeros((0, 2), dtype=np.int64)
    points = vertices[faces]  # (F, 3 corners, 3)
    low, high = points.min(axis=1), points.max(axis=1)
    width = float((high - low).max())
    width = width if width > 0 else 1.0
    first, last = np.floor(low / width).astype(np.int64), np.floor(high / width).astype(np.int64)
    found = [np.zeros((0, 2), dtype=np.int64)]
    for a, b, cube in _candidate_pairs(first, last):
        # a pair is looked at in the lowest cube both faces meet, and if their boxes overlap
        keep = (np.all(np.maximum(first[a], first[b]) == cube, axis=1)
                & np.all((low[a] <= high[b]) & (low[b] <= high[a]), axis=1))
        a, b = a[keep], b[keep]
        crossing = _crossing(points[a], points[b])
        found.append(np.stack([a[crossing], b[crossing]], axis=1))
    pairs = np.concatenate(found)
    pairs.sort(axis=1)
    return np.unique(pairs, axis=0)


def _candidate_pairs(first, last):
    """``(a, b, cube)`` in chunks: every two faces that meet one cube (``first`` to
    ``last``, per axis at most one apart), and that cube's coordinates (n, 3)."""
    origin = first.min(axis=0)
    span = last.max(axis=0) - origin + 1
    entries, cubes = [], []
    for offset in np.ndindex(2, 2, 2):
        cube = first + np.array(offset)
        meets = np.flatnonzero(np.all(cube <= last, axis=1))
        entries.append(meets)
        cubes.append(cube[meets])
    face = np.concatenate(entries)
    cube = np.concatenate(cubes)
    key = np.ravel_multi_index((cube - origin).T, span)
    order = np.argsort(key, kind="stable")
    face, cube, key = face[order], cube[order], key[order]
    starts = np.flatnonzero(np.r_[True, key[1:] != key[:-1]])
    ends = np.r_[starts[1:], len(key)]
    # entry p pairs with the later entries of its cube: ends - p - 1 of them
    group_end = np.repeat(ends, ends - starts)
    partners = group_end - np.arange(len(key)) - 1
    total = np.cumsum(partners)
    lo = 0
    while lo < len(key):
        done = total[lo - 1] if lo else 0
        hi = max(int(np.searchsorted(total, done + _PAIRS_PER_CHUNK, side="right")), lo + 1)
        count = partners[lo:hi]
        entry = np.repeat(np.arange(lo, hi), count)
        skip = np.repeat(np.cumsum(count) - count, count)
        other = entry + 1 + (np.arange(len(entry)) - skip)
        yield face[entry], face[other], cube[entry]
        lo = hi


def _crossing(p, q):
    """Whether an edge of triangle p (n, 3, 3) pierces triangle q or one of q's p: its ends
    strictly on either side of the other's plane (a corner at the other's corner is on
    it: exactly 0), and its orientations against the other's three edges of one strict
    sign."""
    hit = np.zeros(len(p), dtype=bool)
    for one, other in ((p, q), (q, p)):
        side = np.stack([_orient_sign(other[:, 0], other[:, 1], other[:, 2], one[:, k])
                         for k in range(3)], axis=1)
        for s, t in _EDGES:
            rows = np.flatnonzero(~hit & (side[:, s] * side[:, t] < 0))
            if len(rows) == 0:
                continue
            a, b, tri = one[rows, s], one[rows, t], other[rows]
            turns = np.stack([_orient_sign(a, b, tri[:, i], tri[:, j]) for i, j in _EDGES],
                             axis=1)
            inside = np.all(turns > 0, axis=1) | np.all(turns < 0, axis=1)
            hit[rows[inside]] = True
    return hit


def _orient_sign(a, b, c, d):
    """The exact sign of det[a - d, b - d, c - d] for rows of points (n, 3)."""
    ad, bd, cd = a - d, b - d, c - d
    bc = bd[:, 0] * cd[:, 1] - cd[:, 0] * bd[:, 1]
    ca = cd[:, 0] * ad[:, 1] - ad[:, 0] * cd[:, 1]
    ab = ad[:, 0] * bd[:, 1] - bd[:, 0] * ad[:, 1]
    det = ad[:, 2] * bc + bd[:, 2] * ca + cd[:, 2] * ab
    permanent = ((np.abs(bd[:, 0] * cd[:, 1]) + np.abs(cd[:, 0] * bd[:, 1])) * np.abs(ad[:, 2])
                 + (np.abs(cd[:, 0] * ad[:, 1]) + np.abs(ad[:, 0] * cd[:, 1])) * np.abs(bd[:, 2])
                 + (np.abs(ad[:, 0] * bd[:, 1]) + np.abs(bd[:, 0] * ad[:, 1])) * np.abs(cd[:, 2]))
    sign = np.sign(det).astype(np.int8)
    # a point equal to d (a corner shared), or all four in a plane x, y or z = constant
    # (points on one lattice plane), make exactly 0: no need to recompute (a float's
    # difference is 0 only when the two are equal)
    zero = ~(ad.any(axis=1) & bd.any(axis=1) & cd.any(axis=1)) | np.any(
        (ad == 0) & (bd == 0) & (cd == 0), axis=1)
    unsure = np.flatnonzero((np.abs(det) <= _ORIENT_BOUND * permanent) & ~zero)
    if len(unsure):
        sign[unsure] = _exact_signs(a[unsure], b[unsure], c[unsure], d[unsure])
    return sign


def _exact_signs(a, b, c, d):
    """The sign of det[a - d, b - d, c - d] in integers: each row's 12 coordinates are
    integer mantissas times a power of 2, scaled to that row's smallest power (exact,
    Python integers in object arrays)."""
    points = np.stack([a, b, c, d], axis=1).reshape(len(a), 12)
    mantissa, exponent = np.frexp(points)
    mantissa = (mantissa * 2.0 ** 53).astype(np.int64)  # exact: 53 bits
    exponent = np.where(mantissa == 0, exponent.max(), exponent)
    shift = exponent - exponent.min(axis=1, keepdims=True)
    exact = mantissa.astype(object) * (np.ones_like(shift, dtype=object) << shift.astype(object))
    exact = exact.reshape(len(a), 4, 3)
    ad, bd, cd = (exact[:, k] - exact[:, 3] for k in range(3))
    det = (ad[:, 2] * (bd[:, 0] * cd[:, 1] - cd[:, 0] * bd[:, 1])
           + bd[:, 2] * (cd[:, 0] * ad[:, 1] - ad[:, 0] * cd[:, 1])
           + cd[:, 2] * (ad[:, 0] * bd[:, 1] - bd[:, 0] * ad[:, 1]))
    return np.array([(x > 0) - (x < 0) for x in det], dtype=np.int8)
