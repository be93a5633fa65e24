"""Topology and shape measures of a triangle mesh: edges, components, angles.

All of it is linear in the number of faces (no sort of the edge list), so that a report
on a million-triangle surface stays a small fraction of the extraction time.
"""

from __future__ import annotations

import numba
import numpy as np


@numba.njit(cache=True)
def _edge_table(faces, n_vertices):
    """Unique edges, how many faces share each, and the face pairs of 2-face edges.

    Edges are bucketed by their smaller vertex (a counting sort), and matched inside
    each bucket by a linear scan: buckets hold ~6 entries on an isosurface.
    """
    m = faces.shape[0]
    count = np.zeros(n_vertices + 1, np.int64)
    for f in range(m):
        for k in range(3):
            a, b = faces[f, k], faces[f, (k + 1) % 3]
            count[min(a, b) + 1] += 1
    start = np.cumsum(count)
    fill = start[:-1].copy()
    other = np.empty(3 * m, np.int64)
    owner = np.empty(3 * m, np.int64)
    for f in range(m):
        for k in range(3):
            a, b = faces[f, k], faces[f, (k + 1) % 3]
            u = min(a, b)
            other[fill[u]] = max(a, b)
            owner[fill[u]] = f
            fill[u] += 1
    seen = np.zeros(3 * m, np.bool_)
    pairs = np.empty((3 * m // 2 + 1, 2), np.int64)
    n_pairs = n_edges = boundary = nonmanifold = 0
    for u in range(n_vertices):
        for i in range(start[u], start[u + 1]):
            if seen[i]:
                continue
            n_edges += 1
            multiplicity = 1
            partner = -1
            for j in range(i + 1, start[u + 1]):
                if not seen[j] and other[j] == other[i]:
                    seen[j] = True
                    multiplicity += 1
                    partner = j
            if multiplicity == 1:
                boundary += 1
            elif multiplicity == 2:
                pairs[n_pairs, 0] = owner[i]
                pairs[n_pairs, 1] = owner[partner]
                n_pairs += 1
            else:
                nonmanifold += 1
    return n_edges, boundary, nonmanifold, pairs[:n_pairs]


@numba.njit(cache=True)
def _find(parent, x):
    while parent[x] != x:
        parent[x] = parent[parent[x]]
        x = parent[x]
    return x


@numba.njit(cache=True)
def _face_components(faces, n_vertices):
    """Connected-component label (0..k-1) of each face, through shared vertices."""
    parent = np.arange(n_vertices)
    for f in range(faces.shape[0]):
        a = _find(parent, faces[f, 0])
        for k in (1, 2):
            b = _find(parent, faces[f, k])
            if a != b:
                parent[b] = a
    label = -np.ones(n_vertices, np.int64)
    k = 0
    out = np.empty(faces.shape[0], np.int64)
    for f in range(faces.shape[0]):
        root = _find(parent, faces[f, 0])
        if label[root] < 0:
            label[root] = k
            k += 1
        out[f] = label[root]
    return out, k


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
    n_edges, boundary, nonmanifold, pairs = _edge_table(faces, int(n_vertices))
    return int(n_edges), int(boundary), int(nonmanifold), pairs


def face_components(faces, n_vertices):
    """Label faces by connected component (faces sharing a vertex are connected).

    Returns
    -------
    labels : ndarray of int64, shape (m,)
    count : int
    """
    faces = np.ascontiguousarray(faces, dtype=np.int64)
    labels, count = _face_components(faces, int(n_vertices))
    return labels, int(count)


def face_geometry(vertices, faces):
    """Unit normals and areas of the faces.

    Returns
    -------
    normals : ndarray, shape (m, 3)
        Unit face normals (zero for degenerate faces).
    areas : ndarray, shape (m,)
    """
    a, b, c = vertices[faces[:, 0]], vertices[faces[:, 1]], vertices[faces[:, 2]]
    cross = np.cross(b - a, c - a)
    double_area = np.linalg.norm(cross, axis=1)
    with np.errstate(invalid="ignore", divide="ignore"):
        normals = np.where(double_area[:, None] > 0, cross / double_area[:, None], 0.0)
    return normals, 0.5 * double_area


def min_angles(vertices, faces):
    """Smallest interior angle of each triangle, in degrees; shape (m,)."""
    p = [vertices[faces[:, k]] for k in range(3)]
    lengths = np.stack([np.linalg.norm(p[(k + 1) % 3] - p[(k + 2) % 3], axis=1)
                        for k in range(3)], axis=1)  # side opposite corner k
    # the smallest angle is opposite the shortest side: law of cosines there
    order = np.sort(lengths, axis=1)
    short, mid, long_ = order[:, 0], order[:, 1], order[:, 2]
    with np.errstate(invalid="ignore", divide="ignore"):
        cosine = (mid * mid + long_ * long_ - short * short) / (2 * mid * long_)
    return np.degrees(np.arccos(np.clip(np.nan_to_num(cosine, nan=1.0), -1.0, 1.0)))


def weighted_stats(angles, weights, *, bin_width=0.01):
    """Weighted mean and 95th percentile of angles in [0, 180] degrees.

    The percentile is read from a weighted histogram (``bin_width`` degrees), which is
    linear time where a weighted sort is not.
    """
    total = float(weights.sum())
    if len(angles) == 0 or total <= 0:
        return None, None
    mean = float(np.dot(angles, weights) / total)
    bins = np.minimum((angles / bin_width).astype(np.int64), int(180 / bin_width))
    hist = np.bincount(bins, weights=weights, minlength=int(180 / bin_width) + 1)
    index = int(np.searchsorted(np.cumsum(hist), 0.95 * total))
    return mean, (index + 1) * bin_width
