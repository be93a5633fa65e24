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


@numba.njit(cache=True)
def _weighted_histogram(angles, weights, n_bins, bin_width):
    hist = np.zeros(n_bins + 1)
    total = 0.0
    weighted_sum = 0.0
    for i in range(angles.shape[0]):
        w = weights[i]
        if w > 0:
            total += w
            weighted_sum += w * angles[i]
            hist[min(int(angles[i] / bin_width), n_bins)] += w
    return hist, total, weighted_sum


def weighted_stats(angles, weights, *, quantiles=(0.95,), bin_width=0.01):
    """Weighted mean and quantiles of angles in [0, 180] degrees (zero weights skipped).

    The quantiles are read from a weighted histogram (``bin_width`` degrees, upper bin
    edges), which is linear time where a weighted sort is not.

    Returns
    -------
    mean : float or None
    values : list of float or None
        One per quantile; None when there is no weight at all.
    """
    n_bins = int(round(180 / bin_width))
    hist, total, weighted_sum = _weighted_histogram(
        np.ascontiguousarray(angles, dtype=np.float64),
        np.ascontiguousarray(weights, dtype=np.float64), n_bins, bin_width)
    if total <= 0:
        return None, [None] * len(quantiles)
    cumulative = np.cumsum(hist)
    values = [(int(np.searchsorted(cumulative, q * total)) + 1) * bin_width for q in quantiles]
    return weighted_sum / total, values


@numba.njit(cache=True, parallel=True)
def _face_pass(vertices, faces):
    m = faces.shape[0]
    normals = np.zeros((m, 3))
    areas = np.empty(m)
    min_angle = np.empty(m)
    centroids = np.empty((m, 3))
    for f in numba.prange(m):
        a, b, c = faces[f, 0], faces[f, 1], faces[f, 2]
        ax, ay, az = vertices[a, 0], vertices[a, 1], vertices[a, 2]
        bx, by, bz = vertices[b, 0], vertices[b, 1], vertices[b, 2]
        cx, cy, cz = vertices[c, 0], vertices[c, 1], vertices[c, 2]
        ux, uy, uz = bx - ax, by - ay, bz - az
        vx, vy, vz = cx - ax, cy - ay, cz - az
        nx, ny, nz = uy * vz - uz * vy, uz * vx - ux * vz, ux * vy - uy * vx
        double_area = np.sqrt(nx * nx + ny * ny + nz * nz)
        areas[f] = 0.5 * double_area
        if double_area > 0:
            normals[f, 0] = nx / double_area
            normals[f, 1] = ny / double_area
            normals[f, 2] = nz / double_area
        centroids[f, 0] = (ax + bx + cx) / 3.0
        centroids[f, 1] = (ay + by + cy) / 3.0
        centroids[f, 2] = (az + bz + cz) / 3.0
        # the smallest angle is opposite the shortest side (law of cosines)
        s0 = np.sqrt((cx - bx) ** 2 + (cy - by) ** 2 + (cz - bz) ** 2)
        s1 = np.sqrt(vx * vx + vy * vy + vz * vz)
        s2 = np.sqrt(ux * ux + uy * uy + uz * uz)
        short = min(s0, min(s1, s2))
        long_ = max(s0, max(s1, s2))
        mid = s0 + s1 + s2 - short - long_
        if mid * long_ > 0:
            cosine = (mid * mid + long_ * long_ - short * short) / (2.0 * mid * long_)
            min_angle[f] = np.degrees(np.arccos(min(1.0, max(-1.0, cosine))))
        else:
            min_angle[f] = 0.0
    return normals, areas, min_angle, centroids


def face_measures(vertices, faces):
    """Per-face unit normal, area, smallest angle and centroid, in one parallel pass.

    Returns
    -------
    normals : ndarray, shape (m, 3)
        Unit normals (zero for zero-area faces).
    areas : ndarray, shape (m,)
    min_angles : ndarray, shape (m,)
        Degrees.
    centroids : ndarray, shape (m, 3)
    """
    return _face_pass(np.ascontiguousarray(vertices, dtype=np.float64),
                      np.ascontiguousarray(faces, dtype=np.int64))


@numba.njit(cache=True)
def _component_sums(vertices, faces, labels, count):
    """Faces, signed volume (divergence theorem about a point of each component), area."""
    n_faces = np.zeros(count, np.int64)
    volume = np.zeros(count)
    area = np.zeros(count)
    origin = np.zeros((count, 3))
    for f in range(faces.shape[0]):
        k = labels[f]
        a, b, c = faces[f, 0], faces[f, 1], faces[f, 2]
        if n_faces[k] == 0:  # a vertex of the component limits cancellation
            for axis in range(3):
                origin[k, axis] = vertices[a, axis]
        n_faces[k] += 1
        ox, oy, oz = origin[k, 0], origin[k, 1], origin[k, 2]
        ax, ay, az = vertices[a, 0] - ox, vertices[a, 1] - oy, vertices[a, 2] - oz
        ux, uy, uz = vertices[b, 0] - ox - ax, vertices[b, 1] - oy - ay, vertices[b, 2] - oz - az
        vx, vy, vz = vertices[c, 0] - ox - ax, vertices[c, 1] - oy - ay, vertices[c, 2] - oz - az
        nx, ny, nz = uy * vz - uz * vy, uz * vx - ux * vz, ux * vy - uy * vx
        # a . (b x c) = a . ((b - a) x (c - a))
        volume[k] += (ax * nx + ay * ny + az * nz) / 6.0
        area[k] += 0.5 * np.sqrt(nx * nx + ny * ny + nz * nz)
    return n_faces, volume, area


def component_sums(vertices, faces, labels, count):
    """Per component: face count, signed enclosed volume, area; arrays of shape (count,)."""
    return _component_sums(np.ascontiguousarray(vertices, dtype=np.float64),
                           np.ascontiguousarray(faces, dtype=np.int64), labels, int(count))


@numba.njit(cache=True, parallel=True)
def _pair_angles(normals, pairs):
    out = np.empty(pairs.shape[0])
    for p in numba.prange(pairs.shape[0]):
        a, b = pairs[p, 0], pairs[p, 1]
        dot = normals[a, 0] * normals[b, 0] + normals[a, 1] * normals[b, 1] \
            + normals[a, 2] * normals[b, 2]
        out[p] = np.degrees(np.arccos(min(1.0, max(-1.0, dot))))
    return out


def pair_angles(normals, pairs):
    """Angle in degrees between the unit normals of each face pair; shape (p,)."""
    return _pair_angles(normals, np.ascontiguousarray(pairs, dtype=np.int64))
